"""Assumption 7 (i) for a cluster as a whole: can every task of the cluster stay inside its funnel at once?

Inside a cluster the agents receive each other's task terms (eq. (agent's input)): the closed loop ascends the sum
of the tasks' transformed errors, and where the tasks pull apart the sum can be stationary below rho^max although
each task alone is concave with its gradient vanishing only at its maximum. A necessary condition for every funnel
to hold at time t is that some state keeps every conjunct k of every task j of the cluster above its floor,

    rho_jk(x) >= L_jk(t) = rho^max_j - Gamma_psi_j(t) - rho^t_jk(t)

(:mod:`stlgen.design.funnel_region`); the floors rise as the funnels narrow, so the last time of the horizon is the
tightest. stlgen maximises the smallest slack s = min_jk (rho_jk(x) - L_jk(t_end)) over the states of every agent the
cluster's tasks use (agents of other clusters free too: that only enlarges the set, the check stays a necessary
condition) with IPOPT from the initial states, unless the agents at their own balls' centres (or their starts)
already witness it; s < 0 at a successful solve means the funnels cannot all hold, and
the design is refused naming the cluster, the time and the conjunct that binds (a non-squared norm's constraint is
written squared, (bound - L)^2 - ||v||^2 >= s: the same sign, smooth). Only the concave forms (balls,
relative balls, half-spaces) enter: for them the program is convex and a local solve is global; a cluster with
another form is not checked here (said so).
"""
from __future__ import annotations

import threading
from typing import Any

import casadi as ca
import numpy as np

from stlgen.analysis.graphs import AssumptionCheck
from stlgen.design.funnel_region import conjunct_levels
from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import form_of, literal_expression, literal_numbers, literal_shape, numbers_symbols
from stlgen.stl.syntax import Negation

_IPOPT: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 1000,
                          "error_on_fail": False}
#: a slack below -TOLERANCE * max(1, |floor|) is a failure (IPOPT's own tolerance is 1e-8)
TOLERANCE = 1e-6


def _concave(lit) -> bool:
    return isinstance(form_of(lit), (Ball, Relative, Linear)) and (
        not isinstance(lit, Negation) or isinstance(form_of(lit), Linear))


def _smooth_slack(lit, level, xs, nums) -> ca.SX:
    """rho(x) - level, with a non-squared norm written squared ((bound - level)^2 - ||v||^2: the same sign, and
    smooth where the guarded norm's curvature is 1e9 at its centre); ``nums``: the form's numbers as symbols."""
    form = form_of(lit)
    if isinstance(form, (Ball, Relative)) and not form.squared:
        if isinstance(form, Ball):
            v = xs[form.agent] - nums["center"]
        else:
            v = xs[form.agent] - xs[form.other] - nums["offset"]
        return (nums["bound"] - level) ** 2 - ca.dot(v, v)
    return literal_expression(lit, xs, nums) - level


_SOLVERS = threading.local()


def _solver(problem, literals, agents):
    """The max-slack NLP of one structure (numbers and floors are parameters), cached per thread: the clusters of a
    scenario share a few structures."""
    roles = {a: k for k, a in enumerate(agents)}
    dims = {a: problem.agent(a).n for a in agents}
    key = (tuple(dims[a] for a in agents), tuple(literal_shape(lit, roles) for lit in literals))
    cache = getattr(_SOLVERS, "cache", None)
    if cache is None:
        cache = _SOLVERS.cache = {}
    if key not in cache:
        xs = {a: ca.SX.sym(f"x_{roles[a]}", dims[a]) for a in agents}
        s = ca.SX.sym("s")
        par = ca.SX.sym("p", len(literals) + sum(len(literal_numbers(lit)) for lit in literals))
        rows, pos = [], len(literals)
        for j, lit in enumerate(literals):
            nums, pos = numbers_symbols(lit, par, pos, dims.__getitem__)
            rows.append(_smooth_slack(lit, par[j], xs, nums) - s)
        x = ca.vertcat(*[xs[a] for a in agents], s)
        g = ca.vertcat(*rows)
        cache[key] = (ca.nlpsol("cluster_feasibility", "ipopt", {"x": x, "f": -s, "g": g, "p": par}, _IPOPT),
                      ca.Function("slacks", [x, par], [g]))
    return cache[key]


