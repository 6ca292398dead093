"""The simulation target: <name>_sim.c/.h and <name>_lanes.c/.h, the routing tables of the messages between agents at
every Runge-Kutta stage, the lane groups and the disturbance."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import casadi as ca
import jinja2

from stlgen.codegen.c_text import (
    c_comment,
)
from stlgen.codegen.kernels import KernelCode, _render_kernel
from stlgen.codegen.lanes import lane_declaration, lane_kernel
from stlgen.codegen.libm import LIBM_HEADER
from stlgen.codegen.row_kernels import ROWS_RUNS, row_declaration, row_kernel, row_tables
from stlgen.codegen.sim_plan import INDEXED_LANES, Group, Plan, indexed_context, make_plan
from stlgen.codegen.single_stage import single_run_tasks, single_run_time
from stlgen.codegen.time_recurrence import ANCHOR_EVERY
from stlgen.laws.kernel import Kernel
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import Layout


@dataclass(frozen=True)
class _Routing:
    """The simulation's data plan (:mod:`stlgen.codegen.sim_plan`): its tables (data that grows with N), the template
    context of every lane group and the lane kernels they call (code that grows with the agent structures)."""

    plan: Plan
    tables: tuple[dict, ...]
    groups: tuple[dict, ...]
    lanes: tuple[tuple[str, str], ...]   # (symbol, C source) of every lane kernel, in first-use order
    n_terms: int
    n_observer_p: int
    n_task_p: int


def _terms_in_start(laws: SystemLaws) -> tuple[dict[str, int], int]:
    """Offset of each agent's received task terms in the terms buffer, and the buffer's length."""
    problem, an = laws.design.problem, laws.design.analysis
    start, to = {}, 0
    for a in problem.agent_ids:
        start[a] = to
        to += problem.agent(a).n * len(an.term_sources[a])
    return start, to


def _observer_routing(laws: SystemLaws) -> tuple[list[float], dict[str, int]]:
    """The observer parameters (rho0, rho_inf, decay per estimate, eq. (observer dynamics)), agent after agent,
    and where each agent's first one is."""
    values: list[float] = []
    start: dict[str, int] = {}
    for al in laws.agents:
        start[al.agent] = len(values)
        values += [float(v) for v in al.observer_params]
    return values, start


def _task_routing(laws: SystemLaws, layout: Layout) -> tuple[list[float], dict[str, int]]:
    """The task parameters, task after task, and where each task's first one is."""
    values: list[float] = []
    start: dict[str, int] = {}
    for a in layout.tasks:
        start[a] = len(values)
        values += [float(v) for v in laws.of(a).task_params]
    return values, start


def _fixed_tables(laws: SystemLaws, layout: Layout, observer_p: list[float], task_p: list[float]) -> list[dict]:
    """The tables every simulation has (parameters, offsets, the agent of each row), each with its sentinel."""
    problem, an = laws.design.problem, laws.design.analysis
    agents, index = layout.agents, problem.agent_index
    n_of = {a.id: a.n for a in problem.agents}
    return [
        {"name": "OBSERVER_P", "ctype": "double", "data": observer_p + [0.0],
         "doc": "observer parameters (rho0, rho_inf, decay per estimate), agent after agent"},
        {"name": "TASK_P", "ctype": "double", "data": task_p + [0.0],
         "doc": "task parameters (see the agents' files), task after task"},
        {"name": "XHAT_OFFSET", "ctype": "int", "data": [layout.xhat_offset[a] for a in agents] + [layout.n_z],
         "doc": "per agent: offset of x_hat^i in z"},
        {"name": "TASK_AGENT", "ctype": "int", "data": [index[a] for a in layout.tasks] + [0],
         "doc": "agent index of each task"},
        {"name": "STATE_AGENT", "ctype": "int", "data": [index[a] for a in agents for _ in range(n_of[a])] + [0],
         "doc": "agent of each state component"},
        {"name": "ESTIMATE_AGENT", "ctype": "int",
         "data": [index[a] for a in agents for r in an.estimates[a] for _ in range(n_of[r])] + [0],
         "doc": "estimating agent of each estimate component"},
    ]


