"""The robustness tightening rho^t of one conjunct (Assumption 5 of the paper, Example 1).

With ||x_tilde_r|| < delta_r(t) for every estimated agent r, ``rho_hat - rho^t > 0`` must imply ``rho > 0``:

- a squared ball / relative ball ``R^2 - ||z||^2`` with z shifted by at most d = sum_r delta_r: Example 1's
  ``2 R d - d^2``, kept as ``R^2 - max(R - d, 0)^2`` beyond the radius (C^1, and the implication holds vacuously);
- its negation ``||z||^2 - R^2`` (outside the ball): ``2 R d + d^2``, exact: rho_hat - rho^t > 0 means
  ||z_hat|| > R + d, so ||z|| >= ||z_hat|| - d > R;
- a non-squared norm (Lipschitz constant 1 in each agent), a half-space (constant ||a_r|| in agent r) and a general
  predicate with a given Lipschitz constant L: ``rho^t = sum_r L_r delta_r``.
"""
from __future__ import annotations

from stlgen.design.funnels import Tightening
from stlgen.errors import AssumptionError
from stlgen.problem.problem import Problem
from stlgen.stl.forms import Ball, Relative
from stlgen.stl.robustness import form_of
from stlgen.stl.syntax import Negation

HINT = "give a Lipschitz constant for the predicate (spec key `lipschitz`) or use a ball/relative/linear form"


def tightening_for(literal, owner: str, estimated: set[str], problem: Problem) -> Tightening:
    """rho^t of ``literal`` in the task of ``owner``, whose estimated agents are ``estimated`` (Assumption 5)."""
    form = form_of(literal)
    negated = isinstance(literal, Negation)
    used = [a for a in form.agents if a in estimated]
    if not used:
        return Tightening("none", 0.0, ())
    if isinstance(form, (Ball, Relative)):
        w = tuple((a, 1.0) for a in used)
        if not form.squared:
            return Tightening("lipschitz", 0.0, w)
        return Tightening("radius_squared_outside" if negated else "radius_squared", form.radius, w)
    bounds = [form.gradient_bound(a, None) for a in used]  # sup ||dP/dx_a||, the form's own (stlgen.stl.forms)
    if any(b is None for b in bounds):
        raise AssumptionError(
            5, f"task of agent {owner}: predicate {literal.text!r} uses estimated states of "
               f"{', '.join(used)} and has no derivable tightening (no closed form, no Lipschitz constant)",
            hint=HINT)
    return Tightening("lipschitz", 0.0, tuple((a, float(b)) for a, b in zip(used, bounds, strict=True)
                                              if b is not None))
