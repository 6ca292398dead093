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
    work: int = 0   # reals of work memory the generated body really uses (0: none, the caller passes NULL)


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
    precision: str = "double"
    deploy_sources: tuple[str, ...] = ()
    deploy_header: str | None = None


_CASADI_FN = re.compile(
    r"(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
    r"casadi_real\* w, int mem\) \{\n)")
_RELEASE = re.compile(r"(void \w+_release\(int mem\) \{\n)")


#: C type of a real number per precision (``--precision``)
REAL_TYPES = {"double": "double", "single": "float"}
_FLOAT_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_MATH_CALL = re.compile(
    r"(?<![\w.])(exp|expm1|exp2|log|log1p|log2|log10|sqrt|cbrt|pow|hypot|sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|"
    r"tanh|asinh|acosh|atanh|erf|fabs|fmin|fmax|fmod|floor|ceil|round|trunc|copysign)\(")


def check_precision(precision: str) -> str:
    if precision not in REAL_TYPES:
        raise SpecError(f"unknown precision {precision!r} (choose one of: {', '.join(REAL_TYPES)})")
    return precision


_COMMENT_OR_STRING = re.compile(r'(/\*.*?\*/|//[^\n]*|"(?:[^"\\\n]|\\.)*")', re.S)


def to_single(text: str) -> str:
    """C text in ``float`` end to end: every floating literal gets an ``f`` suffix and every libm call its float
    version (``exp`` -> ``expf``), so nothing is promoted to double (``-Wdouble-promotion -Wfloat-conversion``).
    Comments and string literals are left as they are."""
    parts = _COMMENT_OR_STRING.split(text)
    for k in range(0, len(parts), 2):  # even parts are code, odd ones comments or strings
        parts[k] = _MATH_CALL.sub(r"\1f(", _FLOAT_LITERAL.sub(r"\1f", parts[k]))
    return "".join(parts)


def _kernel_source(kc: KernelCode, precision: str = "double") -> str:
    f = kc.kernel.function
    sx_in = [ca.SX.sym(f.name_in(k), f.sparsity_in(k)) for k in range(f.n_in())]
    renamed = ca.Function(kc.symbol, sx_in, f.call(sx_in), f.name_in(), f.name_out(), {"cse": True})
    gen = ca.CodeGenerator(f"{kc.file_stem}.c", {
        "prefix": f"{kc.symbol}_", "static_aux": True, "with_header": False,
        "casadi_real": REAL_TYPES[precision], "casadi_int": "int"})
    gen.add(renamed)
    text = gen.dump()
    # CasADi's bodies ignore some of the standard arguments; say so, so -Wextra -Werror accepts the file.
    text = _CASADI_FN.sub(r"\1  (void)arg; (void)res; (void)iw; (void)w; (void)mem;\n", text)
    text = _RELEASE.sub(r"\1  (void)mem;\n", text)
    return to_single(text) if precision == "single" else text


def uses_work(body: str) -> bool:
    """Whether a CasADi kernel body reads or writes its real work array ``w`` (SX bodies keep temporaries in
    locals, so the size CasADi reports, ``sz_w``, is not what the caller must provide)."""
    code = body.replace("(void)w;", "")
    code = code[code.index("static int casadi_f"):] if "static int casadi_f" in code else code
    code = code.split("CASADI_SYMBOL_EXPORT int", 1)[0]
    return re.search(r"(?<![\w.])w(?:\[|\s*\+|\s*,)", code.split("{", 1)[1]) is not None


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


