"""The sympy side of the reference backend (Section 2 objects in sympy): CasADi functions read instruction by
instruction into sympy (:func:`casadi_to_sympy`), the predicates P(x) of Section 2.1 written again from their
numbers (:func:`predicate_sympy`, :func:`literal_sympy`), and a numpy ``lambdify`` that keeps every double exact.

Shared by the reference laws (:mod:`stlgen.reference.observer`, :mod:`stlgen.reference.task`,
:mod:`stlgen.reference.agent`); none of it uses the CasADi expression builders of :mod:`stlgen.laws.kernels`.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import sympy as sp

from stlgen.stl.forms import Ball, General, Linear, Relative
from stlgen.stl.robustness import NORM_GUARD
from stlgen.stl.syntax import Negation
from stlgen.sympy_bridge import casadi_to_sympy, number

__all__ = ["predicate_sympy", "literal_sympy"]


def _norm_power(v: Sequence[sp.Expr], squared: bool) -> sp.Expr:
    vv = sp.Add(*[c**2 for c in v])
    return vv if squared else sp.sqrt(vv + number(NORM_GUARD) ** 2)


def predicate_sympy(form, states: Mapping[str, Sequence[sp.Expr]]) -> sp.Expr:
    """P(x) of a predicate form (Ball, Relative, Linear, General) over sympy states (agent id -> entries)."""
    if isinstance(form, Ball):
        x = states[form.agent]
        v = [x[k] - number(c) for k, c in enumerate(form.center)]
        return number(form.bound) - _norm_power(v, form.squared)
    if isinstance(form, Relative):
        x, y = states[form.agent], states[form.other]
        v = [x[k] - y[k] - number(c) for k, c in enumerate(form.offset)]
        return number(form.bound) - _norm_power(v, form.squared)
    if isinstance(form, Linear):
        total = sp.Integer(0)
        for agent, coef in form.coefficients:
            x = states[agent]
            total += sp.Add(*[number(a) * x[k] for k, a in enumerate(coef)])
        return number(form.offset) - total
    if isinstance(form, General):
        (out, *_rest) = casadi_to_sympy(form.function, [list(states[a]) for a in form.agents])
        if out.shape != (1, 1):
            raise ValueError(f"general predicate {form.text!r} returns shape {out.shape}, expected a scalar")
        return out[0, 0]
    raise TypeError(f"unknown predicate form {form!r}")


def literal_sympy(literal, states) -> sp.Expr:
    """rho of a literal: P for a predicate, -P for its negation."""
    if isinstance(literal, Negation):
        return -predicate_sympy(literal.predicate.form, states)
    return predicate_sympy(literal.form, states)
