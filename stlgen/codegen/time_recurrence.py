"""The time functions' exponentials exp(alpha t + beta) by recurrence along the simulation's fixed step
(docs/performance.md, "Time functions: exponentials by recurrence").

The time functions (the observers' funnels rho_r^i(t) = (rho0 - rho_inf) exp(-l t) + rho_inf, Section 2.5; the
tasks' Gamma_psi(t), the smooth minimum of the conjunct funnels gamma_j(t) - rho^t_j(t) of eq. (prescribed
performance on the tasks), whose tightening holds the observer's bound) are evaluated at every distinct stage time of
the fixed-step loop, and most of their elementary function calls are exponentials of an argument affine in t. Along
the step h such an exponential obeys the exact identity exp(alpha (t + s) + beta) = exp(alpha t + beta) exp(alpha s),
so the simulation keeps each one as a value E ("anchor") at the step's start t_k and multiplies: E(t_k + h / 2) =
E(t_k) exp(alpha h / 2), E(t_{k+1}) = E(t_k) exp(alpha h), the two factors computed once per run. Every
ANCHOR_EVERY steps the anchor is evaluated directly, so a product carries fewer than ANCHOR_EVERY roundings (the
error bound is derived in docs/performance.md).

This module finds those exponentials in a time function by replaying its CasADi instructions as SX expressions, and
returns three functions: the time function with each such exponential read from an input E, the direct
exponentials (t, p) -> E (the same instructions as the original's, so the composition is the original function bit
for bit) and the step factors (s, p) -> exp(alpha s).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

#: the anchor is evaluated directly every this many steps (docs/performance.md: the bound grows with it)
ANCHOR_EVERY = 32


@dataclass(frozen=True)
class TimeRecurrence:
    """A time function (t, p) -> values split at its exponentials affine in t: ``function`` (t, p, E) -> values,
    ``exponentials`` (t, p) -> E and ``factors`` (s, p) -> exp(alpha s), one per exponential."""

    function: ca.Function
    exponentials: ca.Function
    factors: ca.Function
    count: int


def _replay(fn: ca.Function, t: ca.SX, p: ca.SX) -> tuple[list[ca.SX], list[ca.SX], list[ca.SX]]:
    """The outputs of ``fn`` rebuilt instruction by instruction, each exponential of an argument affine in t (and
    free of the exponentials replaced before it) replaced by a new symbol; returns (outputs by nonzero, the symbols,
    their arguments)."""
    inputs = (t, p)
    work: dict[int, ca.SX] = {}
    outputs = [ca.SX.zeros(fn.nnz_out(k)) for k in range(fn.n_out())]
    symbols: list[ca.SX] = []
    arguments: list[ca.SX] = []
    for j in range(fn.n_instructions()):
        op, ins, outs = fn.instruction_id(j), fn.instruction_input(j), fn.instruction_output(j)
        if op == ca.OP_INPUT:
            work[outs[0]] = inputs[ins[0]][ins[1]]
        elif op == ca.OP_OUTPUT:
            outputs[outs[0]][outs[1]] = work[ins[0]]
        elif op == ca.OP_CONST:
            work[outs[0]] = ca.SX(fn.instruction_constant(j))
        elif op == ca.OP_EXP and _affine_in_t(work[ins[0]], t, symbols):
            symbol = ca.SX.sym(f"E{len(symbols)}")
            symbols.append(symbol)
            arguments.append(work[ins[0]])
            work[outs[0]] = symbol
        elif len(ins) == 1:
            work[outs[0]] = ca.SX.unary(op, work[ins[0]])
        else:
            work[outs[0]] = ca.SX.binary(op, work[ins[0]], work[ins[1]])
    return outputs, symbols, arguments


def _affine_in_t(argument: ca.SX, t: ca.SX, replaced: list[ca.SX]) -> bool:
    """An argument alpha(p) t + beta(p): it depends on t, its derivative in t does not, and it reads no replaced
    exponential."""
    if not ca.depends_on(argument, t):
        return False
    if replaced and ca.depends_on(argument, ca.vertcat(*replaced)):
        return False
    return not ca.depends_on(ca.jacobian(argument, t), t)


def time_recurrence(fn: ca.Function) -> TimeRecurrence | None:
    """The split of time function ``fn`` (t, p) -> values at its exponentials affine in t; None when it has none."""
    t = ca.SX.sym("t")
    p = ca.SX.sym("p", fn.nnz_in(1))
    outputs, symbols, arguments = _replay(fn, t, p)
    if not symbols:
        return None
    e = ca.vertcat(*symbols)
    name = fn.name()
    function = ca.Function(f"{name}_recurrent", [t, p, e], outputs, ["t", "p", "E"], fn.name_out())
    exponentials = ca.Function(f"{name}_exponentials", [t, p], [ca.exp(ca.vertcat(*arguments))], ["t", "p"], ["E"])
    s = ca.SX.sym("s")
    slopes = ca.vertcat(*[ca.jacobian(a, t) for a in arguments])
    factors = ca.Function(f"{name}_factors", [s, p], [ca.exp(slopes * s)], ["s", "p"], ["factor"])
    return TimeRecurrence(function, exponentials, factors, len(symbols))