def generate(laws: SystemLaws, *, embedded: bool | None = None, precision: str = "double") -> GeneratedCode:
    """Render every file of the problem's generated code (deterministic, in memory).

    ``embedded``: also write the per-agent embedded files and the deployment harness (default: when the problem
    has at most 200 agents). ``precision``: ``double`` or ``single`` (``float`` end to end in the kernels and the
    agents' files; the table-driven Runge-Kutta simulation exists in double only, so single precision is run
    through the deployment harness, which links the agents' own files).
    """
    problem = laws.design.problem
    cname = c_identifier(problem.name)
    env = _environment()
    pre = preamble(problem.name)
    if embedded is None:
        embedded = len(problem.agent_ids) <= 200
    aname = _agent_names(problem.agent_ids)
    check_precision(precision)
    if precision == "single" and not embedded:
        raise SpecError("single precision needs the per-agent files (embedded); the simulation runs in double only")
    files: dict[str, str] = {}
    kcodes = _kernel_codes(laws, cname)
    for key, kc in kcodes.items():
        kcodes[key] = _render_kernel(env, pre, kc, files, precision)

    def kc_of(k: Kernel | None) -> KernelCode | None:
        return None if k is None else kcodes[k.key + k.kind]

    layout = make_layout(laws.design)
    routing = _routing_tables(laws, layout)
    sizes = _sim_sizes(laws, layout, routing)
    kernel_headers = sorted({f"{kc.file_stem}.h" for kc in kcodes.values()})
    dctx, ddoc = _disturbance(problem, cname, env, pre, files, kernel_headers, precision)
    if precision == "double":
        _render_sim(env, pre, laws, cname, sizes, routing.tables, dctx, ddoc, kernel_headers, kc_of, files)
    prefixes, agent_sources = ({}, [])
    deploy_sources: tuple[str, ...] = ()
    if embedded:
        prefixes, agent_sources = _render_agents(env, pre, laws, cname, aname, kc_of, files, precision)
        from .harness import render_harness

        deploy_sources = render_harness(env, pre, laws, cname, aname, prefixes, kc_of, dctx, ddoc, precision, files)
    kernel_sources = tuple(sorted(p for p in files if p.startswith("kernel_") and p.endswith(".c")))
    content_hash = _hash_files(files)
    layout = dataclasses.replace(layout, work=sizes["work"])
    manifest = _manifest(problem, cname, content_hash, sizes, kcodes, aname, prefixes, files)
    if precision != "double":
        manifest["precision"] = precision
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return GeneratedCode(
        name=problem.name, cname=cname, files=files, manifest=manifest, content_hash=content_hash,
        sim_sources=((f"{cname}_sim.c",) + kernel_sources) if precision == "double" else (),
        agent_sources=tuple(agent_sources) + kernel_sources,
        sim_header=f"{cname}_sim.h", agent_prefixes=prefixes, layout=layout, precision=precision,
        deploy_sources=(deploy_sources + tuple(agent_sources) + kernel_sources) if deploy_sources else (),
        deploy_header=f"{cname}_deploy.h" if deploy_sources else None)


def _kernel_codes(laws: SystemLaws, cname: str) -> dict[str, KernelCode]:
    """One :class:`KernelCode` per distinct kernel (structure), named by its first-use index, with its users."""
    users: dict[str, list[str]] = {}
    for al in laws.agents:
        for k in (al.observer, al.task, al.input, al.plant):
            if k is not None:
                users.setdefault(k.key + k.kind, []).append(al.agent)
    kcodes: dict[str, KernelCode] = {}
    for idx, k in enumerate(laws.kernels):
        stem = f"kernel_{idx}_{k.kind}"
        kcodes[k.key + k.kind] = KernelCode(k, f"{cname}_k{idx}_{k.kind}", stem, tuple(users[k.key + k.kind]))
    return kcodes


def _render_kernel(env: jinja2.Environment, pre: str, kc: KernelCode, files: dict[str, str],
                   precision: str = "double") -> KernelCode:
    """kernel_<k>_<kind>.c/.h of one kernel into ``files``; returns ``kc`` with the work memory its body uses."""
    f = kc.kernel.function
    body = _kernel_source(kc, precision)
    ctx = {
        "preamble": pre,
        "guard": f"{kc.symbol.upper()}_H",
        "kernel": {
            "symbol": kc.symbol, "macro": kc.symbol.upper(), "kind": kc.kernel.kind,
            "users": [c_comment(u) for u in kc.users], "signature": _signature(f),
            "n_in": f.n_in(), "n_out": f.n_out(), "sz_iw": f.sz_iw(), "sz_w": f.sz_w(),
            "real": REAL_TYPES[precision],
        },
        "body": body,
    }
    files[f"{kc.file_stem}.h"] = env.get_template("kernel.h.j2").render(**ctx)
    files[f"{kc.file_stem}.c"] = env.get_template("kernel.c.j2").render(**ctx)
    return dataclasses.replace(kc, work=f.sz_w() if uses_work(body) else 0)


@dataclass(frozen=True)
class _Routing:
    """The simulation's routing tables (data that grows with N) and the sizes the loop's buffers need."""

    tables: tuple[dict, ...]
    n_terms: int
    max_gather: int


