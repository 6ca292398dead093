"""A single run's small lane groups in one straight-line C function each: its task groups and its time functions
(docs/performance.md, "A single run's small groups in one function").

A single run has one to three lanes in most task groups and time-function groups, so their lane kernels run one
lane at a time, one kernel after the other, and each lane is a chain of dependent operations (the smooth minimum of
Section 2.1, the funnel transformation of eq. (transformed erro definition), the conjunct funnels of eq.
(prescribed performance on the tasks)): the core waits on one chain at a time. Here their data flow is followed at
generation time, frame row by frame row: the gathers, every lane of every chosen group's kernel (one value per
CasADi instruction: static single assignment), the scatters. The statements of independent lanes are then written
interleaved (a few lanes at a time, each statement once its operands are defined), so the core works on several
chains at once, and every frame and diag element the groups write is stored at the end with its final value. The
observer and actuation groups (10 to 20 and 5 lanes in the case study) keep their vectorised lane kernels.

Every value is the same operation on the same operands as in the lane kernels and the driver's copies: the results
are theirs bit for bit (a batch's lanes keep the lane kernels and are the single runs' bits:
tests/codegen/test_strict_reproducible.py, tests/codegen/test_lanes.py).
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca

from stlgen.codegen.lanes import instruction_c
from stlgen.codegen.sim_plan import Group, Plan

#: above this many statements a single run keeps the lane kernels (compile time grows with the function)
MAX_STATEMENTS = 6000
#: lanes whose statements are interleaved at a time (more: more values live at once, spilled to the stack)
INTERLEAVE = 6
#: task groups of at most this many lanes (a single run's) go into the one function; more lanes vectorise
MAX_LANES = 3


#: one statement: the name it defines, its C text, the names it reads
_Statement = tuple[str, str, tuple[str, ...]]


@dataclass
class _Flow:
    """The stage followed at generation time: the current value of every written element (buffer, index) and the
    statements of each independent lane ("stream"), each as (the name it defines, its C text, its operands)."""

    values: dict[tuple[str, int], str] = field(default_factory=dict)
    written: dict[tuple[str, int], None] = field(default_factory=dict)
    streams: list[list[_Statement]] = field(default_factory=list)
    count: int = 0

    def read(self, buffer: str, index: int, stream: list[_Statement]) -> str:
        """The value of an element: the one written earlier in this stage, or a load from memory."""
        key = (buffer, index)
        if key not in self.values:
            name = self.new()
            stream.append((name, f"const double {name} = {buffer}[{index}];", ()))
            self.values[key] = name
        return self.values[key]

    def write(self, buffer: str, index: int, value: str) -> None:
        self.values[(buffer, index)] = value
        self.written[(buffer, index)] = None

    def new(self) -> str:
        self.count += 1
        return f"s{self.count}"


def _lane(flow: _Flow, f: ca.Function, where_in: Callable[[int, int], tuple[str, int]],
          where_out: Callable[[int, int], list[tuple[str, int]]]) -> None:
    """One lane of a kernel: one value per instruction of ``f`` (CasADi's order), its inputs read at ``where_in(k,
    c)`` and its outputs written to every element of ``where_out(k, c)``."""
    stream: list[_Statement] = []
    work: dict[int, str] = {}
    for j in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(j), f.instruction_input(j), f.instruction_output(j)
        if op == ca.OP_OUTPUT:
            for buffer, index in where_out(outs[0], outs[1]):
                flow.write(buffer, index, work[ins[0]])
            continue
        if op == ca.OP_INPUT:
            work[outs[0]] = flow.read(*where_in(ins[0], ins[1]), stream)
            continue
        operands = tuple(work[w] for w in ins) if op != ca.OP_CONST else ()
        name = flow.new()
        stream.append((name, f"const double {name} = {instruction_c(f, j, operands, 'single-run stage')};",
                       operands))
        work[outs[0]] = name
    flow.streams.append(stream)


def _group(flow: _Flow, g: Group, arg_names: tuple[str, ...], result_names: tuple[str, ...],
           out_buffer: dict[str, str], contiguous: Callable[[tuple[int, ...]], bool]) -> None:
    """Every lane of group ``g`` (its gathers read at their sources, its kernel, its scatters), then the scatters
    of rows the kernel does not write (the time functions' values into diag)."""
    m = len(g.slots)
    assert g.stage is not None

    def where_in(k: int, c: int, lane: int) -> tuple[str, int]:
        rows = g.gathers.get(arg_names[k])
        return ("frame", rows[c * m + lane]) if rows else ("frame", g.rows[arg_names[k]] + c * m + lane)

    def where_out(k: int, c: int, lane: int) -> list[tuple[str, int]]:
        name, at = result_names[k], c * m + lane
        rows = g.scatters.get(name)
        if rows and contiguous(rows):
            return [(out_buffer[name], rows[at])]
        return [("frame", g.rows[name] + at)] + ([(out_buffer[name], rows[at])] if rows else [])

    for lane in range(m):
        _lane(flow, g.stage, functools.partial(where_in, lane=lane), functools.partial(where_out, lane=lane))
    for name, rows in g.scatters.items():
        if rows and name not in result_names:
            stream: list[_Statement] = []
            for at, dest in enumerate(rows):
                flow.write(out_buffer[name], dest, flow.read("frame", g.rows[name] + at, stream))
            flow.streams.append(stream)


def _interleave(streams: list[list[_Statement]]) -> list[_Statement]:
    """The statements of all streams, INTERLEAVE streams at a time (the first ones not finished), one statement of
    each in turn once its operands are defined; a stream waits on earlier streams only, so some stream is always
    ready."""
    out: list[_Statement] = []
    produced = {name for s in streams for name, _, _ in s}
    defined = {o for s in streams for _, _, ops in s for o in ops} - produced   # C variables such as t
    pending = [list(reversed(s)) for s in streams if s]

    def ready(s: list[_Statement]) -> bool:
        return all(o in defined for o in s[-1][2])

    while pending:
        window = [s for s in pending[:INTERLEAVE] if ready(s)] or [next(s for s in pending if ready(s))]
        for s in window:
            statement = s.pop()
            out.append(statement)
            defined.add(statement[0])
        pending = [s for s in pending if s]
    return out


@dataclass(frozen=True)
class SingleRunBlock:
    """Lane groups a single run evaluates in one function (their indices in the plan, in stage order) and that
    function's body."""

    groups: tuple[int, ...]
    lines: tuple[str, ...]


def _block(flow: _Flow, chosen: tuple[int, ...], buffers: set[str]) -> SingleRunBlock:
    """The body: the used statements interleaved, then the store of every written element's final value."""
    assert {b for b, _ in flow.written} <= buffers, "a single-run block writes outside its buffers"
    used = {o for s in flow.streams for _, _, ops in s for o in ops} | {flow.values[k] for k in flow.written}
    body = [text for name, text, _ in _interleave(flow.streams) if name in used]
    stores = [f"{buffer}[{index}] = {flow.values[(buffer, index)]};" for buffer, index in flow.written]
    return SingleRunBlock(chosen, tuple(body + stores))


def single_run_tasks(plan: Plan, lane_args: dict[str, tuple[str, ...]], lane_results: dict[str, tuple[str, ...]],
                     out_buffer: dict[str, str],
                     contiguous: Callable[[tuple[int, ...]], bool]) -> SingleRunBlock | None:
    """The body of ``tasks_single(frame, diag)``: the task groups of at most MAX_LANES lanes (a single run's:
    too few lanes to vectorise) as straight-line statements, then the stores of every element they write; None
    when there are fewer than two such groups or the body would exceed MAX_STATEMENTS. The task groups read
    only what the stage had before its task phase (states, estimates, time rows, parameters) and write only their
    own rows, the receivers' term rows and diag, so they may run in any order."""
    flow = _Flow()
    chosen = tuple(g.index for g in plan.groups if g.kind == "task" and g.stage is not None
                   and len(g.slots) <= MAX_LANES)
    if len(chosen) < 2:
        return None
    for g in plan.groups:
        if g.index in chosen:
            _group(flow, g, lane_args[g.kind], lane_results[g.kind], out_buffer, contiguous)
            if flow.count > MAX_STATEMENTS:
                return None
    return _block(flow, chosen, {"frame", "diag"})


#: the output rows of each kind's time function (eq. (prescribed performance on the tasks); Section 2.5's rho)
TIME_OUT = {"observer_time": "rho", "task": "funnel"}


def _time_in(g: Group, lane: int, k: int, c: int) -> tuple[str, int]:
    """Input k of a time function (0: t, 1: the parameters, 2: the exponentials kept by recurrence), nonzero c, in
    ``lane`` of group g."""
    return ("frame", g.rows[("t", "p", "E")[k]] + c * len(g.slots) + lane)


def _time_out(g: Group, lane: int, k: int, c: int) -> list[tuple[str, int]]:
    """Where nonzero c of a time function's value goes: the group's rho or funnel rows."""
    return [("frame", g.rows[TIME_OUT[g.kind]] + c * len(g.slots) + lane)]


def single_run_time(plan: Plan) -> SingleRunBlock | None:
    """The body of ``time_single(frame, t)``: the time functions (rho_r^i(t), Gamma_psi(t)) of the groups of at
    most MAX_LANES lanes, each group's t rows set to t as time_functions() does; None as for the tasks. Each
    reads only t and its parameters and writes its own rows."""
    flow = _Flow()
    chosen = tuple(g.index for g in plan.groups if g.time is not None and len(g.slots) <= MAX_LANES)
    if len(chosen) < 2:
        return None
    for g in plan.groups:
        if g.index not in chosen:
            continue
        m, fn = len(g.slots), g.time
        assert fn is not None
        for k in range(m):
            flow.write("frame", g.rows["t"] + k, "t")
        for lane in range(m):
            _lane(flow, fn, functools.partial(_time_in, g, lane), functools.partial(_time_out, g, lane))
        if flow.count > MAX_STATEMENTS:
            return None
    return _block(flow, chosen, {"frame"})
