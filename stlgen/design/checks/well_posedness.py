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

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.problem.problem import Problem
from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import form_of
from stlgen.stl.syntax import Negation, literal_agents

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


def well_posed_status(problem: Problem, owner: str, literals) -> tuple[str, list[str], list[str]]:
    """("general", ...) when a general predicate leaves it undecided, ("bounded", [], []) alone, ("too large", moving,
    others), ("with tasks", moving, others) bounded with the tasks it depends on, ("unbounded", moving, others)."""
    if any(not isinstance(form_of(lit), (Ball, Relative, Linear)) for lit in literals):
        return "general", [], []
    moving = _unbounded_ray(problem, literals)
    if moving is None:
        return "bounded", [], []
    together, others = _downstream_literals(problem, owner)
    if len(others) > MAX_CLOSURE:
        return "too large", moving, others
    if all(isinstance(form_of(lit), (Ball, Relative, Linear)) for lit in together) \
            and _unbounded_ray(problem, together) is None:
        return "with tasks", moving, others
    return "unbounded", moving, others


def estimated_movers(problem: Problem, owner: str, moving) -> list[str]:
    """The agents of ``moving`` the owner does not hear (it estimates them): no psi^Bound of its task bounds them."""
    heard = {b for a, b in problem.communication if a == owner} | {a for a, b in problem.communication if b == owner}
    return [a for a in moving if a != owner and a not in heard]


def check_well_posed(problem: Problem, owner: str, literals) -> AssumptionCheck:
    """Assumption 7 (iii) for the task of ``owner``: exact for balls, relative balls and half-spaces. A task that is
    not well-posed alone is well-posed under the task assignment when its conjunction with the tasks of the agents
    it depends on is (Remark after Assumption 7, Step B of the theorem's proof). A task that is not well-posed even
    so fails: :mod:`stlgen.design.psi_bound` adds the Remark's psi^Bound before the design unless the spec turns it
    off."""
    title = f"task of agent {owner}: (iii) well-posed (bounded super-level sets)"
    status, moving, others = well_posed_status(problem, owner, literals)
    if status == "general":
        general = [lit.text for lit in literals if not isinstance(form_of(lit), (Ball, Relative, Linear))]
        return AssumptionCheck(7, title, None, f"not checked: general predicates {', '.join(general)}")
    if status == "bounded":
        return AssumptionCheck(7, title, True, "exact: the recession cone of every super-level set is {0}")
    if status == "too large":
        return AssumptionCheck(7, title, None, f"not checked: not alone (agents {', '.join(moving)} can move "
                               f"together), and the tasks it depends on involve {len(others)} agents (more than "
                               f"{MAX_CLOSURE}, the size this exact check is run for)")
    if status == "with tasks":
        return AssumptionCheck(7, title, True, f"exact: not alone (agents {', '.join(moving)} can move together), but "
                               f"with the tasks of agents {', '.join(others)} it depends on, every super-level set "
                               "is bounded")
    unheard = estimated_movers(problem, owner, moving)
    if unheard:
        return AssumptionCheck(
            7, title, None, f"exact: not well-posed alone, agents {', '.join(moving)} can move together at constant "
            f"robustness; agents {', '.join(unheard)} are estimated: the Remark's psi^Bound bounds only the states "
            f"agent {owner} knows, so (iii) rests on their motion (Theorem 1, Step B), not checked")
    return AssumptionCheck(
        7, title, False, f"exact: not well-posed, agents {', '.join(moving)} can move together at constant robustness "
        "even with the tasks they depend on, and no psi^Bound (Remark after Assumption 7) bounds them",
        hint="leave design.psi_bound at auto (stlgen adds the Remark's bounding ball), or add a bounding ball to "
             "the task")
