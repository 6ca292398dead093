"""Assumption 7 (iii): the formula is well-posed, every super-level set {rho^psi >= C} is bounded.

For the concave forms the check is exact. A super-level set of a concave function is convex; it is bounded iff its
recession cone is {0}. The cone is cut out by linear conditions on a direction d of the stacked state: a ball on x_a
gives d_a = 0, a relative ball gives d_a - d_b = 0, a half-space b - a.x gives a.d <= 0 (its negation a.d >= 0). A
cone that is not {0} has a non-zero extreme ray inside the box -1 <= d <= 1: one small LP per coordinate and sign
finds it. Negated balls (not concave) and general predicates are not covered: the line says so.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from .analysis import AssumptionCheck
from .model import Problem
from .stl import Ball, Linear, Negation, Relative, form_of, literal_agents

#: the largest set of agents a task depends on (transitively) for which the joint check of (iii) runs
MAX_CLOSURE = 40


def _rows(problem: Problem, literals, offsets, size):
    eq, ub = [], []
    for lit in literals:
        form = form_of(lit)
        if isinstance(lit, Negation) and not isinstance(form, Linear):
            continue  # a negated ball constrains no direction
        if isinstance(form, Ball):
            for k in range(problem.agent(form.agent).n):
                row = np.zeros(size)
                row[offsets[form.agent] + k] = 1.0
                eq.append(row)
        elif isinstance(form, Relative):
            for k in range(problem.agent(form.agent).n):
                row = np.zeros(size)
                row[offsets[form.agent] + k] += 1.0
                row[offsets[form.other] + k] -= 1.0
                eq.append(row)
        elif isinstance(form, Linear):
            row = np.zeros(size)
            for a, coef in form.coefficients:
                row[offsets[a]:offsets[a] + len(coef)] += np.array(coef)
            ub.append(-row if isinstance(lit, Negation) else row)
    return eq, ub


def _unbounded_ray(problem: Problem, literals) -> list[str] | None:
    """The agents moved by a non-zero recession direction of the conjunction, or None if it is bounded."""
    agents = literal_agents(literals)
    offsets, size = {}, 0
    for a in agents:
        offsets[a] = size
        size += problem.agent(a).n
    eq, ub = _rows(problem, literals, offsets, size)
    if eq and np.linalg.matrix_rank(np.array(eq)) == size:
        return None  # the equalities alone leave no direction: bounded, no LP needed
    for k in range(size):
        for sign in (1.0, -1.0):
            c = np.zeros(size)
            c[k] = -sign
            res = linprog(c, A_ub=np.array(ub) if ub else None, b_ub=np.zeros(len(ub)) if ub else None,
                          A_eq=np.array(eq) if eq else None, b_eq=np.zeros(len(eq)) if eq else None,
                          bounds=[(-1.0, 1.0)] * size, method="highs")
            if res.status == 0 and -res.fun > 1e-9:
                ray = np.round(res.x, 6)
                return [a for a in agents if np.any(np.abs(ray[offsets[a]:offsets[a] + problem.agent(a).n]) > 0)]
    return None


def _downstream_literals(problem: Problem, owner: str) -> tuple[list, list[str]]:
    """The literals of the tasks of every agent the owner's task depends on, transitively (G_T reachability)."""
    seen, order, lits = {owner}, [owner], []
    k = 0
    while k < len(order):
        t = problem.task_of(order[k])
        for lit in (t.formula.body.literals if t is not None else ()):
            lits.append(lit)
            for a in lit.agents:
                if a not in seen:
                    seen.add(a)
                    order.append(a)
        k += 1
    return lits, order[1:]


def check_well_posed(problem: Problem, owner: str, literals) -> AssumptionCheck:
    """Assumption 7 (iii) for the task of ``owner``: exact for balls, relative balls and half-spaces. A task that is
    not well-posed alone is well-posed under the task assignment when its conjunction with the tasks of the agents
    it depends on is (Remark after Assumption 7, Step B of the theorem's proof)."""
    title = f"task of agent {owner}: (iii) well-posed (bounded super-level sets)"
    general = [lit.text for lit in literals if not isinstance(form_of(lit), (Ball, Relative, Linear))]
    if general:
        return AssumptionCheck(7, title, None, f"not checked: general predicates {', '.join(general)}")
    moving = _unbounded_ray(problem, literals)
    if moving is None:
        return AssumptionCheck(7, title, True, "exact: the recession cone of every super-level set is {0}")
    together, others = _downstream_literals(problem, owner)
    if len(others) > MAX_CLOSURE:
        return AssumptionCheck(7, title, None, f"not checked: not alone (agents {', '.join(moving)} can move "
                               f"together), and the tasks it depends on involve {len(others)} agents (more than "
                               f"{MAX_CLOSURE}, the size this exact check is run for)")
    if all(isinstance(form_of(lit), (Ball, Relative, Linear)) for lit in together) \
            and _unbounded_ray(problem, together) is None:
        return AssumptionCheck(7, title, True, f"exact: not alone (agents {', '.join(moving)} can move together), but "
                               f"with the tasks of agents {', '.join(others)} it depends on, every super-level set "
                               "is bounded")
    return AssumptionCheck(
        7, title, None, f"exact: not well-posed, agents {', '.join(moving)} can move together at constant robustness "
        "even with the tasks they depend on; the paper's psi^Bound augmentation (Remark after Assumption 7) is not "
        "applied by stlgen: add a bounding ball to the task")
