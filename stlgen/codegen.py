"""C code generation: CasADi ``CodeGenerator`` for the kernels, jinja2 templates for everything around them.

``generate(laws) -> GeneratedCode`` renders, in memory and deterministically:

- ``kernel_<k>_<kind>.c/.h``: one CasADi-generated function per agent *structure* (numbers as parameter input);
- ``agent_<id>.c/.h``: per agent, the embedded controller (observer, task terms, input) that binds the agent's
  numbers (static const tables) to its structure's kernels, with the message layout documented in the header;
- ``<name>_sim.c/.h``: the plants and the whole fixed-step Runge-Kutta loop with message routing, table-driven
  (tables grow with N, code does not);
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
from .laws import Kernel, Layout, SystemLaws, make_layout, task_roles

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary main".split()
)

#: compile flags of the strict IEEE profile (default; bit-reproducible, used by the parity tests)
STRICT_FLAGS = ("-std=c99", "-O2", "-g0", "-fno-fast-math", "-fno-math-errno")
#: opt-in fast profile (results differ at the 1e-14 level)
FAST_FLAGS = ("-std=c99", "-O3", "-g0", "-march=native", "-ffast-math", "-fno-builtin-cos")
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
    x_off, xh_off, est_off, u_off = layout.x_offset, layout.xhat_offset, layout.estimates, layout.u_offset
    n_x, n_z, n_u, tasks = layout.n_x, layout.n_z, layout.n_u, layout.tasks
    terms_in_start, to = {}, 0
    for a in agents:
        terms_in_start[a] = to
        to += n_of[a] * len(an.term_sources[a])
    n_terms = to

    # routing tables
    tab: dict[str, list] = {k: [] for k in (
        "PEER_START", "PEER_INDEX", "RELAY_START", "RELAY_INDEX", "OBSERVER_P_START", "OBSERVER_P",
        "NB_START", "NB_INDEX", "EST_START", "EST_INDEX", "TASK_P_START", "TASK_P", "TERM_START", "TERM_DEST")}
    gathers = [1]
    for al in laws.agents:
        a = al.agent
        tab["PEER_START"].append(len(tab["PEER_INDEX"]))
        tab["RELAY_START"].append(len(tab["RELAY_INDEX"]))
        tab["OBSERVER_P_START"].append(len(tab["OBSERVER_P"]))
        p0, q0 = len(tab["PEER_INDEX"]), len(tab["RELAY_INDEX"])
        for r in an.estimates[a]:
            inp = an.estimator_inputs[(a, r)]
            for l in inp.peers:
                tab["PEER_INDEX"] += [est_off[(l, r)] + c for c in range(n_of[r])]
            for _l in inp.relays:
                tab["RELAY_INDEX"] += [x_off[r] + c for c in range(n_of[r])]
        gathers += [len(tab["PEER_INDEX"]) - p0, len(tab["RELAY_INDEX"]) - q0]
        tab["OBSERVER_P"] += list(al.observer_params)
    for j, a in enumerate(tasks):
        al = laws.of(a)
        comm, est = task_roles(design, a)
        tab["NB_START"].append(len(tab["NB_INDEX"]))
        tab["EST_START"].append(len(tab["EST_INDEX"]))
        tab["TASK_P_START"].append(len(tab["TASK_P"]))
        tab["TERM_START"].append(len(tab["TERM_DEST"]))
        for b in comm[1:]:
            tab["NB_INDEX"] += [x_off[b] + c for c in range(n_of[b])]
        for r in est:
            tab["EST_INDEX"] += [est_off[(a, r)] + c for c in range(n_of[r])]
        for b in comm:
            slot = an.term_sources[b].index(a)
            tab["TERM_DEST"] += [terms_in_start[b] + slot * n_of[b] + c for c in range(n_of[b])]
        gathers += [sum(n_of[b] for b in comm[1:]), sum(n_of[r] for r in est), sum(n_of[b] for b in comm)]
        tab["TASK_P"] += list(al.task_params)
    for k in ("PEER", "RELAY"):
        tab[f"{k}_START"].append(len(tab[f"{k}_INDEX"]))
    tab["OBSERVER_P_START"].append(len(tab["OBSERVER_P"]))
    for k in ("NB", "EST"):
        tab[f"{k}_START"].append(len(tab[f"{k}_INDEX"]))
    tab["TASK_P_START"].append(len(tab["TASK_P"]))
    tab["TERM_START"].append(len(tab["TERM_DEST"]))
    tab["X_OFFSET"] = [x_off[a] for a in agents] + [n_x]
    tab["XHAT_OFFSET"] = [xh_off[a] for a in agents] + [n_z]
    tab["U_OFFSET"] = [u_off[a] for a in agents] + [n_u]
    tab["TERMS_IN_START"] = [terms_in_start[a] for a in agents] + [n_terms]
    index = problem.agent_index
    tab["TASK_AGENT"] = [index[a] for a in tasks] + [0]
    tab["STATE_AGENT"] = [index[a] for a in agents for _ in range(n_of[a])] + [0]
    tab["ESTIMATE_AGENT"] = [index[a] for a in agents for r in an.estimates[a] for _ in range(n_of[r])] + [0]
    docs = {
        "PEER_START": "per agent: first entry in PEER_INDEX", "PEER_INDEX": "z index of each peer estimate x_hat_r^l",
        "RELAY_START": "per agent: first entry in RELAY_INDEX", "RELAY_INDEX": "z index of each relayed state x_r",
        "OBSERVER_P_START": "per agent: first observer parameter", "OBSERVER_P": "observer parameters (rho0, rho_inf, decay)",
        "NB_START": "per task: first entry in NB_INDEX", "NB_INDEX": "z index of each communicated task neighbour state",
        "EST_START": "per task: first entry in EST_INDEX", "EST_INDEX": "z index of each own estimate the task uses",
        "TASK_P_START": "per task: first task parameter", "TASK_P": "task parameters (see the agents' files)",
        "TERM_START": "per task: first entry in TERM_DEST", "TERM_DEST": "terms-buffer index of each term component sent",
        "X_OFFSET": "per agent: offset of x_i in z", "XHAT_OFFSET": "per agent: offset of x_hat^i in z",
        "U_OFFSET": "per agent: offset of u_i", "TERMS_IN_START": "per agent: offset of its received terms",
        "TASK_AGENT": "agent index of each task", "STATE_AGENT": "agent of each state component",
        "ESTIMATE_AGENT": "estimating agent of each estimate component",
    }
    tables = []
    for name in docs:
        values = tab[name]
        is_float = name.endswith("_P")
        values = [float(v) for v in values] if is_float else [int(v) for v in values]
        values = values + ([0.0] if is_float else [0])  # sentinel: no zero-length arrays in C99
        tables.append({"name": name, "ctype": "double" if is_float else "int", "data": values, "doc": docs[name]})

    kernel_work = max([1] + [k.function.sz_w() for k in laws.kernels])
    for k in laws.kernels:
        if k.function.sz_iw() != 0:
            raise RuntimeError(f"kernel {k.kind} needs integer work memory, which the templates do not provide")
    max_gather = max(gathers)
    n_diag = 3 * len(tasks)
    n_obs = n_z - n_x
    rhs_work = n_terms + 3 * max_gather + kernel_work
    work = 6 * n_z + 2 * n_u + n_x + 2 * (n_diag + 1) + 2 * (n_obs + 1) + rhs_work
    sizes = {"n_agents": len(agents), "n_z": n_z, "n_x": n_x, "n_u": n_u, "n_w": n_x, "n_tasks": len(tasks),
             "n_obs": n_obs, "work": work, "n_terms": n_terms, "max_gather": max_gather, "kernel_work": kernel_work}

    dist = problem.disturbance
    dctx = {"kind": dist.kind, "bound": float(dist.bound), "hold": dist.hold, "frequency": float(dist.frequency),
            "kernel": None, "values": [list(row) for row in dist.values]}
    kernel_headers = sorted({f"{kc.file_stem}.h" for kc in kcodes.values()})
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
    ddoc = {
        "none": "none.",
        "uniform": f"uniform in [-{dist.bound:g}, {dist.bound:g}] per component (SplitMix64 of seed, hold index, "
                   f"component), held over {'each step' if dist.hold is None else f'intervals of {dist.hold:g} s'}.",
        "sinusoidal": f"{dist.bound:g} sin({dist.frequency:g} t + k) on component k.",
        "expression": "the spec's expressions of t, evaluated at every stage.",
        "uniform_interpolated": f"uniform draws in [-{dist.bound:g}, {dist.bound:g}] at knots every "
                                f"{(dist.hold or 0):g} s (SplitMix64 of seed, knot, component), linear in t between.",
        "table": f"{len(dist.values)} given knots every {(dist.hold or 0):g} s, linear in t between, held after.",
    }[dist.kind]

    sim_h = f"{cname}_sim.h"
    files[sim_h] = env.get_template("sim.h.j2").render(
        preamble=pre, problem_display=c_comment(problem.name), macro=macro, prefix=cname, sizes=sizes,
        disturbance_doc=ddoc)
    files[f"{cname}_sim.c"] = env.get_template("sim.c.j2").render(
        preamble=pre, header=sim_h, kernel_headers=kernel_headers, prefix=cname, macro=macro, sizes=sizes,
        tables=tables, disturbance=dctx,
        observer_kernels=[kc_of(al.observer).symbol if al.observer else "0" for al in laws.agents],
        task_kernels=[kc_of(laws.of(a).task).symbol for a in tasks],
        input_kernels=[kc_of(al.input).symbol for al in laws.agents],
        plant_kernels=[kc_of(al.plant).symbol for al in laws.agents],
    )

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
        sim_sources=(f"{cname}_sim.c",) + kernel_sources, agent_sources=tuple(agent_sources) + kernel_sources,
        sim_header=sim_h, agent_prefixes=prefixes, layout=layout)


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
