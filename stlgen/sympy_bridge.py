"""CasADi SX to sympy, instruction by instruction: the independent reference and the remark's hypothesis check read a
CasADi expression as sympy without sharing its derivation. A leaf above stl."""
from __future__ import annotations

import math
from typing import Callable, Sequence

import casadi as ca
import sympy as sp
from sympy.printing.numpy import NumPyPrinter


# ----------------------------------------------------------------------------------------------------------
# CasADi Function -> sympy, by walking the instruction list
# ----------------------------------------------------------------------------------------------------------
def _indicator(rel) -> sp.Expr:
    return sp.Piecewise((sp.Integer(1), rel), (sp.Integer(0), True))


def _truthy(a) -> sp.Basic:
    return sp.Ne(a, 0)


_UNARY: dict[int, Callable] = {
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_NEG: lambda a: -a,
    ca.OP_SQ: lambda a: a**2,
    ca.OP_TWICE: lambda a: 2 * a,
    ca.OP_INV: lambda a: 1 / a,
    ca.OP_SQRT: sp.sqrt,
    ca.OP_EXP: sp.exp,
    ca.OP_LOG: sp.log,
    ca.OP_SIN: sp.sin,
    ca.OP_COS: sp.cos,
    ca.OP_TAN: sp.tan,
    ca.OP_ASIN: sp.asin,
    ca.OP_ACOS: sp.acos,
    ca.OP_ATAN: sp.atan,
    ca.OP_SINH: sp.sinh,
    ca.OP_COSH: sp.cosh,
    ca.OP_TANH: sp.tanh,
    ca.OP_ASINH: sp.asinh,
    ca.OP_ACOSH: sp.acosh,
    ca.OP_ATANH: sp.atanh,
    ca.OP_FABS: sp.Abs,
    ca.OP_SIGN: sp.sign,
    ca.OP_FLOOR: sp.floor,
    ca.OP_CEIL: sp.ceiling,
    ca.OP_ERF: sp.erf,
    ca.OP_EXPM1: lambda a: sp.exp(a) - 1,
    ca.OP_LOG1P: lambda a: sp.log(1 + a),
    ca.OP_NOT: lambda a: _indicator(sp.Eq(a, 0)),
}


_BINARY: dict[int, Callable] = {
    ca.OP_ADD: lambda a, b: a + b,
    ca.OP_SUB: lambda a, b: a - b,
    ca.OP_MUL: lambda a, b: a * b,
    ca.OP_DIV: lambda a, b: a / b,
    ca.OP_POW: lambda a, b: a**b,
    ca.OP_CONSTPOW: lambda a, b: a**b,
    ca.OP_FMIN: sp.Min,
    ca.OP_FMAX: sp.Max,
    ca.OP_ATAN2: sp.atan2,
    ca.OP_HYPOT: lambda a, b: sp.sqrt(a**2 + b**2),
    ca.OP_COPYSIGN: lambda a, b: sp.Abs(a) * sp.Piecewise((-1, b < 0), (1, True)),
    ca.OP_LT: lambda a, b: _indicator(sp.Lt(a, b)),
    ca.OP_LE: lambda a, b: _indicator(sp.Le(a, b)),
    ca.OP_EQ: lambda a, b: _indicator(sp.Eq(a, b)),
    ca.OP_NE: lambda a, b: _indicator(sp.Ne(a, b)),
    ca.OP_AND: lambda a, b: _indicator(sp.And(_truthy(a), _truthy(b))),
    ca.OP_OR: lambda a, b: _indicator(sp.Or(_truthy(a), _truthy(b))),
    ca.OP_IF_ELSE_ZERO: lambda c, a: sp.Piecewise((a, _truthy(c)), (sp.Integer(0), True)),
}


_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _constant(value: float) -> sp.Expr:
    if math.isfinite(value) and value == int(value) and abs(value) < 2**53:
        return sp.Integer(int(value))
    if math.isnan(value):
        return sp.nan
    if math.isinf(value):
        return sp.oo if value > 0 else -sp.oo
    return sp.Float(value)  # 53-bit: exactly the double (printed exactly by _ExactPrinter)


def casadi_to_sympy(f: ca.Function, inputs: Sequence[Sequence[sp.Expr]]) -> list[sp.Matrix]:
    """The outputs of the CasADi function ``f`` as dense sympy matrices, for the given inputs.

    ``inputs[k]`` holds the entries of input k in column-major (CasADi) order. ``f`` is read instruction by
    instruction (``f.instruction_id/input/output/constant``); an MX function is expanded to SX first. An opcode
    without a sympy counterpart raises :class:`NotImplementedError` naming it.
    """
    if not f.is_a("SXFunction"):
        try:
            f = f.expand()
        except Exception as exc:  # pragma: no cover - CasADi decides what expands
            raise NotImplementedError(f"cannot expand CasADi function {f.name()!r} to SX: {exc}") from exc
    if len(inputs) != f.n_in():
        raise ValueError(f"{f.name()}: {f.n_in()} inputs expected, got {len(inputs)}")
    in_entries = []
    for k in range(f.n_in()):
        spk = f.sparsity_in(k)
        vals = list(inputs[k])
        if len(vals) != spk.numel():
            raise ValueError(f"{f.name()}: input {k} has {spk.numel()} entries, got {len(vals)}")
        rows, cols = spk.row(), spk.get_col()
        in_entries.append([vals[r + c * spk.size1()] for r, c in zip(rows, cols, strict=True)])
    outs = []
    out_pos = []
    for k in range(f.n_out()):
        spk = f.sparsity_out(k)
        outs.append(sp.zeros(spk.size1(), spk.size2()))
        out_pos.append(list(zip(spk.row(), spk.get_col(), strict=True)))
    work: dict[int, sp.Expr] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_INPUT:
            work[o[0]] = in_entries[i[0]][i[1]]
        elif op == ca.OP_OUTPUT:
            r, c = out_pos[o[0]][o[1]]
            outs[o[0]][r, c] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = _constant(float(f.instruction_constant(k)))
        elif op in _UNARY:
            work[o[0]] = _UNARY[op](work[i[0]])
        elif op in _BINARY:
            work[o[0]] = _BINARY[op](work[i[0]], work[i[1]])
        else:
            name = _OP_NAMES.get(op, f"opcode {op}")
            raise NotImplementedError(
                f"CasADi function {f.name()!r}: instruction {k} uses {name}, which the sympy reference does not "
                "translate")
    return outs


# ----------------------------------------------------------------------------------------------------------
# Predicates in sympy, from their numbers
# ----------------------------------------------------------------------------------------------------------
def number(v: float) -> sp.Expr:
    """The double ``v`` as an exact sympy constant."""
    return _constant(float(v))


# ----------------------------------------------------------------------------------------------------------
# lambdify with exact constants
# ----------------------------------------------------------------------------------------------------------
class _ExactPrinter(NumPyPrinter):
    """NumPy printer that writes every float constant with ``repr`` (17 significant digits where needed), so the
    generated function uses exactly the double the problem or the design gave (sympy prints 15 digits)."""

    def _print_Float(self, expr):
        return repr(float(expr))


def lambdify_exact(args, exprs):
    printer = _ExactPrinter({"fully_qualified_modules": False, "inline": True, "allow_unknown_functions": True,
                             "user_functions": {}})
    return sp.lambdify(args, list(exprs), modules="numpy", printer=printer, cse=True)
