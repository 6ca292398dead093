"""An experiment of benchmarks/packed_calls.py, not part of the generated code: the *packed* body of a lane
kernel, one lane's instructions with independent calls of the same elementary function evaluated together as one
short vector.

A lane kernel (:mod:`stlgen.codegen.lanes`) vectorises across lanes; a single run has only one to three lanes in
most of its groups (one task of each structure, one time function per structure), so there its loop runs one lane
at a time and every exp, log, sin, ... is a scalar call. Yet within one lane the calls are often independent of
each other: the smooth minimum's exps of its conjuncts (Section 2.1), the exps of the conjuncts' funnels
gamma_j(t) (eq. (prescribed performance on the tasks)), an agent's sin and cos. The packed body reads the
instruction list as a dependency graph (static single assignment: one value per instruction), schedules the cheap
operations as early as they are ready and delays the elementary functions until nothing cheap is left, then
evaluates the ready calls of one function in one loop over a small array (``#pragma omp simd``: one vector call).

Every value is computed by the same operation on the same operands as in the CasADi order; only independent
instructions change places. With stlgen's own elementary functions (the strict profile: the same code for a scalar
and for each vector element, no fused multiply-add) the results are bit for bit those of the plain lane loop.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import casadi as ca

from stlgen.codegen.lanes import instruction_c

#: the functions whose independent calls are packed (stlgen's own, vectorisable, in both profiles)
PACKED_FUNCTIONS = {
    ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_LOG1P: "log1p", ca.OP_SIN: "sin", ca.OP_COS: "cos",
    ca.OP_ATAN: "atan", ca.OP_TANH: "tanh",
}
#: the argument that fills a pack's unused elements (finite for every packed function)
_PAD = "1.0"


@dataclass(frozen=True)
class _Graph:
    """The instruction list as a graph: per instruction its operation, the instructions its operands come from,
    and how many instructions use its value."""

    ops: tuple[int, ...]
    operands: tuple[tuple[int, ...], ...]
    uses: tuple[int, ...]


def _graph(f: ca.Function) -> _Graph:
    defined: dict[int, int] = {}  # work variable -> the instruction that last wrote it
    ops, operands, uses = [], [], [0] * f.n_instructions()
    for k in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        src: tuple[int, ...] = ()
        if op not in (ca.OP_INPUT, ca.OP_CONST):
            src = tuple(defined[w] for w in ins)
        for s in src:
            uses[s] += 1
        if op != ca.OP_OUTPUT:
            defined[outs[0]] = k
        ops.append(op)
        operands.append(src)
    return _Graph(tuple(ops), tuple(operands), tuple(uses))


def _schedule(g: _Graph) -> list[list[int]]:
    """Steps of one instruction (cheap) or of several calls of one packed function: cheap instructions as soon as
    they are ready (in CasADi's order), packed calls only when no cheap one is ready, the function with the most
    ready calls first."""
    n = len(g.ops)
    waiting = [len(set(s)) for s in g.operands]
    users: list[list[int]] = [[] for _ in range(n)]
    for k, src in enumerate(g.operands):
        for s in set(src):
            users[s].append(k)
    cheap: list[int] = []
    calls: dict[int, list[int]] = {}

    def release(k: int) -> None:
        if g.ops[k] in PACKED_FUNCTIONS:
            calls.setdefault(g.ops[k], []).append(k)
        else:
            heapq.heappush(cheap, k)

    for k in range(n):
        if waiting[k] == 0:
            release(k)
    steps: list[list[int]] = []
    while cheap or calls:
        if cheap:
            step = [heapq.heappop(cheap)]
        else:
            op = max(calls, key=lambda o: (len(calls[o]), -min(calls[o])))
            step = sorted(calls.pop(op))
        steps.append(step)
        for k in step:
            for u in users[k]:
                waiting[u] -= 1
                if waiting[u] == 0:
                    release(u)
    return steps


def packable(f: ca.Function) -> bool:
    """Whether some packed function has two calls that can be evaluated together."""
    return any(len(s) > 1 for s in _schedule(_graph(f)))


def _pack_size(count: int) -> int:
    return 2 if count <= 2 else -(-count // 4) * 4


def packed_statements(f: ca.Function, symbol: str, load, store) -> list[str]:
    """The packed body's statements for one lane ``i``: each instruction as the plain lane loop writes it
    (:func:`stlgen.codegen.lanes.instruction_c`), ``load(k, c)`` and ``store(k, c)`` the element expressions of
    input k and output k at nonzero c."""
    g = _graph(f)
    out: list[str] = []
    name = {k: f"v{k}" for k in range(len(g.ops))}
    guard_open, guard_close = "#if defined(STLGEN_SIMD) || defined(STLGEN_OWN_LIBM)", "#endif"
    for number, step in enumerate(_schedule(g)):
        k0 = step[0]
        op = g.ops[k0]
        if len(step) > 1:
            size, fn = _pack_size(len(step)), PACKED_FUNCTIONS[op]
            args = [name[g.operands[k][0]] for k in step] + [_PAD] * (size - len(step))
            out.append(f"double p{number}[{size}] = {{{', '.join(args)}}}, q{number}[{size}];")
            out += ["{", "    long j;", guard_open, "#pragma omp simd", guard_close,
                    f"    for (j = 0; j < {size}; ++j) q{number}[j] = {fn}(p{number}[j]);", "}"]
            out += [f"const double {name[k]} = q{number}[{m}];" for m, k in enumerate(step)]
            continue
        ins, outs = f.instruction_input(k0), f.instruction_output(k0)
        src = [name[s] for s in g.operands[k0]]
        if op == ca.OP_OUTPUT:
            out.append(f"{store(outs[0], outs[1])} = {src[0]};")
            continue
        if g.uses[k0] == 0:
            continue  # a value no instruction reads (none in CasADi's lists, but then nothing to write)
        expr = load(ins[0], ins[1]) if op == ca.OP_INPUT else instruction_c(f, k0, src, symbol)
        out.append(f"const double {name[k0]} = {expr};")
    return out