def _routing_tables(laws: SystemLaws, layout: Layout, cname: str) -> _Routing:
    """Every table of the generated simulation, in the order they are written, and its lane groups."""
    terms_in_start, n_terms = _terms_in_start(laws)
    observer_p, observer_p_start = _observer_routing(laws)
    task_p, task_p_start = _task_routing(laws, layout)
    plan = make_plan(laws, layout, terms_in_start, observer_p_start, task_p_start)
    tables = _fixed_tables(laws, layout, observer_p, task_p)
    lanes: dict[str, tuple[str, str]] = {}   # serialized function -> (symbol, C source)
    spare = [plan.frame_rows]                 # the next frame row after the plan's: the padded buffers' rows
    row_lanes: dict[str, tuple[str, str]] = {}  # stage kernel's symbol -> (its row form's symbol, C source)
    groups = tuple(_lane_group(g, layout, cname, lanes, tables, spare, row_lanes) for g in plan.groups)
    plan = dataclasses.replace(plan, frame_rows=spare[0])
    xi_start, xi_from = [0], []
    for sources in plan.consensus:
        xi_from += list(sources)
        xi_start.append(len(xi_from))
    tables.append({"name": "XI_START", "ctype": "int", "data": xi_start + [0],
                   "doc": "per estimate component: first entry in XI_FROM"})
    tables.append({"name": "XI_FROM", "ctype": "int", "data": xi_from + [0],
                   "doc": "z row of each peer estimate and relayed state an estimate component is compared with"})
    return _Routing(plan=plan, tables=tuple(tables), groups=groups,
                    lanes=tuple(lanes.values()) + tuple(row_lanes.values()), n_terms=n_terms,
                    n_observer_p=len(observer_p), n_task_p=len(task_p))


#: where each output of a lane group goes: the derivative, the observer errors, the frame (terms), diagnostics, u
_OUT_BUFFER = {"xhat_dot": "dz", "error": "obs", "terms": "frame", "funnel_error": "diag", "robustness": "diag",
               "funnel": "diag", "u": "u", "xdot": "dz"}


_LANE_ARGS = {"observer": ("xi", "rho"), "observer_time": (),
              "task": ("funnel", "x_own", "x_neighbors", "xhat_task", "p"), "actuation": ("x_own", "terms_in", "w")}


_LANE_RESULTS = {"observer": ("xhat_dot", "error"), "observer_time": (),
                 "task": ("terms", "funnel_error", "robustness"), "actuation": ("u", "xdot")}


def _lane_symbol(fn: ca.Function, what: str, cname: str, lanes: dict[str, tuple[str, str]],
                 gathered: frozenset[int] = frozenset(), scattered: frozenset[int] = frozenset()) -> str:
    """The lane kernel of ``fn`` (one per distinct function and indexed inputs/outputs), written on first use."""
    key = fn.serialize() + repr((sorted(gathered), sorted(scattered)))
    if key not in lanes:
        symbol = f"{cname}_lane{len(lanes)}_{what}" + ("_indexed" if gathered or scattered else "")
        lanes[key] = (symbol, lane_kernel(fn, symbol, gathered, scattered))
    return lanes[key][0]


