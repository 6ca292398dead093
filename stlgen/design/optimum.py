"""rho^opt = sup of the (smooth) robustness of a conjunction (Section 4, text before Assumption 8).

Closed forms where they exist: a ball or relative ball ``bound - ||.||^q`` has sup = bound, a half-space and a
negated predicate are unbounded above. The smooth min of several conjuncts lies below every conjunct, so the smallest
closed-form sup is an upper bound U of rho^opt; a conjunction of half-spaces is unbounded exactly when some
direction increases all of them (a linear feasibility problem). Otherwise rho^opt is computed by IPOPT (CasADi's
``nlpsol``) from several starts; the solver's status is read, the value is checked against U, and a failed or
unbounded solve is an :class:`~stlgen.errors.AssumptionError` naming the task, never a number.

Solvers are cached per conjunction shape (numbers are NLP parameters, so agents of one structure share one) and
per thread: a CasADi function's work memory is not shared between threads.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import linprog

from stlgen.errors import AssumptionError
from stlgen.problem.problem import Problem
from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import (
    form_of,
    literal_expression,
    literal_numbers,
    literal_shape,
    numbers_symbols,
    smooth_min_sx,
)
from stlgen.stl.syntax import Negation, literal_agents

#: starts of the numerical solve (the first is the initial state, the second the origin, the rest perturbed)
STARTS = 6


@dataclass(frozen=True)
class Optimum:
    """rho^opt with how it was obtained (``closed form``, ``unbounded``, ``numerical``) and the evidence."""

    value: float
    method: str
    detail: str


def literal_optimum(literal) -> float:
    """sup of one conjunct's robustness: closed form, +inf, or NaN (unknown); a negation is unbounded above (its
    predicate has no finite infimum in the forms stlgen knows, and the NLP decides the conjunction)."""
    if isinstance(literal, Negation):
        return math.inf
    return form_of(literal).supremum()


def _half_spaces_unbounded(problem: Problem, literals) -> bool:
    """True iff some direction d increases every half-space conjunct: rows s_j a_j . d <= -1 feasible, where the
    robustness of conjunct j is s_j (b_j - a_j . x)."""
    agents = literal_agents(literals)
    offsets, pos = {}, 0
    for a in agents:
        offsets[a] = pos
        pos += problem.agent(a).n
    rows = []
    for lit in literals:
        form = form_of(lit)
        if not isinstance(form, Linear):
            raise TypeError(f"half-space check of a {type(form).__name__} conjunct {lit.text!r}: only linear ones")
        sign = -1.0 if isinstance(lit, Negation) else 1.0
        row = np.zeros(pos)
        for a, coef in form.coefficients:
            row[offsets[a]:offsets[a] + len(coef)] += sign * np.array(coef)
        rows.append(row)
    res = linprog(np.zeros(pos), A_ub=np.array(rows), b_ub=-np.ones(len(rows)), bounds=[(None, None)] * pos,
                  method="highs")
    return bool(res.status == 0)


_SOLVERS = threading.local()


def _solver(problem: Problem, literals, eta: float) -> ca.Function:
    agents = literal_agents(literals)
    dim = {a: problem.agent(a).n for a in agents}
    role = {a: k for k, a in enumerate(agents)}
    shape = (float(eta), tuple(dim[a] for a in agents), tuple(literal_shape(lit, role) for lit in literals))
    cache = getattr(_SOLVERS, "cache", None)
    if cache is None:
        cache = _SOLVERS.cache = {}
    if shape not in cache:
        states = {a: ca.SX.sym(f"x_{k}", dim[a]) for k, a in enumerate(agents)}
        par = ca.SX.sym("p", sum(len(literal_numbers(lit)) for lit in literals))
        pos, vals = 0, []
        for lit in literals:
            nums, pos = numbers_symbols(lit, par, pos, dim.__getitem__)
            vals.append(literal_expression(lit, states, nums))
        xs = ca.vertcat(*[states[a] for a in agents])
        cache[shape] = ca.nlpsol(
            "rho_opt", "ipopt", {"x": xs, "f": -smooth_min_sx(ca.vertcat(*vals), eta), "p": par},
            {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500,
             "error_on_fail": False})
    return cache[shape]


def robustness_optimum(problem: Problem, literals, eta: float, start: np.ndarray, tag: str) -> Optimum:
    """rho^opt of the smooth min (parameter ``eta``) of ``literals``; ``start`` is the initial point of the task's
    agents (stacked in the order of their first appearance)."""
    per = np.array([literal_optimum(lit) for lit in literals])
    if len(literals) == 1 and not math.isnan(per[0]):
        kind = "unbounded" if math.isinf(per[0]) else "closed form"
        return Optimum(float(per[0]), kind, f"{kind}: sup of the single conjunct")
    if all(isinstance(form_of(lit), Linear) for lit in literals) and _half_spaces_unbounded(problem, literals):
        return Optimum(math.inf, "unbounded", "exact: a direction increases every half-space conjunct (LP)")
    known = per[np.isfinite(per)]
    upper = float(known.min()) if known.size else math.inf
    solver = _solver(problem, literals, eta)
    p = np.array([v for lit in literals for v in literal_numbers(lit)], dtype=float)
    rng = np.random.default_rng(0)
    # a box around the start and the numbers of the predicates: the sup of these forms lies well inside it, and
    # it keeps the iterates from diverging along directions where the robustness is flat (e.g. a translation)
    scale = 10.0 * (1.0 + float(np.max(np.abs(start))) + float(np.max(np.abs(p))) if p.size else 1.0)
    lbx, ubx = -scale * np.ones_like(start), scale * np.ones_like(start)
    # the smooth min of concave conjuncts is concave: a successful local solve is the global sup
    concave = all(isinstance(form_of(lit), (Ball, Relative, Linear)) and not isinstance(lit, Negation)
                  for lit in literals)
    best, statuses = -math.inf, []
    for k in range(STARTS):
        if concave and math.isfinite(best):
            break
        x0 = start if k == 0 else np.zeros_like(start) if k == 1 else start + rng.normal(scale=1.0 + np.abs(start))
        sol = solver(x0=np.clip(x0, lbx, ubx), p=p, lbx=lbx, ubx=ubx)
        stats = solver.stats()
        x = np.array(sol["x"]).ravel()
        on_box = bool(np.any(np.abs(np.abs(x) - scale) < 1e-6 * scale))
        statuses.append("unbounded (the iterate reached the search box)" if on_box and stats.get("success")
                        else str(stats.get("return_status", "?")))
        val = -float(sol["f"])
        if stats.get("success") and not on_box and math.isfinite(val) \
                and val <= upper + 1e-6 * max(1.0, abs(upper)):
            best = max(best, val)
    if not math.isfinite(best):
        raise AssumptionError(
            7, f"{tag}: rho_opt (sup of the robustness) could not be computed: IPOPT ended with "
               f"{', '.join(sorted(set(statuses)))} from {STARTS} starts (closed-form upper bound {upper:.4g})",
            hint="the conjunction may be unbounded above or not concave; add a bounded predicate (a ball) or give "
                 "rho_max explicitly")
    ok = sum(1 for s in statuses if s == "Solve_Succeeded")
    why = "concave: the first successful start is global" if concave else "best of all starts"
    return Optimum(float(best), "numerical", f"numerical: IPOPT, {ok}/{len(statuses)} starts succeeded ({why}), "
                   f"{best:.6g} <= closed-form bound {upper:.4g}")
