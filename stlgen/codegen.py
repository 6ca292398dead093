"""C code generation: CasADi ``CodeGenerator`` for the kernels, jinja2 templates for everything around them.

``generate(laws) -> GeneratedCode`` renders, in memory and deterministically:

- ``kernel_<k>_<kind>.c/.h``: one CasADi-generated function per agent *structure* (numbers as parameter input);
- ``agent_<id>.c/.h``: per agent, the embedded controller (observer, task terms, input) that binds the agent's
  numbers (static const tables) to its structure's kernels, with the message layout documented in the header;
- ``<name>_sim.c/.h``: the whole fixed-step Runge-Kutta loop with message routing, table-driven (tables grow
  with N, code does not), for one run or a batch of runs in one call (:mod:`stlgen.sim_plan`);
- ``<name>_lanes.c/.h``: the simulation's structure-of-arrays kernels (:mod:`stlgen.lanes`), one per agent
  structure and phase, with the time functions apart;
- ``manifest.json``: content hash, versions, compile flags, sizes.

Nothing from a spec reaches the C text except through :func:`c_identifier` / :func:`c_comment` or as a number.
``write(code, directory)`` writes atomically (temporary sibling directory, then rename).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Mapping

import casadi as ca
import jinja2

from . import __version__
from .errors import SpecError
from .lanes import lane_declaration, lane_kernel
from .laws import Kernel, Layout, SystemLaws, make_layout, task_roles
from .sim_plan import make_plan

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary main".split()
)

#: compile flags of the strict IEEE profile (default; bit-reproducible, used by the parity tests)
STRICT_FLAGS = ("-std=c99", "-O2", "-g0", "-fno-fast-math", "-fno-math-errno")
#: opt-in fast profile (results differ at the 1e-14 level)
#: (-fno-builtin-cos: gcc's sin + cos -> sincos fusion would block vectorisation; -fopenmp-simd and STLGEN_SIMD:
#: the lane kernels' `#pragma omp simd` loops, calling glibc's vector libm)
FAST_FLAGS = ("-std=c99", "-O3", "-g0", "-march=native", "-ffast-math", "-fno-builtin-cos", "-fopenmp-simd",
              "-DSTLGEN_SIMD")
#: what the golden files and the test suite compile with
WARNING_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


def c_identifier(text: str, *, standalone: bool = True) -> str:
    """A safe C identifier for ``text``: ASCII letters and digits kept, anything else escaped as xHH between
    single underscores (runs of underscores folded, none at either end, as CasADi requires of function names).

    ``standalone`` names (not preceded by a prefix) that start with a digit get an ``n`` in front; C keywords
    get a ``kw_`` in front. Two texts can map to the same identifier (``a b`` and ``a_x20_b``): callers check
    collisions.
    """
    out = []
    for ch in str(text):
        if ch.isascii() and ch.isalnum():
            out.append(ch)
        elif ch == "_":
            out.append("_")
        else:
            out.append(f"_x{ord(ch):x}_")
    s = re.sub(r"_+", "_", "".join(out)).strip("_") or "n"
    if standalone and s[0].isdigit():
        s = "n" + s
    if s in C_KEYWORDS:
        s = "kw_" + s
    return s


_COMMENT_SAFE = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 _-.,:;()[]{}+=<>^!&|~#%@$'")


def c_comment(text: str) -> str:
    """Text safe inside a C block comment or string: letters, digits, space and harmless punctuation kept,
    anything else (``*``, ``/``, quotes, backslashes, non-ASCII, line breaks) written as \\uXXXX."""
    return "".join(ch if ch in _COMMENT_SAFE else f"\\u{ord(ch):04x}" for ch in str(text))


def c_number(value) -> str:
    """A double literal that round-trips exactly (repr), or an int literal."""
    if isinstance(value, bool):
        raise TypeError("bool is not a C number here")
    if isinstance(value, int):
        return str(value)
    v = float(value)
    if not math.isfinite(v):
        raise SpecError(f"non-finite number {v!r} cannot be written to C")
    text = repr(v)
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    return text


def wrap_numbers(values, per_line: int = 6, indent: str = "    ") -> str:
    items = [c_number(v) if not isinstance(v, str) else v for v in values]
    lines = [indent + ", ".join(items[k:k + per_line]) for k in range(0, len(items), per_line)]
    return ",\n".join(lines)


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(_load_template),
        undefined=jinja2.StrictUndefined,
        autoescape=False,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["wrap_numbers"] = wrap_numbers
    env.filters["c_number"] = c_number
    return env


def _load_template(name: str) -> str:
    """A template from the installed package data (``stlgen.templates``), or from the source tree's
    ``templates/`` when stlgen is imported from a checkout without being installed."""
    try:
        return resources.files("stlgen.templates").joinpath(name).read_text(encoding="utf-8")
    except ModuleNotFoundError:
        return (Path(__file__).resolve().parent.parent / "templates" / name).read_text(encoding="utf-8")


def preamble(name: str) -> str:
    return (f"/* Generated by stlgen {__version__} (CasADi {ca.__version__}) for problem \"{c_comment(name)}\". "
            "Do not edit: regenerate with `stlgen generate`. */")


# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelCode:
    kernel: Kernel
    symbol: str
    file_stem: str
    users: tuple[str, ...]


@dataclass(frozen=True)
class GeneratedCode:
    """Generated files in memory, by relative path, and what the build and the simulation need to know."""

    name: str
    cname: str
    files: Mapping[str, str]
    manifest: Mapping
    content_hash: str
    sim_sources: tuple[str, ...]
    agent_sources: tuple[str, ...]
    sim_header: str
    agent_prefixes: Mapping[str, str]
    layout: Layout


_CASADI_FN = re.compile(
    r"(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, casadi_real\* w, int mem\) \{\n)")
_RELEASE = re.compile(r"(void \w+_release\(int mem\) \{\n)")


def _kernel_source(kc: KernelCode, cname: str) -> str:
    f = kc.kernel.function
    sx_in = [ca.SX.sym(f.name_in(k), f.sparsity_in(k)) for k in range(f.n_in())]
    renamed = ca.Function(kc.symbol, sx_in, f.call(sx_in), f.name_in(), f.name_out(), {"cse": True})
    gen = ca.CodeGenerator(f"{kc.file_stem}.c", {"prefix": f"{kc.symbol}_", "static_aux": True, "with_header": False})
    gen.add(renamed)
    text = gen.dump()
    # CasADi's bodies ignore some of the standard arguments; say so, so -Wextra -Werror accepts the file.
    text = _CASADI_FN.sub(r"\1  (void)arg; (void)res; (void)iw; (void)w; (void)mem;\n", text)
    text = _RELEASE.sub(r"\1  (void)mem;\n", text)
    return text


def _signature(f: ca.Function) -> str:
    ins = ", ".join(f"{f.name_in(k)}[{f.nnz_in(k)}]" for k in range(f.n_in()))
    outs = ", ".join(f"{f.name_out(k)}[{f.nnz_out(k)}]" for k in range(f.n_out()))
    return f"({ins}) -> ({outs})"


def _agent_names(agents) -> dict[str, str]:
    names: dict[str, str] = {}
    taken: dict[str, str] = {}
    for a in agents:
        base = c_identifier(a, standalone=False)
        cand, k = base, 1
        while cand in taken:
            k += 1
            cand = f"{base}_{k}"
        taken[cand] = a
        names[a] = cand
    return names


def generate(laws: SystemLaws, *, embedded: bool | None = None) -> GeneratedCode:
    """Render every file of the problem's generated code (deterministic, in memory).

    ``embedded``: also write the per-agent embedded files (default: when the problem has at most 200 agents).
    """
    design = laws.design
    problem, an = design.problem, design.analysis
    cname = c_identifier(problem.name)
    macro = cname.upper()
    env = _environment()
    pre = preamble(problem.name)
    agents = problem.agent_ids
    if embedded is None:
        embedded = len(agents) <= 200
    aname = _agent_names(agents)
    files: dict[str, str] = {}

    # kernels
    users: dict[str, list[str]] = {}
    for al in laws.agents:
        for k in (al.observer, al.task, al.input, al.plant):
            if k is not None:
                users.setdefault(k.key + k.kind, []).append(al.agent)
    kcodes: dict[str, KernelCode] = {}
    for idx, k in enumerate(laws.kernels):
        stem = f"kernel_{idx}_{k.kind}"
        kcodes[k.key + k.kind] = KernelCode(k, f"{cname}_k{idx}_{k.kind}", stem, tuple(users[k.key + k.kind]))
    for kc in kcodes.values():
        f = kc.kernel.function
        ctx = {
            "preamble": pre,
            "guard": f"{kc.symbol.upper()}_H",
            "kernel": {
                "symbol": kc.symbol, "macro": kc.symbol.upper(), "kind": kc.kernel.kind,
                "users": [c_comment(u) for u in kc.users], "signature": _signature(f),
                "n_in": f.n_in(), "n_out": f.n_out(), "sz_iw": f.sz_iw(), "sz_w": f.sz_w(),
            },
            "body": _kernel_source(kc, cname),
        }
        files[f"{kc.file_stem}.h"] = env.get_template("kernel.h.j2").render(**ctx)
        files[f"{kc.file_stem}.c"] = env.get_template("kernel.c.j2").render(**ctx)

    def kc_of(k: Kernel | None) -> KernelCode | None:
        return None if k is None else kcodes[k.key + k.kind]

    # layout of the stacked state
    layout = make_layout(design)
    n_of = {a: problem.agent(a).n for a in agents}
    xh_off = layout.xhat_offset
    n_x, n_z, n_u, tasks = layout.n_x, layout.n_z, layout.n_u, layout.tasks
    terms_in_start, to = {}, 0
    for a in agents:
        terms_in_start[a] = to
        to += n_of[a] * len(an.term_sources[a])
    n_terms = to

    # parameter tables, the lane groups and their routing tables (sim_plan)
    observer_p, observer_p_start, task_p, task_p_start = [], {}, [], {}
    for al in laws.agents:
        observer_p_start[al.agent] = len(observer_p)
        observer_p += [float(v) for v in al.observer_params]
    for a in tasks:
        task_p_start[a] = len(task_p)
        task_p += [float(v) for v in laws.of(a).task_params]
    plan = make_plan(laws, layout, terms_in_start, observer_p_start, task_p_start)
    index = problem.agent_index
    tables = [
        {"name": "OBSERVER_P", "ctype": "double", "data": observer_p + [0.0],
         "doc": "observer parameters (rho0, rho_inf, decay per estimate), agent after agent"},
        {"name": "TASK_P", "ctype": "double", "data": task_p + [0.0],
         "doc": "task parameters (see the agents' files), task after task"},
        {"name": "XHAT_OFFSET", "ctype": "int", "data": [xh_off[a] for a in agents] + [n_z],
         "doc": "per agent: offset of x_hat^i in z"},
        {"name": "TASK_AGENT", "ctype": "int", "data": [index[a] for a in tasks] + [0],
         "doc": "agent index of each task"},
        {"name": "STATE_AGENT", "ctype": "int", "data": [index[a] for a in agents for _ in range(n_of[a])] + [0],
         "doc": "agent of each state component"},
        {"name": "ESTIMATE_AGENT", "ctype": "int",
         "data": [index[a] for a in agents for r in an.estimates[a] for _ in range(n_of[r])] + [0],
         "doc": "estimating agent of each estimate component"},
    ]
    lane_symbols, lane_bodies, groups = {}, [], []
    kinds_out = {"xhat_dot": "dz", "error": "obs", "terms": "frame", "funnel_error": "diag", "robustness": "diag",
                 "funnel": "diag", "u": "u", "xdot": "dz"}
    args_of = {"observer": ("xi", "rho"), "observer_time": (),
               "task": ("funnel", "x_own", "x_neighbors", "xhat_task", "p"),
               "actuation": ("x_own", "terms_in", "w")}
    results_of = {"observer": ("xhat_dot", "error"), "observer_time": (),
                  "task": ("terms", "funnel_error", "robustness"),
                  "actuation": ("u", "xdot")}

    def lane_symbol(fn: ca.Function, what: str) -> str:
        key = fn.serialize()
        if key not in lane_symbols:
            lane_symbols[key] = f"{cname}_lane{len(lane_symbols)}_{what}"
            lane_bodies.append(lane_kernel(fn, lane_symbols[key]))
        return lane_symbols[key]

    for g in plan.groups:
        m = len(g.slots)
        names = ([] if g.kind == "observer" else [tasks[k] for k in g.slots] if g.kind == "task"
                 else [agents[k] for k in g.slots])
        gx = {"index": g.index, "kind": g.kind, "m": m, "rows": g.rows, "comps": g.comps,
              "users": ", ".join(c_comment(a) for a in names),
              "stage_symbol": lane_symbol(g.stage, g.kind) if g.stage is not None else None,
              "time_symbol": lane_symbol(g.time, g.kind + "_time") if g.time is not None else None,
              "time_out": {"observer_time": "rho", "task": "funnel"}.get(g.kind),
              "args": {a: f"frame + {g.rows[a]}L * runs" for a in args_of[g.kind]},
              "results": {r: f"frame + {g.rows[r]}L * runs" for r in results_of[g.kind]},
              "gathers": [], "scatters": [], "p_table": None}
        for name, rows in g.gathers.items():
            if rows and _contiguous(rows):    # already in place: the kernel reads the source rows themselves
                gx["args"][name] = f"frame + {rows[0]}L * runs"
            elif rows:
                t = f"G{g.index}_{name.upper()}_FROM"
                tables.append({"name": t, "ctype": "int", "data": list(rows) + [0],
                               "doc": f"group {g.index}: frame row feeding each {name} row"})
                gx["gathers"].append({"row": g.rows[name], "table": t, "n": len(rows)})
        for name, rows in g.scatters.items():
            if rows and name in gx["results"] and _contiguous(rows):  # the kernel writes the destination itself
                gx["results"][name] = f"{kinds_out[name]} + {rows[0]}L * runs"
            elif rows:
                t = f"G{g.index}_{name.upper()}_TO"
                tables.append({"name": t, "ctype": "int", "data": list(rows) + [0],
                               "doc": f"group {g.index}: destination row of each {name} row"})
                gx["scatters"].append({"row": g.rows[name], "table": t, "n": len(rows), "out": kinds_out[name]})
        gx["args"] = list(gx["args"].values())
        gx["results"] = list(gx["results"].values())
        if g.params:
            t = f"G{g.index}_P"
            tables.append({"name": t, "ctype": "int", "data": list(g.params) + [0],
                           "doc": f"group {g.index}: parameter-table index of each parameter row"})
            gx["p_table"] = t
        groups.append(gx)
    xi_start, xi_from = [0], []
    for sources in plan.consensus:
        xi_from += list(sources)
        xi_start.append(len(xi_from))
    tables.append({"name": "XI_START", "ctype": "int", "data": xi_start + [0],
                   "doc": "per estimate component: first entry in XI_FROM"})
    tables.append({"name": "XI_FROM", "ctype": "int", "data": xi_from + [0],
                   "doc": "z row of each peer estimate and relayed state an estimate component is compared with"})

    for k in laws.kernels:
        if k.function.sz_iw() != 0:
            raise RuntimeError(f"kernel {k.kind} needs integer work memory, which the templates do not provide")
    n_diag = 3 * len(tasks)
    n_obs = n_z - n_x
    work = plan.frame_rows + 5 * n_z + 2 * n_u + 2 * (n_diag + 1) + 2 * (n_obs + 1) + 2 + n_x
    sizes = {"n_agents": len(agents), "n_z": n_z, "n_x": n_x, "n_u": n_u, "n_w": n_x, "n_tasks": len(tasks),
             "n_obs": n_obs, "work": work, "n_terms": n_terms, "n_observer_p": len(observer_p),
             "n_task_p": len(task_p), "frame_rows": plan.frame_rows}
    lanes_h = f"{cname}_lanes.h"
    files[lanes_h] = (f"{pre}\n/* Lane kernels of the simulation (stlgen.lanes): one per agent structure and phase. */"
                      "\n"
                      f"#ifndef {macro}_LANES_H\n#define {macro}_LANES_H\n\n"
                      + "".join(lane_declaration(sym) + "\n" for sym in lane_symbols.values())
                      + f"\n#endif /* {macro}_LANES_H */\n")
    files[f"{cname}_lanes.c"] = (f"{pre}\n#include <math.h>\n#include \"{lanes_h}\"\n\n" + "\n".join(lane_bodies))

    dist = problem.disturbance
    dctx = {"kind": dist.kind, "bound": float(dist.bound), "hold": dist.hold, "frequency": float(dist.frequency),
            "kernel": None, "work": 1, "per_step": dist.kind in ("none", "uniform")}
    kernel_headers = []
    if dist.kind == "expression":
        dk = _disturbance_kernel(problem)
        kc = KernelCode(dk, f"{cname}_disturbance_kernel", "kernel_disturbance", ("all",))
        ctx = {"preamble": pre, "guard": f"{kc.symbol.upper()}_H",
               "kernel": {"symbol": kc.symbol, "macro": kc.symbol.upper(), "kind": "disturbance", "users": ["all"],
                          "signature": _signature(dk.function), "n_in": 1, "n_out": 1,
                          "sz_iw": dk.function.sz_iw(), "sz_w": dk.function.sz_w()},
               "body": _kernel_source(kc, cname)}
        files["kernel_disturbance.h"] = env.get_template("kernel.h.j2").render(**ctx)
        files["kernel_disturbance.c"] = env.get_template("kernel.c.j2").render(**ctx)
        kernel_headers.append("kernel_disturbance.h")
        dctx["kernel"] = kc.symbol
        dctx["work"] = max(1, dk.function.sz_w())
    ddoc = {
        "none": "none.",
        "uniform": f"uniform in [-{dist.bound:g}, {dist.bound:g}] per component (SplitMix64 of seed, hold index, "
                   f"component), held over {'each step' if dist.hold is None else f'intervals of {dist.hold:g} s'}.",
        "sinusoidal": f"{dist.bound:g} sin({dist.frequency:g} t + k) on component k.",
        "expression": "the spec's expressions of t, evaluated at every stage.",
    }[dist.kind]

    sim_h = f"{cname}_sim.h"
    files[sim_h] = env.get_template("sim.h.j2").render(
        preamble=pre, problem_display=c_comment(problem.name), macro=macro, prefix=cname, sizes=sizes,
        disturbance_doc=ddoc)
    files[f"{cname}_sim.c"] = env.get_template("sim.c.j2").render(
        preamble=pre, header=sim_h, lanes_header=lanes_h, kernel_headers=kernel_headers, prefix=cname, macro=macro,
        sizes=sizes, tables=tables, disturbance=dctx, plan=plan, groups=groups)

    # per-agent embedded files
    prefixes: dict[str, str] = {}
    agent_sources: list[str] = []
    if embedded:
        for al in laws.agents:
            a = al.agent
            prefix = f"{cname}_agent_{aname[a]}"
            prefixes[a] = prefix
            ctx = _agent_context(design, al, prefix, aname[a], kc_of)
            files[f"agent_{aname[a]}.h"] = env.get_template("agent.h.j2").render(
                preamble=pre, a=ctx, problem_display=c_comment(problem.name), status="STLGEN")
            files[f"agent_{aname[a]}.c"] = env.get_template("agent.c.j2").render(preamble=pre, a=ctx)
            agent_sources.append(f"agent_{aname[a]}.c")

    kernel_sources = tuple(sorted(p for p in files if p.startswith("kernel_") and p.endswith(".c")))
    content_hash = _hash_files(files)
    layout = dataclasses.replace(layout, work=work)
    manifest = {
        "generator": f"stlgen {__version__}",
        "stlgen_version": __version__,
        "casadi_version": ca.__version__,
        "problem": problem.name,
        "c_name": cname,
        "content_hash": content_hash,
        "compile_flags": {"strict": list(STRICT_FLAGS), "fast": list(FAST_FLAGS), "warnings": list(WARNING_FLAGS)},
        "sizes": sizes,
        "kernels": [
            {"symbol": kc.symbol, "file": kc.file_stem, "kind": kc.kernel.kind, "parameters": kc.kernel.n_params,
             "agents": list(kc.users)}
            for kc in kcodes.values()
        ],
        "agents": {a: {"c_name": aname[a], "prefix": prefixes.get(a)} for a in agents},
        "files": {p: hashlib.sha256(t.encode()).hexdigest() for p, t in sorted(files.items())},
    }
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return GeneratedCode(
        name=problem.name, cname=cname, files=files, manifest=manifest, content_hash=content_hash,
        sim_sources=(f"{cname}_sim.c", f"{cname}_lanes.c")
        + (("kernel_disturbance.c",) if "kernel_disturbance.c" in files else ()),
        agent_sources=tuple(agent_sources) + tuple(k for k in kernel_sources if k != "kernel_disturbance.c"),
        sim_header=sim_h, agent_prefixes=prefixes, layout=layout)


def _contiguous(rows) -> bool:
    """Rows r, r + 1, r + 2, ...: a buffer that needs no copy."""
    return all(b == rows[0] + k for k, b in enumerate(rows))


def _hash_files(files: Mapping[str, str]) -> str:
    h = hashlib.sha256()
    for path in sorted(files):
        h.update(path.encode())
        h.update(b"\0")
        h.update(files[path].encode())
        h.update(b"\0")
    return h.hexdigest()


def _disturbance_kernel(problem) -> Kernel:
    t = ca.SX.sym("t")
    parts = []
    for a in problem.agents:
        fn = problem.disturbance.expressions.get(a.id)
        parts.append(fn(t) if fn is not None else ca.SX.zeros(a.n))
    f = ca.Function("disturbance", [t], [ca.vertcat(*parts)], ["t"], ["w"], {"cse": True})
    return Kernel("disturbance", "disturbance", f, 0)


def _agent_context(design, al, prefix: str, cid: str, kc_of) -> dict:
    problem, an = design.problem, design.analysis
    a = al.agent
    n_of = {b.id: b.n for b in problem.agents}
    est, off = [], 0
    own_off = {}
    for r in an.estimates[a]:
        est.append({"about": c_comment(r), "offset": off, "n": n_of[r]})
        own_off[r] = off
        off += n_of[r]
    peers, relays, po, qo = [], [], 0, 0
    for r in an.estimates[a]:
        inp = an.estimator_inputs[(a, r)]
        for l in inp.peers:
            peers.append({"sender": c_comment(l), "about": c_comment(r), "offset": po, "n": n_of[r]})
            po += n_of[r]
        for l in inp.relays:
            relays.append({"sender": c_comment(l), "about": c_comment(r), "offset": qo, "n": n_of[r]})
            qo += n_of[r]
    nb, tout, tidx = [], [], []
    if al.task is not None:
        comm, est_task = task_roles(design, a)
        o = 0
        for b in comm[1:]:
            nb.append({"about": c_comment(b), "offset": o, "n": n_of[b]})
            o += n_of[b]
        o = 0
        for b in comm:
            tout.append({"about": c_comment(b), "offset": o, "n": n_of[b]})
            o += n_of[b]
        for r in est_task:
            tidx += [own_off[r] + c for c in range(n_of[r])]
    tin, o = [], 0
    for s in an.term_sources[a]:
        tin.append({"about": c_comment(s), "offset": o, "n": n_of[a]})
        o += n_of[a]
    kernels = [k for k in (al.observer, al.task, al.input) if k is not None]
    obs_kc, task_kc, in_kc = kc_of(al.observer), kc_of(al.task), kc_of(al.input)
    return {
        "display": c_comment(a), "prefix": prefix, "macro": prefix.upper(), "header": f"agent_{cid}.h",
        "pad": " " * max(len(prefix) - 2, 0),
        "n": n_of[a], "m": problem.agent(a).m, "n_xhat": off, "n_peer": po, "n_relay": qo,
        "n_nb": sum(e["n"] for e in nb), "n_terms_out": sum(e["n"] for e in tout), "n_terms_in": o,
        "work_size": max([1] + [k.function.sz_w() for k in kernels]),
        "comm_display": ", ".join(c_comment(b) for b in an.comm_neighbours_excl(a)) or "none",
        "khop_display": ", ".join(c_comment(r) for r in an.estimates[a]) or "none",
        "sources_display": ", ".join(c_comment(s) for s in an.term_sources[a]) or "none",
        "estimated_display": ", ".join(c_comment(r) for r in an.estimated_in_task[a]),
        "estimates": est, "peer_layout": peers, "relay_layout": relays, "neighbor_layout": nb,
        "terms_out_layout": tout, "terms_in_layout": tin, "task_estimate_index": tidx,
        "observer": {"symbol": obs_kc.symbol} if obs_kc else None,
        "task": {"symbol": task_kc.symbol} if task_kc else None,
        "input": {"symbol": in_kc.symbol},
        "observer_params": [float(v) for v in al.observer_params],
        "task_params": [float(v) for v in al.task_params],
        "kernel_headers": sorted(f"{kc.file_stem}.h" for kc in (obs_kc, task_kc, in_kc) if kc is not None),
    }


def write(code: GeneratedCode, directory: str | os.PathLike) -> Path:
    """Write the generated files into ``directory`` atomically: all of them or, on failure, none."""
    target = Path(directory)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        for rel, text in code.files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text, encoding="utf-8")
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.rename(target, old / "previous")
        os.rename(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target