def _lane_group(g: Group, layout: Layout, cname: str, lanes: dict[str, tuple[str, str]], tables: list[dict],
                spare: list[int], row_lanes: dict[str, tuple[str, str]]) -> dict:
    """The template context of one lane group; appends its gather, scatter, row and parameter tables to ``tables``
    and its row kernel to ``row_lanes``, and takes the rows of its padded buffers (if any) from ``spare[0]`` on."""
    names = ([] if g.kind == "observer" else [layout.tasks[k] for k in g.slots] if g.kind == "task"
             else [layout.agents[k] for k in g.slots])
    args = {a: f"frame + {g.rows[a]}L * runs" for a in _LANE_ARGS[g.kind]}
    results = {r: f"frame + {g.rows[r]}L * runs" for r in _LANE_RESULTS[g.kind]}
    gx: dict[str, Any] = {"index": g.index, "kind": g.kind, "m": len(g.slots), "rows": g.rows, "comps": g.comps,
          "users": ", ".join(c_comment(a) for a in names),
          "stage_symbol": _lane_symbol(g.stage, g.kind, cname, lanes) if g.stage is not None else None,
          "time_symbol": _lane_symbol(g.time, g.kind + "_time", cname, lanes) if g.time is not None else None,
          "time_out": {"observer_time": "rho", "task": "funnel"}.get(g.kind),
          "recurrence": _recurrence_context(g, cname, lanes),
          "gathers": [], "scatters": [], "p_table": None}
    for name, rows in g.gathers.items():
        if rows and _contiguous(rows):    # already in place: the kernel reads the source rows themselves
            args[name] = f"frame + {rows[0]}L * runs"
        elif rows:
            t = f"G{g.index}_{name.upper()}_FROM"
            tables.append({"name": t, "ctype": "int", "data": list(rows) + [0],
                           "doc": f"group {g.index}: frame row feeding each {name} row"})
            gx["gathers"].append({"row": g.rows[name], "table": t, "n": len(rows), "name": name,
                                  "single": [f"frame[{g.rows[name] + k}] = frame[{r}];" for k, r in enumerate(rows)]})
    for name, rows in g.scatters.items():
        if rows and name in results and _contiguous(rows):  # the kernel writes the destination itself
            results[name] = f"{_OUT_BUFFER[name]} + {rows[0]}L * runs"
        elif rows:
            t = f"G{g.index}_{name.upper()}_TO"
            tables.append({"name": t, "ctype": "int", "data": list(rows) + [0],
                           "doc": f"group {g.index}: destination row of each {name} row"})
            gx["scatters"].append({"row": g.rows[name], "table": t, "n": len(rows), "out": _OUT_BUFFER[name],
                                   "name": name, "kernel_output": name in results,
                                   "single": [f"{_OUT_BUFFER[name]}[{r}] = frame[{g.rows[name] + k}];"
                                              for k, r in enumerate(rows)]})
    def indexed_symbol(gathered: frozenset[int], scattered: frozenset[int]) -> str:
        assert g.stage is not None  # indexed_context asks only for groups with a stage kernel
        return _lane_symbol(g.stage, g.kind, cname, lanes, gathered, scattered)

    indexed_context(gx, g, args, results, indexed_symbol, _OUT_BUFFER)
    gx["padded"] = _padded(g, spare) if gx["indexed"] is None else None
    gx["rows_form"] = _rows_form(g, gx["stage_symbol"], row_lanes, tables)
    if g.params:
        gx["p_table"] = f"G{g.index}_P"
        tables.append({"name": gx["p_table"], "ctype": "int", "data": list(g.params) + [0],
                       "doc": f"group {g.index}: parameter-table index of each slot's first parameter"})
    return dict(gx, args=list(args.values()), results=list(results.values()))


