"""The generated simulation's data plan: which agents are evaluated together, and where every number lives.

The simulation evaluates the closed loop of Section 4 (eqs. (observer dynamics), (agent's input), (agent's
dynamic)) in three phases per Runge-Kutta stage: observers, task terms, actuation (input and plant together, so
g(x_i) is evaluated once). In each phase the agents that share a kernel form one *lane group*, evaluated by one
lane kernel (:mod:`stlgen.codegen.lanes`) over ``slots x runs`` lanes; the observers go further: every coordinate of
every
estimator (the paper's Kronecker extension, one consensus error xi_r^i per coordinate) is one lane of a single
coordinate kernel, whatever the agent. Everything is stored in rows of ``runs`` doubles (one per run of a
batch); a group's input of ``c`` components is ``c x slots`` consecutive rows, so its lanes are contiguous. The
*frame* holds the stage's state z, the disturbance w, the task terms and every group's buffers; gather tables
say which frame row feeds which input row, scatter tables where each output row goes (contiguous ones need
neither: the kernel reads or writes them in place). A single run's large groups skip the buffers: their indexed
lane kernels read and write through the same tables (:func:`indexed_context`). Agents of one model share one
actuation group; those that receive fewer task terms read the missing ones from a frame row of -0.0.

Time functions (rho_r^i(t) of the observers, Gamma_psi(t) of the tasks: they depend on t alone) are one more lane
kernel per group, evaluated once per distinct stage time into the group's time rows (RK4 has two distinct stage
times per step), which the stage kernels read. Their exponentials affine in t are kept by recurrence
(:mod:`stlgen.codegen.time_recurrence`): per exponential and lane, the rows E (the value at the stage time the time
function reads), A (the anchor at the step's start) and H, F (the factors over half a step and a step).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from stlgen.codegen.lanes import WIDE_LANES
from stlgen.codegen.time_recurrence import TimeRecurrence, time_recurrence
from stlgen.laws.kernels import SystemLaws, actuation, build_input
from stlgen.laws.layout import task_roles
from stlgen.laws.observer import observer_coordinate_function

#: a single run's lane group of at least this many slots reads and writes through its tables (no copies); the
#: observer coordinate kernel is a dozen operations, whose one gathered input pays off from 32 lanes on (measured:
#: the case study's 20 observer lanes run 3 % faster copying, a chain of 50 agents' 16-17 task lanes 15 % faster
#: indexed)
INDEXED_LANES = WIDE_LANES
INDEXED_OBSERVER_LANES = 2 * WIDE_LANES


@dataclass(frozen=True)
class Group:
    """One lane group: ``kind`` "observer" | "task" | "actuation", the agents (or tasks) in slot order, the
    stage and time functions, and the first frame row of each buffer."""

    kind: str
    index: int
    slots: tuple[int, ...]          # agent indices (observer, actuation) or task indices (task)
    stage: ca.Function | None
    time: ca.Function | None
    rows: dict                      # buffer name -> first frame row
    comps: dict                     # buffer name -> components
    gathers: dict                   # input buffer name -> frame rows feeding it (component-major, slot-minor)
    scatters: dict                  # output buffer name -> destination rows (component-major, slot-minor)
    params: tuple[int, ...] = ()    # index in the run's parameter table of each slot's first parameter
    #: the time function's exponentials kept by recurrence (``time`` is then its ``function``, reading rows "E")
    recurrence: TimeRecurrence | None = None


@dataclass(frozen=True)
class Plan:
    groups: tuple[Group, ...]
    frame_rows: int
    z_row: int
    w_row: int
    terms_row: int
    n_terms: int
    consensus: tuple[tuple[int, ...], ...]  # per estimate component: the z rows its own estimate is compared with
    xi_row: int                              # first frame row of the consensus errors xi (one per component)
    pad_row: int = -1                        # frame row holding -0.0, the missing terms of padded actuation (or -1)


def _slot_major(per_slot: list[list[int]]) -> tuple[int, ...]:
    """Rows component-major, slot-minor from one list of rows per slot (all of one length)."""
    if not per_slot:
        return ()
    n = len(per_slot[0])
    return tuple(per_slot[s][c] for c in range(n) for s in range(len(per_slot)))


class _Frame:
    """The frame's rows as the plan hands them out (after z, w and the task terms), and the groups in call order."""

    def __init__(self, next_row: int):
        self.next_row = next_row
        self.groups: list[Group] = []
        self.pad_row = -1

    def allocate(self, comps: dict, m: int) -> dict:
        rows = {}
        for name, c in comps.items():
            rows[name] = self.next_row
            self.next_row += c * m
        return rows

    def pad(self) -> int:
        """The row of -0.0 that the missing task terms of a shared actuation kernel read."""
        if self.pad_row < 0:
            self.pad_row = self.next_row
            self.next_row += 1
        return self.pad_row

    def add(self, kind: str, *rest) -> None:
        self.groups.append(Group(kind, len(self.groups), *rest))