def _witness_places(literals) -> dict[str, np.ndarray]:
    """A candidate point: each agent at the centre of its own ball, then agents without one placed at the offset of
    a relative ball from an agent already placed (one pass per literal count)."""
    places: dict[str, np.ndarray] = {}
    for lit in literals:
        form = form_of(lit)
        if isinstance(form, Ball) and not isinstance(lit, Negation) and form.agent not in places:
            places[form.agent] = np.array(form.center, dtype=float)
    for _ in range(len(literals)):
        for lit in literals:
            form = form_of(lit)
            if isinstance(form, Relative) and not isinstance(lit, Negation):
                if form.other in places and form.agent not in places:
                    places[form.agent] = places[form.other] + np.array(form.offset)
                elif form.agent in places and form.other not in places:
                    places[form.other] = places[form.agent] - np.array(form.offset)
    return places


def check_cluster(problem, cluster: tuple[str, ...], designs, bounds, t_end: float) -> AssumptionCheck | None:
    """The joint check above for the tasks of ``cluster``; None when it has fewer than two tasks."""
    tasks = [problem.task_of(a) for a in cluster if problem.task_of(a) is not None and a in designs]
    if len(tasks) < 2:
        return None
    names = ", ".join(t.agent for t in tasks)
    title = f"tasks of agents {names} (one cluster): every funnel can hold at once at t = {t_end:g}"
    rows = [(t.agent, k, lit, float(lv)) for t in tasks
            for k, (lit, lv) in enumerate(zip(t.formula.body.literals,
                                              conjunct_levels(designs[t.agent], bounds, np.array([t_end])),
                                              strict=True))]
    if not all(_concave(lit) for _a, _k, lit, _lv in rows):
        return AssumptionCheck(7, title, None, "not checked: a conjunct is neither a ball, a relative ball nor a "
                               "half-space")
    agents = list(dict.fromkeys(a for _o, _k, lit, _lv in rows for a in lit.agents))
    for owner, k, lit, level in rows:
        form = form_of(lit)
        if isinstance(form, (Ball, Relative)) and not form.squared and form.bound < level:
            return AssumptionCheck(7, title, False, f"exact: the floor {level:.4g} of task of agent {owner}, conjunct "
                                   f"{k + 1} {lit.text!r} lies above its sup {form.bound:g}", margin=form.bound - level,
                                   time=t_end)
    literals = [lit for _o, _k, lit, _lv in rows]
    solver, slacks = _solver(problem, literals, agents)
    par = np.concatenate([[lv for _o, _k, _l, lv in rows], [v for lit in literals for v in literal_numbers(lit)]])
    centres = _witness_places(literals)
    witness = np.concatenate([np.array(centres.get(a, problem.agent(a).initial_state), dtype=float)
                              for a in agents] + [[0.0]])
    at_witness = np.array(slacks(witness, par)).ravel()
    least = float(np.min(at_witness))
    if least >= 0.0:  # a witness: the agents at their balls' centres and formation offsets
        return AssumptionCheck(7, title, True, f"exact: every conjunct is above its floor with the agents at their "
                               f"balls' centres and formation offsets (or starts): smallest slack {least:.4g}",
                               margin=least, time=t_end)
    start = np.concatenate([np.array(problem.agent(a).initial_state, dtype=float) for a in agents] + [[0.0]])
    start[-1] = float(np.min(np.array(slacks(start, par)).ravel())) - 1.0
    sol = solver(x0=start, p=par, lbg=0.0, ubg=np.inf)
    if not solver.stats().get("success"):
        return AssumptionCheck(7, title, None, f"not decided: IPOPT ended with {solver.stats().get('return_status')}")
    slack = float(sol["x"][-1])
    values = np.array(slacks(sol["x"], par)).ravel() + slack
    owner, k, lit, level = rows[int(np.argmin(values))]
    scale = max(1.0, max(abs(lv) for _o, _k, _l, lv in rows))
    ok = slack >= -TOLERANCE * scale
    return AssumptionCheck(
        7, title, ok, f"max over the states of the smallest slack rho_jk(x) - (rho_max_j - Gamma_psi_j - rho^t_jk) "
        f"(squared for non-squared norms) = {slack:.4g} (convex program, IPOPT; binding: task of agent {owner}, "
        f"conjunct {k + 1} {lit.text!r}, floor {level:.4g})"
        + ("" if ok else ": the tasks pull the cluster apart, no state keeps every funnel"),
        margin=slack, time=t_end,
        hint=None if ok else "the tasks of one cluster ask for places that are too far apart: move the targets "
        "closer, relax the coupling conjuncts, or lower the other tasks' rho_max")
