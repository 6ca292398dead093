"""Robustness in CasADi: each literal's rho (eq. (robustness)) as an SX expression with its numbers as parameters (one
kernel serves every agent of a structure), and the smooth minimum -(1/eta) ln sum exp(-eta rho_j) of a conjunction,
max-shifted."""
from __future__ import annotations

from typing import Mapping

import casadi as ca

from stlgen.stl.forms import PredicateForm
from stlgen.stl.norms import NORM_GUARD, guarded_norm
from stlgen.stl.syntax import Literal, Negation

__all__ = ["NORM_GUARD", "form_of", "guarded_norm", "literal_expression", "literal_numbers", "literal_shape",
           "numbers_symbols", "predicate_expression", "smooth_min_sx"]

# ----------------------------------------------------------------------------------------------------------
# Symbolic robustness (CasADi)
# ----------------------------------------------------------------------------------------------------------
def predicate_expression(
    form: PredicateForm, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """P(x) for one predicate form, as a CasADi expression (robust semantics rho^mu = P, Section 2.1)."""
    return form.expression(states, dict(numbers or {}))


def literal_expression(
    literal: Literal, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """rho of a literal: P for a predicate, -P for its negation (Section 2.1)."""
    if isinstance(literal, Negation):
        return -predicate_expression(literal.predicate.form, states, numbers)
    return predicate_expression(literal.form, states, numbers)


def literal_numbers(lit) -> list[float]:
    """The numbers of a literal's form, in the order :func:`numbers_symbols` reads them back."""
    return form_of(lit).numbers()


def numbers_symbols(lit, par, pos, dims_of):
    """Symbols that replace the literal's numbers, read from the parameter vector at ``pos``."""
    return form_of(lit).number_symbols(par, pos, dims_of)


def form_of(literal: Literal) -> PredicateForm:
    return literal.predicate.form if isinstance(literal, Negation) else literal.form


def literal_shape(literal: Literal, roles: Mapping[str, object]) -> tuple:
    """What code built from a literal depends on besides its numbers: the form, negation, the roles of its agents
    (``roles`` maps agent id -> role) and, for norms, squared or not; for general predicates their function."""
    form = form_of(literal)
    extra = form.structure()
    return (type(form).__name__, isinstance(literal, Negation), tuple(roles[a] for a in form.agents), extra)


def smooth_min_sx(values: ca.SX, eta) -> ca.SX:
    """Smooth conjunction -(1/eta) ln sum_j exp(-eta v_j) (Section 2.1), symbolic, with the shift by the minimum
    (exact for one value). The numeric twin is :func:`stlgen.stl.semantics.smooth_min`."""
    if values.numel() == 1:
        return values
    m = ca.mmin(values)
    return m - ca.log(ca.sum1(ca.exp(-eta * (values - m)))) / eta
