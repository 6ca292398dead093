"""The psi^Bound radius (Remark after Assumption 7) derived a second time, for the independent design check.

:mod:`stlgen.design.psi_bound` adds ||x_a - x_a(0)||^2 <= C_i^2 (a: the moving agents agent i knows) to a task that
is not well-posed, with C_i^2 = (d + 1)^2 + A, A = min(need + 2 max(1, need), (need + s) / 2), need = max(0, rho(0)),
s the smallest closed-form sup of the conjuncts, and d the distance from the starts of the agents i knows to the set
where every conjunct of the task as written is >= A (the other agents at agent i's view of t = 0). Here the same
rule is evaluated by another route: the robustness from :mod:`stlgen.reference.bounds` (exact norms, numpy), the
distance by scipy's SLSQP from the start (the production path uses CasADi and IPOPT). The two optimisers agree to
their tolerances, not to rounding: the comparison allows a relative 1e-4 on C_i^2 (generous, stated, not measured).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from stlgen.reference import bounds as rb
from stlgen.stl.forms import Ball
from stlgen.stl.robustness import form_of

#: relative tolerance of C^2 between the two optimisers (generous: both solve a convex program to ~1e-8)
PSI_RTOL = 1e-4


def _view(problem, owner, agents) -> dict[str, np.ndarray]:
    est = set(rb.estimated_agents(problem, owner, agents))
    return {a: np.asarray(problem.initial_estimate(owner, a) if a in est else problem.agent(a).initial_state, float)
            for a in agents}


def bound_squared(problem, owner: str, literals) -> float:
    """C^2 for the task of ``owner`` written as ``literals`` (without psi^Bound): the agents the owner knows move,
    the estimated ones stay at its view of t = 0."""
    agents = list(dict.fromkeys(a for lit in literals for a in lit.agents))
    view = _view(problem, owner, agents)
    need = max(0.0, min(rb.literal_value(lit, view) for lit in literals))
    sups = [s for s in (rb.closed_form_sup(lit) for lit in literals) if s is not None and np.isfinite(s)]
    level = min(need + 2.0 * max(1.0, need), 0.5 * (need + min(sups, default=float("inf"))))
    est = set(rb.estimated_agents(problem, owner, agents))
    free = [a for a in agents if a == owner or a not in est]
    sizes = [problem.agent(a).n for a in free]
    x0 = np.concatenate([np.asarray(problem.agent(a).initial_state, float) for a in free])

    def values(x):
        at, pos = dict(view), 0
        for a, n in zip(free, sizes, strict=True):
            at[a] = x[pos:pos + n]
            pos += n
        return np.array([rb.literal_value(lit, at) - level for lit in literals])

    # the objective's exact gradient: with finite differences SLSQP can stop at the minimum with "positive
    # directional derivative" (not success), which left C^2 undetermined for a feasible problem
    res = minimize(lambda x: float((x - x0) @ (x - x0)), x0, jac=lambda x: 2.0 * (x - x0), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": values}], options={"ftol": 1e-12, "maxiter": 500})
    if not res.success or np.min(values(res.x)) < -1e-6 * max(1.0, level):
        return float("nan")
    d = float(np.linalg.norm(res.x - x0))
    return (d + 1.0) ** 2 + level


def check_psi_bounds(design, rule):
    """One rule per psi^Bound of the design: the last conjuncts of the designed task are the balls around the
    bounded agents' starts with the radius derived here. ``rule`` builds a RuleCheck (design_check._rule)."""
    out = []
    for owner, b in design.psi_bounds.items():
        literals = design.problem.required_task(owner).formula.body.literals
        added, written = literals[len(literals) - len(b.bounded):], literals[:len(literals) - len(b.bounded)]
        want = bound_squared(design.problem, owner, written)
        for a, lit in zip(b.bounded, added, strict=True):
            form = form_of(lit)
            x0 = tuple(float(v) for v in design.problem.agent(a).initial_state)
            shaped = isinstance(form, Ball) and form.agent == a and form.squared and tuple(form.center) == x0
            got = form.bound if isinstance(form, Ball) else float("nan")
            gap = abs(got - want) if np.isfinite(want) else float("inf")
            ok = shaped and gap <= PSI_RTOL * max(1.0, abs(want))
            out.append(rule("psi^Bound radius", 7, owner, literals.index(lit) + 1, 0.0 if ok else -gap, None,
                            f"design C^2 = {got:.8g}, independent C^2 = {want:.8g} (ball around x_{a}(0): "
                            f"{shaped})", holds=ok))
    return out