_TABLE_DOCS = {
    "PEER_START": "per agent: first entry in PEER_INDEX", "PEER_INDEX": "z index of each peer estimate x_hat_r^l",
    "RELAY_START": "per agent: first entry in RELAY_INDEX", "RELAY_INDEX": "z index of each relayed state x_r",
    "OBSERVER_P_START": "per agent: first observer parameter",
    "OBSERVER_P": "observer parameters (rho0, rho_inf, decay)",
    "NB_START": "per task: first entry in NB_INDEX", "NB_INDEX": "z index of each communicated task neighbour state",
    "EST_START": "per task: first entry in EST_INDEX", "EST_INDEX": "z index of each own estimate the task uses",
    "TASK_P_START": "per task: first task parameter", "TASK_P": "task parameters (see the agents' files)",
    "TERM_START": "per task: first entry in TERM_DEST", "TERM_DEST": "terms-buffer index of each term component sent",
    "X_OFFSET": "per agent: offset of x_i in z", "XHAT_OFFSET": "per agent: offset of x_hat^i in z",
    "U_OFFSET": "per agent: offset of u_i", "TERMS_IN_START": "per agent: offset of its received terms",
    "TASK_AGENT": "agent index of each task", "STATE_AGENT": "agent of each state component",
    "ESTIMATE_AGENT": "estimating agent of each estimate component",
}


def _terms_in_start(laws: SystemLaws) -> tuple[dict[str, int], int]:
    """Offset of each agent's received task terms in the terms buffer, and the buffer's length."""
    problem, an = laws.design.problem, laws.design.analysis
    start, to = {}, 0
    for a in problem.agent_ids:
        start[a] = to
        to += problem.agent(a).n * len(an.term_sources[a])
    return start, to


def _observer_routing(laws: SystemLaws, layout: Layout, tab: dict[str, list], gathers: list[int]) -> None:
    """Per agent: where in z its peers' estimates and the relayed states are (eq. (observer dynamics))."""
    an = laws.design.analysis
    n_of = {a.id: a.n for a in laws.design.problem.agents}
    for al in laws.agents:
        a = al.agent
        tab["PEER_START"].append(len(tab["PEER_INDEX"]))
        tab["RELAY_START"].append(len(tab["RELAY_INDEX"]))
        tab["OBSERVER_P_START"].append(len(tab["OBSERVER_P"]))
        p0, q0 = len(tab["PEER_INDEX"]), len(tab["RELAY_INDEX"])
        for r in an.estimates[a]:
            inp = an.estimator_inputs[(a, r)]
            for peer in inp.peers:
                tab["PEER_INDEX"] += [layout.estimates[(peer, r)] + c for c in range(n_of[r])]
            for _l in inp.relays:
                tab["RELAY_INDEX"] += [layout.x_offset[r] + c for c in range(n_of[r])]
        gathers += [len(tab["PEER_INDEX"]) - p0, len(tab["RELAY_INDEX"]) - q0]
        tab["OBSERVER_P"] += list(al.observer_params)
    for k in ("PEER", "RELAY"):
        tab[f"{k}_START"].append(len(tab[f"{k}_INDEX"]))
    tab["OBSERVER_P_START"].append(len(tab["OBSERVER_P"]))


def _task_routing(laws: SystemLaws, layout: Layout, terms_in_start: dict[str, int], tab: dict[str, list],
                  gathers: list[int]) -> None:
    """Per task: where its neighbours' states and its own estimates are, and where each term it sends goes."""
    design = laws.design
    an = design.analysis
    n_of = {a.id: a.n for a in design.problem.agents}
    for a in layout.tasks:
        al = laws.of(a)
        comm, est = task_roles(design, a)
        for k in ("NB", "EST"):
            tab[f"{k}_START"].append(len(tab[f"{k}_INDEX"]))
        tab["TASK_P_START"].append(len(tab["TASK_P"]))
        tab["TERM_START"].append(len(tab["TERM_DEST"]))
        for b in comm[1:]:
            tab["NB_INDEX"] += [layout.x_offset[b] + c for c in range(n_of[b])]
        for r in est:
            tab["EST_INDEX"] += [layout.estimates[(a, r)] + c for c in range(n_of[r])]
        for b in comm:
            slot = an.term_sources[b].index(a)
            tab["TERM_DEST"] += [terms_in_start[b] + slot * n_of[b] + c for c in range(n_of[b])]
        gathers += [sum(n_of[b] for b in comm[1:]), sum(n_of[r] for r in est), sum(n_of[b] for b in comm)]
        tab["TASK_P"] += list(al.task_params)
    for k in ("NB", "EST"):
        tab[f"{k}_START"].append(len(tab[f"{k}_INDEX"]))
    tab["TASK_P_START"].append(len(tab["TASK_P"]))
    tab["TERM_START"].append(len(tab["TERM_DEST"]))


