"""Robustness in CasADi: each literal's rho (eq. (robustness)) as an SX expression with its numbers as parameters (one
kernel serves every agent of a structure), and the smooth minimum -(1/eta) ln sum exp(-eta rho_j) of a conjunction,
max-shifted."""
from __future__ import annotations

from typing import Mapping

import casadi as ca

from stlgen.stl.forms import Ball, General, Linear, PredicateForm, Relative
from stlgen.stl.syntax import Literal, Negation

#: guard added under the square root of non-squared norms, sqrt(v.v + NORM_GUARD**2): the gradient of
#: ||v|| does not exist at v = 0 (docs/numerics.md, "Norm predicates"). The guarded value is never larger than the
#: exact norm plus NORM_GUARD, so the robustness is conservative by at most 1e-9.
NORM_GUARD = 1e-9


# ----------------------------------------------------------------------------------------------------------
# Symbolic robustness (CasADi)
# ----------------------------------------------------------------------------------------------------------
def guarded_norm(v: ca.SX) -> ca.SX:
    """sqrt(v.v + NORM_GUARD^2): a norm with a gradient everywhere (docs/numerics.md, "Norm predicates")."""
    return ca.sqrt(ca.dot(v, v) + NORM_GUARD**2)


def predicate_expression(
    form: PredicateForm, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """P(x) for one predicate form, as a CasADi expression (robust semantics rho^mu = P, Section 2.1)."""
    nums = dict(numbers or {})
    if isinstance(form, Ball):
        c = nums.get("center", ca.DM(form.center))
        bound = nums.get("bound", form.bound)
        v = states[form.agent] - c
        return bound - (ca.dot(v, v) if form.squared else guarded_norm(v))
    if isinstance(form, Relative):
        d = nums.get("offset", ca.DM(form.offset))
        bound = nums.get("bound", form.bound)
        v = states[form.agent] - states[form.other] - d
        return bound - (ca.dot(v, v) if form.squared else guarded_norm(v))
    if isinstance(form, Linear):
        b = nums.get("b", form.offset)
        coefs = nums.get("coefficients")
        terms = [ca.dot(coefs[idx] if coefs is not None else ca.DM(coef), states[agent])
                 for idx, (agent, coef) in enumerate(form.coefficients)]
        total = terms[0]  # a linear predicate has at least one coefficient vector
        for term in terms[1:]:
            total = total + term
        return b - total
    if isinstance(form, General):
        return form.function(*[states[a] for a in form.agents])
    raise TypeError(f"unknown predicate form {form!r}")


def literal_expression(
    literal: Literal, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """rho of a literal: P for a predicate, -P for its negation (Section 2.1)."""
    if isinstance(literal, Negation):
        return -predicate_expression(literal.predicate.form, states, numbers)
    return predicate_expression(literal.form, states, numbers)


def literal_numbers(lit) -> list[float]:
    """The numbers of a literal's form, in the order :func:`numbers_symbols` reads them back."""
    form = form_of(lit)
    if isinstance(form, Ball):
        return [*form.center, form.bound]
    if isinstance(form, Relative):
        return [*form.offset, form.bound]
    if isinstance(form, Linear):
        return [v for _a, coef in form.coefficients for v in coef] + [form.offset]
    return []


def numbers_symbols(lit, par, pos, dims_of):
    """Symbols that replace the literal's numbers, read from the parameter vector at ``pos``."""
    form = form_of(lit)
    if isinstance(form, Ball):
        n = dims_of(form.agent)
        return {"center": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1
    if isinstance(form, Relative):
        n = dims_of(form.agent)
        return {"offset": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1
    if isinstance(form, Linear):
        coefs = []
        for a, _c in form.coefficients:
            n = dims_of(a)
            coefs.append(par[pos:pos + n])
            pos += n
        return {"coefficients": coefs, "b": par[pos]}, pos + 1
    return {}, pos


def form_of(literal: Literal) -> PredicateForm:
    return literal.predicate.form if isinstance(literal, Negation) else literal.form


def literal_shape(literal: Literal, roles: Mapping[str, object]) -> tuple:
    """What code built from a literal depends on besides its numbers: the form, negation, the roles of its agents
    (``roles`` maps agent id -> role) and, for norms, squared or not; for general predicates their function."""
    form = form_of(literal)
    extra: tuple[object, ...]
    if isinstance(form, General):
        extra = (form.function.serialize(),)
    elif isinstance(form, (Ball, Relative)):
        extra = (form.squared,)
    else:
        extra = ()
    return (type(form).__name__, isinstance(literal, Negation), tuple(roles[a] for a in form.agents), extra)


def smooth_min_sx(values: ca.SX, eta) -> ca.SX:
    """Smooth conjunction -(1/eta) ln sum_j exp(-eta v_j) (Section 2.1), symbolic, with the shift by the minimum
    (exact for one value). The numeric twin is :func:`stlgen.stl.semantics.smooth_min`."""
    if values.numel() == 1:
        return values
    m = ca.mmin(values)
    return m - ca.log(ca.sum1(ca.exp(-eta * (values - m)))) / eta