def _with_recurrence(tf: ca.Function, comps: dict) -> tuple[ca.Function, TimeRecurrence | None]:
    """The time function a group calls and its recurrence, the recurrence's rows appended to ``comps``."""
    recurrence = time_recurrence(tf)
    if recurrence is None:
        return tf, None
    comps.update({name: recurrence.count for name in ("E", "A", "H", "F")})
    return recurrence.function, recurrence


def _grouped(items, key) -> list[list]:
    order: dict = {}
    for it in items:
        order.setdefault(key(it), []).append(it)
    return list(order.values())


def make_plan(laws: SystemLaws, layout, terms_in_start: dict, observer_p_start: dict, task_p_start: dict) -> Plan:
    """The simulation's frame and its lane groups, in the order one Runge-Kutta stage evaluates them: observers,
    task terms, actuation."""
    an = laws.design.analysis
    n_of = {a.id: a.n for a in laws.design.problem.agents}
    w_row = layout.n_z
    terms_row = w_row + layout.n_w
    n_terms = sum(n_of[a] * len(an.term_sources[a]) for a in layout.agents)
    frame = _Frame(terms_row + n_terms)
    consensus, xi_row = _observer_groups(frame, laws, layout, n_of, observer_p_start)
    _task_groups(frame, laws, layout, n_of, terms_row, terms_in_start, task_p_start)
    _actuation_groups(frame, laws, layout, n_of, w_row, terms_row, terms_in_start)
    return Plan(tuple(frame.groups), frame.next_row, 0, w_row, terms_row, n_terms, tuple(consensus), xi_row,
                frame.pad_row)


def _observer_groups(frame: _Frame, laws: SystemLaws, layout, n_of, observer_p_start) -> tuple[list, int]:
    """1. observers: the funnels rho_r^i(t), one time-only group per observer kernel; then every coordinate of every
    estimator as one lane of the coordinate kernel, its consensus error xi computed by the simulation."""
    design = laws.design
    an = design.analysis
    index = {a: k for k, a in enumerate(layout.agents)}
    with_obs = [al for al in laws.agents if al.observer is not None]
    rho_row_of: dict[tuple[str, int], int] = {}   # (agent, estimate number) -> frame row of its rho
    for members in _grouped(with_obs, lambda al: al.observer.key):
        k = members[0].observer
        m = len(members)
        tf = k.time_function
        comps = {"t": 1, "p": tf.nnz_in(1), "rho": tf.nnz_out(0)}
        tf, recurrence = _with_recurrence(tf, comps)
        rows = frame.allocate(comps, m)
        for s_, al in enumerate(members):
            for c in range(comps["rho"]):
                rho_row_of[(al.agent, c)] = rows["rho"] + c * m + s_
        params = tuple(observer_p_start[al.agent] for al in members) if comps["p"] else ()
        frame.add("observer_time", tuple(index[al.agent] for al in members), None, tf, rows, comps, {}, {}, params,
                  recurrence)
    consensus: list[tuple[int, ...]] = []          # per estimate row k: the frame rows it is compared with
    rho_rows: list[int] = []
    for al in with_obs:
        a = al.agent
        for q, r in enumerate(an.estimates[a]):
            inp = an.estimator_inputs[(a, r)]
            for c in range(n_of[r]):
                consensus.append(tuple([layout.estimates[(peer, r)] + c for peer in inp.peers]
                                       + [layout.x_offset[r] + c for _relay in inp.relays]))
                rho_rows.append(rho_row_of[(a, q)])
    xi_row = 0
    if consensus:
        f = observer_coordinate_function(design.gain)
        n = len(consensus)
        comps = {"xi": 1, "rho": 1, "xhat_dot": 1, "error": 1}
        rows = frame.allocate(comps, n)
        xi_row = rows["xi"]
        frame.add("observer", tuple(range(n)), f, None, rows, comps, {"rho": tuple(rho_rows)},
                  {"xhat_dot": tuple(layout.n_x + k for k in range(n)), "error": tuple(range(n))})
    return consensus, xi_row


def _task_groups(frame: _Frame, laws: SystemLaws, layout, n_of, terms_row, terms_in_start, task_p_start) -> None:
    """2. task terms, one group per task kernel."""
    design = laws.design
    an = design.analysis
    tasks = [(j, a) for j, a in enumerate(layout.tasks)]

    def task_key(ja: tuple[int, str]) -> str:
        kernel = laws.of(ja[1]).task
        assert kernel is not None, ja[1]  # layout.tasks holds the tasked agents only
        return kernel.key

    for members in _grouped(tasks, task_key):
        k = laws.of(members[0][1]).task
        assert k is not None, members[0][1]
        m = len(members)
        tf, f = k.split()
        comps = {"t": 1, "p": tf.nnz_in(1), "funnel": 1, "x_own": f.nnz_in(1), "x_neighbors": f.nnz_in(2),
                 "xhat_task": f.nnz_in(3), "terms": f.nnz_out(0), "funnel_error": 1, "robustness": 1}
        tf, recurrence = _with_recurrence(tf, comps)
        rows = frame.allocate(comps, m)
        own, nb, est, dest = [], [], [], []
        for _j, a in members:
            comm, est_agents = task_roles(design, a)
            own.append([layout.x_offset[a] + c for c in range(n_of[a])])
            nb.append([layout.x_offset[b] + c for b in comm[1:] for c in range(n_of[b])])
            est.append([layout.estimates[(a, r)] + c for r in est_agents for c in range(n_of[r])])
            dest.append([terms_row + terms_in_start[b] + an.term_sources[b].index(a) * n_of[b] + c
                         for b in comm for c in range(n_of[b])])
        params = tuple(task_p_start[a] for _j, a in members) if comps["p"] else ()
        scat = {"terms": _slot_major(dest), "funnel_error": tuple(3 * j for j, _a in members),
                "robustness": tuple(3 * j + 1 for j, _a in members), "funnel": tuple(3 * j + 2 for j, _a in members)}
        frame.add("task", tuple(j for j, _a in members), f, tf, rows, comps,
                  {"x_own": _slot_major(own), "x_neighbors": _slot_major(nb), "xhat_task": _slot_major(est)},
                  scat, params, recurrence)