def _routing_tables(laws: SystemLaws, layout: Layout) -> _Routing:
    """Every table of the generated simulation, in the order they are written, each with its sentinel."""
    problem, an = laws.design.problem, laws.design.analysis
    agents = problem.agent_ids
    n_of = {a.id: a.n for a in problem.agents}
    terms_in_start, n_terms = _terms_in_start(laws)
    tab: dict[str, list] = {k: [] for k in _TABLE_DOCS}
    gathers = [1]
    _observer_routing(laws, layout, tab, gathers)
    _task_routing(laws, layout, terms_in_start, tab, gathers)
    tab["X_OFFSET"] = [layout.x_offset[a] for a in agents] + [layout.n_x]
    tab["XHAT_OFFSET"] = [layout.xhat_offset[a] for a in agents] + [layout.n_z]
    tab["U_OFFSET"] = [layout.u_offset[a] for a in agents] + [layout.n_u]
    tab["TERMS_IN_START"] = [terms_in_start[a] for a in agents] + [n_terms]
    index = problem.agent_index
    tab["TASK_AGENT"] = [index[a] for a in layout.tasks] + [0]
    tab["STATE_AGENT"] = [index[a] for a in agents for _ in range(n_of[a])] + [0]
    tab["ESTIMATE_AGENT"] = [index[a] for a in agents for r in an.estimates[a] for _ in range(n_of[r])] + [0]
    tables = []
    for name, doc in _TABLE_DOCS.items():
        is_float = name.endswith("_P")
        values = [float(v) for v in tab[name]] if is_float else [int(v) for v in tab[name]]
        values = values + ([0.0] if is_float else [0])  # sentinel: no zero-length arrays in C99
        tables.append({"name": name, "ctype": "double" if is_float else "int", "data": values, "doc": doc})
    return _Routing(tables=tuple(tables), n_terms=n_terms, max_gather=max(gathers))


def _sim_sizes(laws: SystemLaws, layout: Layout, routing: _Routing) -> dict[str, int]:
    """The simulation's sizes, including the length of the caller's work array."""
    kernel_work = max([1] + [k.function.sz_w() for k in laws.kernels])
    for k in laws.kernels:
        if k.function.sz_iw() != 0:
            raise RuntimeError(f"kernel {k.kind} needs integer work memory, which the templates do not provide")
    n_diag = 3 * len(layout.tasks)
    n_obs = layout.n_z - layout.n_x
    rhs_work = routing.n_terms + 3 * routing.max_gather + kernel_work
    work = 6 * layout.n_z + 2 * layout.n_u + layout.n_x + 2 * (n_diag + 1) + 2 * (n_obs + 1) + rhs_work
    return {"n_agents": len(layout.agents), "n_z": layout.n_z, "n_x": layout.n_x, "n_u": layout.n_u,
            "n_w": layout.n_x, "n_tasks": len(layout.tasks), "n_obs": n_obs, "work": work,
            "n_terms": routing.n_terms, "max_gather": routing.max_gather, "kernel_work": kernel_work}


def _disturbance(problem, cname: str, env: jinja2.Environment, pre: str, files: dict[str, str],
                 kernel_headers: list[str], precision: str = "double") -> tuple[dict, str]:
    """The disturbance's template context and its description; an ``expression`` disturbance gets a kernel."""
    dist = problem.disturbance
    dctx = {"kind": dist.kind, "bound": float(dist.bound), "hold": dist.hold, "frequency": float(dist.frequency),
            "kernel": None, "values": [list(row) for row in dist.values]}
    if dist.kind == "expression":
        dk = _disturbance_kernel(problem)
        kc = KernelCode(dk, f"{cname}_disturbance_kernel", "kernel_disturbance", ("all",))
        _render_kernel(env, pre, kc, files, precision)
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
    return dctx, ddoc


def _render_sim(env, pre, laws: SystemLaws, cname: str, sizes, tables, dctx, ddoc, kernel_headers, kc_of,
                files: dict[str, str]) -> None:
    """<name>_sim.h/.c: the plants and the whole fixed-step loop with message routing."""
    problem = laws.design.problem
    macro = cname.upper()
    sim_h = f"{cname}_sim.h"
    files[sim_h] = env.get_template("sim.h.j2").render(
        preamble=pre, problem_display=c_comment(problem.name), macro=macro, prefix=cname, sizes=sizes,
        disturbance_doc=ddoc)
    files[f"{cname}_sim.c"] = env.get_template("sim.c.j2").render(
        preamble=pre, header=sim_h, kernel_headers=kernel_headers, prefix=cname, macro=macro, sizes=sizes,
        tables=list(tables), disturbance=dctx,
        observer_kernels=[kc_of(al.observer).symbol if al.observer else "0" for al in laws.agents],
        task_kernels=[kc_of(laws.of(a).task).symbol for a in make_layout(laws.design).tasks],
        input_kernels=[kc_of(al.input).symbol for al in laws.agents],
        plant_kernels=[kc_of(al.plant).symbol for al in laws.agents],
    )