def _rows_form(g: Group, symbol: str | None, lanes: dict[str, tuple[str, str]], tables: list[dict]) -> dict | None:
    """A batch's call of lane group ``g`` without copies (:mod:`stlgen.codegen.row_kernels`): its row kernel
    (written on first use), its two row tables (appended to ``tables``) and its outputs' buffers; None when the
    group has no stage kernel or its rows break the row form's restrictions."""
    if g.stage is None or symbol is None:
        return None
    form = row_tables(g, _LANE_ARGS[g.kind], _LANE_RESULTS[g.kind], _OUT_BUFFER)
    if form is None:
        return None
    in_rows, buffers, out_rows = form
    lanes.setdefault(symbol, (symbol + "_rows", row_kernel(g.stage, symbol)))
    names = (f"G{g.index}_IN_ROWS", f"G{g.index}_OUT_ROWS")
    for name, data, what in zip(names, (in_rows, out_rows), ("frame row of each input", "row of each output"),
                                strict=True):
        tables.append({"name": name, "ctype": "int", "data": data + [0],
                       "doc": f"group {g.index}: {what} element, slot after slot (the batches' row kernel)"})
    return {"symbol": symbol + "_rows", "in_table": names[0], "out_table": names[1], "outs": buffers}


#: a single run's lane group whose lanes are not a multiple of this runs its kernel on padded copies of its
#: buffers, rounded up to it: a remainder lane runs scalar and costs a whole vector's time (the case study's
#: actuation kernel, AVX-512: 92.5 ns per call at 5 lanes, 54.2 at 8; benchmarks/lane_widths.py, docs/performance.md)
PAD_LANES = 4