def _actuation_groups(frame: _Frame, laws: SystemLaws, layout, n_of, w_row, terms_row, terms_in_start) -> None:
    """3. actuation (input and plant), one group per model: agents of one model that receive different numbers of
    task terms share one kernel for the largest number, the missing terms being read from a row of -0.0
    (x + -0.0 is x for every double x, so every sum, hence u_i and x_i', is bit for bit the agent's own)."""
    problem, an = laws.design.problem, laws.design.analysis
    index = {a: k for k, a in enumerate(layout.agents)}

    def model_of(al):
        return ("model", al.plant.key) if problem.agent(al.agent).controller != "remark" else (al.input.key,)

    for members in _grouped(laws.agents, model_of):
        n_src = max(len(an.term_sources[al.agent]) for al in members)
        input_kernel = members[0].input
        pad_row = frame.pad_row
        if any(len(an.term_sources[al.agent]) != n_src for al in members):
            input_kernel = build_input(problem.agent(members[0].agent), n_src)
            pad_row = frame.pad()
        f = actuation(input_kernel, members[0].plant)
        m = len(members)
        comps = {"x_own": f.nnz_in(0), "terms_in": f.nnz_in(1), "w": f.nnz_in(2), "u": f.nnz_out(0),
                 "xdot": f.nnz_out(1)}
        rows = frame.allocate(comps, m)
        x, tin, w, u, xdot = [], [], [], [], []
        for al in members:
            a = al.agent
            xs = [layout.x_offset[a] + c for c in range(n_of[a])]
            x.append(xs)
            own_terms = n_of[a] * len(an.term_sources[a])
            tin.append([terms_row + terms_in_start[a] + c if c < own_terms else pad_row
                        for c in range(comps["terms_in"])])
            w.append([w_row + o for o in xs])
            u.append([layout.u_offset[a] + c for c in range(comps["u"])])
            xdot.append(xs)
        frame.add("actuation", tuple(index[al.agent] for al in members), f, None, rows, comps,
                  {"x_own": _slot_major(x), "terms_in": _slot_major(tin), "w": _slot_major(w)},
                  {"u": _slot_major(u), "xdot": _slot_major(xdot)})


def indexed_context(gx: dict, g: Group, args: dict, results: dict, symbol_of, out_buffer: dict) -> None:
    """The single-run form of a lane group's call, into ``gx["indexed"]`` (None when nothing is copied).

    A single run (runs = 1) needs no buffers for the inputs that are gathered or the outputs that are scattered:
    the indexed lane kernel (:func:`stlgen.codegen.lanes.lane_kernel`) reads such an input at frame[from[k]] and writes
    such an output at out[to[k]] itself, through the group's gather and scatter tables. ``args`` and ``results``
    map every input and output (kernel order) to its C pointer in the copying (batch) form; ``symbol_of(gathered,
    scattered)`` gives the indexed kernel's symbol for those input and output positions. Groups of fewer than
    ``INDEXED_LANES`` slots (observers: ``INDEXED_OBSERVER_LANES``) keep copying: with a few lanes, vector gathers
    cost more than the copies."""
    from_table = {x["name"]: x["table"] for x in gx["gathers"]}
    to_table = {x["name"]: x["table"] for x in gx["scatters"] if x["kernel_output"]}
    least = INDEXED_OBSERVER_LANES if g.kind == "observer" else INDEXED_LANES
    if g.stage is None or not (from_table or to_table) or len(g.slots) < least:
        gx["indexed"] = None
        return
    names_in, names_out = list(args), list(results)
    gathered = frozenset(k for k, n in enumerate(names_in) if n in from_table)
    scattered = frozenset(k for k, n in enumerate(names_out) if n in to_table)
    gx["indexed"] = {
        "symbol": symbol_of(gathered, scattered),
        "args": ["frame" if n in from_table else args[n] for n in names_in],
        "from": [from_table.get(n, "0") for n in names_in],
        "results": [out_buffer[n] if n in to_table else results[n] for n in names_out],
        "to": [to_table.get(n, "0") for n in names_out],
    }
