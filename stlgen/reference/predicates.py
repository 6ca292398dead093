"""The reference's own reading of each predicate form (Section 2.1), written again from the form's numbers and
never from :mod:`stlgen.stl.forms`' methods: P(x) in sympy (:func:`predicate_sympy`, :func:`literal_sympy`; CasADi
functions of general predicates read instruction by instruction, :func:`casadi_to_sympy`) and in numpy at a point,
the weight of each agent in the Lipschitz tightening (Assumption 5), the radius of a squared norm (Example 1), the
closed-form sup (rho^opt) and the sup of ||dP/dx_j|| over boxes (the network bounds). One table,
:data:`REFERENCE_FORMS`, per form: a new form adds its row here (docs/architecture.md).

Shared by the reference laws (:mod:`stlgen.reference.observer`, :mod:`stlgen.reference.task`,
:mod:`stlgen.reference.agent`); none of it uses the CasADi expression builders of :mod:`stlgen.laws.kernels`.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from stlgen.stl.forms import Ball, General, Linear, Relative
from stlgen.stl.robustness import NORM_GUARD
from stlgen.stl.syntax import Negation
from stlgen.sympy_bridge import casadi_to_sympy, number

__all__ = ["REFERENCE_FORMS", "FormTwin", "literal_sympy", "predicate_sympy", "twin"]


def _norm_power(v: Sequence[sp.Expr], squared: bool) -> sp.Expr:
    vv = sp.Add(*[c**2 for c in v])
    return vv if squared else sp.sqrt(vv + number(NORM_GUARD) ** 2)


def _ball_sympy(form, states):
    x = states[form.agent]
    v = [x[k] - number(c) for k, c in enumerate(form.center)]
    return number(form.bound) - _norm_power(v, form.squared)


def _relative_sympy(form, states):
    x, y = states[form.agent], states[form.other]
    v = [x[k] - y[k] - number(c) for k, c in enumerate(form.offset)]
    return number(form.bound) - _norm_power(v, form.squared)


def _linear_sympy(form, states):
    total = sp.Integer(0)
    for agent, coef in form.coefficients:
        x = states[agent]
        total += sp.Add(*[number(a) * x[k] for k, a in enumerate(coef)])
    return number(form.offset) - total


def _general_sympy(form, states):
    (out, *_rest) = casadi_to_sympy(form.function, [list(states[a]) for a in form.agents])
    if out.shape != (1, 1):
        raise ValueError(f"general predicate {form.text!r} returns shape {out.shape}, expected a scalar")
    return out[0, 0]


def _norm_value(form, v: np.ndarray) -> float:
    norm = float(np.sqrt(v @ v))
    return form.bound - (norm * norm if form.squared else norm)


def _corners(lo, hi):
    return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)


def _ball_gradient(form, agent, boxes) -> float:
    if not form.squared:
        return 1.0
    pts = _corners(*boxes[agent])
    return float(np.max(2.0 * np.linalg.norm(pts - np.array(form.center), axis=1)))


def _relative_gradient(form, agent, boxes) -> float:
    if not form.squared:
        return 1.0
    pa, pb = _corners(*boxes[form.agent]), _corners(*boxes[form.other])
    diff = pa[:, None, :] - pb[None, :, :] - np.array(form.offset)
    return float(np.max(2.0 * np.linalg.norm(diff, axis=2)))


def _squared_radius(form) -> float | None:
    return (math.sqrt(form.bound) if form.bound > 0 else 0.0) if form.squared else None


@dataclass(frozen=True)
class FormTwin:
    """One form as the reference reads it (each function takes the form first).

    ``weight(form, agent)``: the Lipschitz constant of the tightening's argument in x_agent (1 for norms, whose
    argument z moves by at most the error; ||a_j|| for half-spaces; the given constant for general predicates;
    None unknown). ``gradient(form, agent, boxes)``: sup ||dP/dx_agent|| over the corners of the boxes (inf
    unknown). ``supremum(form)``: sup P in closed form (inf unbounded, None unknown). ``squared_radius(form)``: R of
    R^2 - ||z||^2, for Example 1's tightening, None for every other form."""

    sympy: Callable[..., sp.Expr]
    value: Callable[..., float]
    weight: Callable[..., "float | None"]
    gradient: Callable[..., float]
    supremum: Callable[..., "float | None"]
    squared_radius: Callable[..., "float | None"]


REFERENCE_FORMS: Mapping[type, FormTwin] = {
    Ball: FormTwin(
        _ball_sympy,
        lambda f, x: _norm_value(f, np.asarray(x[f.agent], float) - np.asarray(f.center)),
        lambda f, a: 1.0, _ball_gradient, lambda f: float(f.bound), _squared_radius),
    Relative: FormTwin(
        _relative_sympy,
        lambda f, x: _norm_value(f, np.asarray(x[f.agent], float) - np.asarray(x[f.other], float)
                                 - np.asarray(f.offset)),
        lambda f, a: 1.0, _relative_gradient, lambda f: float(f.bound), _squared_radius),
    Linear: FormTwin(
        _linear_sympy,
        lambda f, x: f.offset - sum(float(np.asarray(c) @ np.asarray(x[a], float)) for a, c in f.coefficients),
        lambda f, a: float(np.linalg.norm(dict(f.coefficients)[a])),
        lambda f, a, boxes: float(np.linalg.norm(dict(f.coefficients)[a])), lambda f: math.inf, lambda f: None),
    General: FormTwin(
        _general_sympy,
        lambda f, x: float(f.function(*[np.asarray(x[a], float) for a in f.agents])),
        lambda f, a: None if f.lipschitz is None else float(f.lipschitz),
        lambda f, a, boxes: math.inf if f.lipschitz is None else float(f.lipschitz),
        lambda f: None if f.optimum is None else float(f.optimum), lambda f: None),
}


def twin(form) -> FormTwin:
    """The reference's reading of ``form``; a TypeError names a form the reference has no row for."""
    try:
        return REFERENCE_FORMS[type(form)]
    except KeyError:
        raise TypeError(f"the reference has no reading of the predicate form {type(form).__name__} "
                        "(stlgen.reference.predicates.REFERENCE_FORMS)") from None


def predicate_sympy(form, states: Mapping[str, Sequence[sp.Expr]]) -> sp.Expr:
    """P(x) of a predicate form over sympy states (agent id -> entries)."""
    return twin(form).sympy(form, states)


def literal_sympy(literal, states) -> sp.Expr:
    """rho of a literal: P for a predicate, -P for its negation."""
    if isinstance(literal, Negation):
        return -predicate_sympy(literal.predicate.form, states)
    return predicate_sympy(literal.form, states)