def _render_agents(env, pre, laws: SystemLaws, cname: str, aname: Mapping[str, str], kc_of,
                   files: dict[str, str], precision: str = "double") -> tuple[dict[str, str], list[str]]:
    """agent_<id>.c/.h of every agent; returns the agents' C prefixes and their source files."""
    from .messages import message_plan

    problem = laws.design.problem
    plan = message_plan(laws.design)
    real = REAL_TYPES[precision]
    post = to_single if precision == "single" else (lambda text: text)
    prefixes: dict[str, str] = {}
    agent_sources: list[str] = []
    for al in laws.agents:
        a = al.agent
        prefix = f"{cname}_agent_{aname[a]}"
        prefixes[a] = prefix
        ctx = _agent_context(laws.design, al, prefix, aname[a], kc_of)
        ctx.update(_runtime_context(laws.design, plan[a], ctx, precision))
        files[f"agent_{aname[a]}.h"] = post(env.get_template("agent.h.j2").render(
            preamble=pre, a=ctx, R=real, problem_display=c_comment(problem.name), status="STLGEN"))
        files[f"agent_{aname[a]}.c"] = post(env.get_template("agent.c.j2").render(preamble=pre, a=ctx, R=real))
        agent_sources.append(f"agent_{aname[a]}.c")
    return prefixes, agent_sources


def _runtime_context(design, msg, ctx: dict, precision: str) -> dict:
    """What the runtime API (state, params, inbox, outbox, step) of one agent needs from the message plan."""
    problem = design.problem
    a = msg.agent
    xhat0 = [float(v) for r in design.analysis.estimates[a] for v in problem.initial_estimate(a, r)]
    what = {"states": "state of agent {about}", "peer_estimates": "its estimate of agent {about}",
            "relayed_states": "state of agent {about} relayed", "terms": "task term of agent {about}"}
    copies = [{"field": c.field, "offset": c.offset, "n": c.n, "sender": c_comment(c.sender),
               "source_field": c.source_field, "source_offset": c.source_offset,
               "what": what[c.field].format(about=c_comment(c.about))} for c in msg.copies]
    outbox_terms = [dict(e, offset=e["offset"] - ctx["n"]) for e in ctx["terms_out_layout"][1:]]
    return {
        "precision": precision, "msg": msg, "copies": copies, "outbox_terms": outbox_terms,
        "spec_dt": f"{problem.simulation.dt:g}",
        "xhat0": xhat0 or [0.0],
        "dim": {"states": max(msg.n_states_in, 1), "peer": max(msg.n_peer, 1), "relay": max(msg.n_relay_in, 1),
                "terms_in": max(msg.n_terms_in, 1), "terms_out": max(msg.n_terms_out, 1),
                "xhat": max(ctx["n_xhat"], 1), "observer_p": max(len(ctx["observer_params"]), 1),
                "task_p": max(len(ctx["task_params"]), 1), "terms_all": max(ctx["n_terms_in"], 1)},
    }


def _manifest(problem, cname: str, content_hash: str, sizes, kcodes, aname, prefixes, files) -> dict:
    return {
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
        "agents": {a: {"c_name": aname[a], "prefix": prefixes.get(a)} for a in problem.agent_ids},
        "files": {p: hashlib.sha256(t.encode()).hexdigest() for p, t in sorted(files.items())},
    }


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
        for peer in inp.peers:
            peers.append({"sender": c_comment(peer), "about": c_comment(r), "offset": po, "n": n_of[r]})
            po += n_of[r]
        for relay in inp.relays:
            relays.append({"sender": c_comment(relay), "about": c_comment(r), "offset": qo, "n": n_of[r]})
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
    obs_kc, task_kc, in_kc = kc_of(al.observer), kc_of(al.task), kc_of(al.input)
    return {
        "display": c_comment(a), "prefix": prefix, "macro": prefix.upper(), "header": f"agent_{cid}.h",
        "pad": " " * max(len(prefix) - 2, 0),
        "n": n_of[a], "m": problem.agent(a).m, "n_xhat": off, "n_peer": po, "n_relay": qo,
        "n_nb": sum(e["n"] for e in nb), "n_terms_out": sum(e["n"] for e in tout), "n_terms_in": o,
        "work": {"observer": obs_kc.work if obs_kc else 0, "task": task_kc.work if task_kc else 0,
                 "input": in_kc.work},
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