def _padded(g: Group, spare: list[int]) -> dict | None:
    """A single run's padded call of lane group ``g`` (stage kernel, fewer than INDEXED_LANES lanes, not a multiple
    of PAD_LANES): its own buffers of ``lanes`` slots per component (rows from ``spare[0]`` on), the statements that
    fill them (the padding slots repeat slot 0's inputs: finite values) and those that store the real slots' results
    where the batch path puts them (the scatter destinations, else the group's own rows); None otherwise."""
    m = len(g.slots)
    if g.stage is None or m % PAD_LANES == 0 or m >= INDEXED_LANES:
        return None
    lanes = -(-m // PAD_LANES) * PAD_LANES
    copies_in: list[str] = []
    copies_out: list[str] = []
    args, results = [], []
    for name in _LANE_ARGS[g.kind]:
        row, spare[0] = spare[0], spare[0] + g.comps[name] * lanes
        args.append(f"frame + {row}L")
        sources = g.gathers.get(name)
        for c in range(g.comps[name]):
            for slot in range(lanes):
                at = c * m + (slot if slot < m else 0)
                source = sources[at] if sources else g.rows[name] + at
                copies_in.append(f"frame[{row + c * lanes + slot}] = frame[{source}];")
    for name in _LANE_RESULTS[g.kind]:
        row, spare[0] = spare[0], spare[0] + g.comps[name] * lanes
        results.append(f"frame + {row}L")
        dests = g.scatters.get(name)
        for c in range(g.comps[name]):
            for slot in range(m):
                at = c * m + slot
                dest = f"{_OUT_BUFFER[name]}[{dests[at]}]" if dests else f"frame[{g.rows[name] + at}]"
                copies_out.append(f"{dest} = frame[{row + c * lanes + slot}];")
    return {"lanes": lanes, "args": args, "results": results, "before": copies_in, "after": copies_out}


def _recurrence_context(g: Group, cname: str, lanes: dict[str, tuple[str, str]]) -> dict | None:
    """The lane kernels of a time function's direct exponentials and step factors (stlgen.codegen.time_recurrence)
    and the number of rows each of its E, A, H, F holds (exponentials x slots), or None without a recurrence."""
    r = g.recurrence
    if r is None:
        return None
    return {"exponentials": _lane_symbol(r.exponentials, g.kind + "_exponentials", cname, lanes),
            "factors": _lane_symbol(r.factors, g.kind + "_factors", cname, lanes), "rows": r.count * len(g.slots)}


def _contiguous(rows) -> bool:
    """Rows r, r + 1, r + 2, ...: a buffer that needs no copy."""
    return all(b == rows[0] + k for k, b in enumerate(rows))


def _sim_sizes(laws: SystemLaws, layout: Layout, routing: _Routing) -> dict[str, int]:
    """The simulation's sizes, including the length of the caller's work array (per run of a batch)."""
    for k in laws.kernels:
        if k.function.sz_iw() != 0:
            raise RuntimeError(f"kernel {k.kind} needs integer work memory, which the templates do not provide")
    n_diag = 3 * len(layout.tasks)
    n_obs = layout.n_z - layout.n_x
    # frame, z and k1..k4, u twice, diag twice, obs twice, alive + the batch's bad flags, one run's w
    work = routing.plan.frame_rows + 5 * layout.n_z + 2 * layout.n_u + 2 * (n_diag + 1) + 2 * (n_obs + 1) + 2 \
        + layout.n_x
    return {"n_agents": len(layout.agents), "n_z": layout.n_z, "n_x": layout.n_x, "n_u": layout.n_u,
            "n_w": layout.n_x, "n_tasks": len(layout.tasks), "n_obs": n_obs, "work": work,
            "n_terms": routing.n_terms, "n_observer_p": routing.n_observer_p, "n_task_p": routing.n_task_p,
            "frame_rows": routing.plan.frame_rows}


def _disturbance(problem, cname: str, env: jinja2.Environment, pre: str, files: dict[str, str],
                 kernel_headers: list[str], precision: str = "double") -> tuple[dict, str]:
    """The disturbance's template context and its description; an ``expression`` disturbance gets a kernel."""
    dist = problem.disturbance
    dctx = {"kind": dist.kind, "bound": float(dist.bound), "hold": dist.hold, "frequency": float(dist.frequency),
            "kernel": None, "values": [list(row) for row in dist.values], "work": 1,
            # drawn once per step (not at every Runge-Kutta stage): only kinds that depend on the step alone
            "per_step": dist.kind_row.per_step}
    if dist.kind == "expression":
        dk = _disturbance_kernel(problem)
        kc = KernelCode(dk, f"{cname}_disturbance_kernel", "kernel_disturbance", ("all",))
        _render_kernel(env, pre, kc, files, precision, cname)
        kernel_headers.append("kernel_disturbance.h")
        dctx["kernel"] = kc.symbol
        dctx["work"] = max(1, dk.function.sz_w())
    ddoc = dist.kind_row.describe(dist)
    return dctx, ddoc


def _render_sim(env, pre, problem, cname: str, sizes, routing: _Routing, dctx, ddoc, kernel_headers,
                files: dict[str, str]) -> tuple[str, ...]:
    """<name>_sim.h/.c (the whole fixed-step loop with message routing, one run or a batch), <name>_lanes.c/.h (its
    lane kernels) and <name>_disturbance.c (the disturbance w(t)); returns the simulation's source files."""
    macro = cname.upper()
    sim_h, lanes_h = f"{cname}_sim.h", f"{cname}_lanes.h"
    disturbance_c = f"{cname}_disturbance.c"
    # the disturbance alone in its own file, and nothing of it but `per_step` in the others: problems that differ
    # only in their disturbance share the other files' compiled objects (stlgen.build.objects)
    files[sim_h] = env.get_template("sim.h.j2").render(
        preamble=pre, problem_display=c_comment(problem.name), macro=macro, prefix=cname, sizes=sizes,
        disturbance_file=disturbance_c)
    files[disturbance_c] = env.get_template("sim_disturbance.c.j2").render(
        preamble=pre, header=sim_h, kernel_headers=kernel_headers, prefix=cname, macro=macro, disturbance=dctx,
        disturbance_doc=ddoc)
    single = single_run_tasks(routing.plan, _LANE_ARGS, _LANE_RESULTS, _OUT_BUFFER, _contiguous)
    single_time = single_run_time(routing.plan)
    blocks = (("time_single", "double *frame, double t", single_time),
              ("tasks_single", "double *frame, double *diag", single))
    consensus = _consensus_single(routing.plan, sizes["n_x"])
    copies = len(consensus) + sum(len(x["single"]) for g in routing.groups for x in (*g["gathers"], *g["scatters"]))
    copies += sum(len(g["padded"]["before"]) + len(g["padded"]["after"]) for g in routing.groups if g["padded"])
    files[f"{cname}_sim.c"] = env.get_template("sim.c.j2").render(
        preamble=pre, header=sim_h, lanes_header=lanes_h, prefix=cname, macro=macro, disturbance_file=disturbance_c,
        sizes=sizes, tables=list(routing.tables), disturbance={"per_step": dctx["per_step"]}, plan=routing.plan,
        groups=list(routing.groups), single=single, single_time=single_time, anchor_every=ANCHOR_EVERY,
        copies=copies <= MAX_COPIES, consensus_single=consensus, rows_runs=ROWS_RUNS)
    files[lanes_h] = (f"{pre}\n/* Lane kernels of the simulation (stlgen.lanes): one per agent structure and phase. */"
                      "\n"
                      f"#ifndef {macro}_LANES_H\n#define {macro}_LANES_H\n\n"
                      + "".join((row_declaration(symbol.removesuffix("_rows")) if symbol.endswith("_rows")
                                 else lane_declaration(symbol, symbol.endswith("_indexed"))) + "\n"
                                for symbol, _ in routing.lanes)
                      + "".join(f"void {cname}_{what}({params});\n" for what, params, block in blocks if block)
                      + f"\n#endif /* {macro}_LANES_H */\n")
    files[f"{cname}_lanes.c"] = (f"{pre}\n#include <math.h>\n#include \"{LIBM_HEADER}\"\n#include \"{lanes_h}\"\n\n"
                                 + "\n".join(body for _, body in routing.lanes)
                                 + "".join(_single_run_c(cname, what, params, block) for what, params, block in blocks
                                           if block))
    return (f"{cname}_sim.c", f"{cname}_lanes.c", disturbance_c) + (("kernel_disturbance.c",) if kernel_headers else ())


#: a single run's copies (the consensus errors, the gathers and scatters of the stage) as straight-line statements
#: up to this many, table-driven loops above (the code would grow with N)
MAX_COPIES = 2000


def _consensus_single(plan: Plan, n_x: int) -> list[str]:
    """A single run's consensus errors xi_r^i as statements: the sums of the table-driven loop (consensus() in
    sim.c), in its order."""
    lines = []
    for k, sources in enumerate(plan.consensus):
        own = f"frame[{n_x + k}]"
        terms = [f"({own} - frame[{r}])" for r in sources]
        value = terms[0] if terms else "0.0"
        for term in terms[1:]:
            value = f"({value} + {term})"
        lines.append(f"frame[{plan.xi_row + k}] = {value};")
    return lines


def _single_run_c(cname: str, what: str, params: str, block) -> str:
    """A single run's lane groups in one function (stlgen.codegen.single_stage), in the lanes file (stlgen's own
    elementary functions in the strict profile, as the lane kernels)."""
    kind = "time functions" if what == "time_single" else "task groups"
    lines = [f"\n/* {cname}_{what}: a single run's {kind} of groups {', '.join(map(str, block.groups))} in one "
             "function (stlgen.codegen.single_stage):", " * the same operations as their lane kernels, interleaved "
             "lane by lane; the simulation calls it when runs == 1 */", f"void {cname}_{what}({params})", "{"]
    if what == "tasks_single":
        lines.append("    (void)diag;")
    lines += ["    " + x for x in block.lines] + ["}", ""]
    return "\n".join(lines)


def _disturbance_kernel(problem) -> Kernel:
    t = ca.SX.sym("t")
    parts = []
    for a in problem.agents:
        fn = problem.disturbance.expressions.get(a.id)
        parts.append(fn(t) if fn is not None else ca.SX.zeros(a.n))
    f = ca.Function("disturbance", [t], [ca.vertcat(*parts)], ["t"], ["w"], {"cse": True})
    return Kernel("disturbance", "disturbance", f, 0)
