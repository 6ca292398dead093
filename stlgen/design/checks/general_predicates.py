"""Assumption 7 (i) for tasks with general predicates, checked numerically over where the funnels take the agents.

Balls, relative balls and half-spaces are concave by form (:mod:`stlgen.design.checks.task_checks`, exact). A general
predicate P(x) >= 0 is any C^1 function, so for a task that has one both clauses of (i) are checked here on the
robustness the controller uses, rho^psi = smooth min_j rho_j (eta of the task), over the agents' regions
(:mod:`stlgen.design.funnel_region`, boxes):

- concave: the largest eigenvalue of the Hessian of rho^psi in the stacked state x_phi at :data:`HESSIAN_SAMPLES`
  points (uniform in the product of the agents' boxes, plus the start as agent i knows it and the straight path
  from it to every sampled point's owner coordinates), must stay <= 1e-8 max(1, ||H||) (rounding); the worst point
  is named;
- d rho / d x_i = 0 only at the global maximum: stationary points of rho^psi in x_i are searched, the other agents
  held at their starts (agent i's view of t = 0) and at :data:`HELD_SAMPLES` points of their regions, from the
  start, from points of the straight path to the target and from random points of agent i's region: plain gradient
  ascent (the closed loop is a gradient flow in x_i, it follows symmetric paths into saddles) and a Newton search
  for ||d rho / d x_i||^2 = 0 (it finds saddles and minima as well). A point with ||d rho / d x_i|| below
  1e-6 max(1, |rho|), rho in [the funnel's floor, rho^max), inside the region, and below the best stationary point
  found for the same placement of the others (that one is the maximum in x_i: what agent i can reach there is the
  reach check's question, :mod:`stlgen.design.checks.reach`) is a failure named with its coordinates: the funnel
  may stall there.

What the samples can miss: a non-concave pocket between the points, a stationary point whose basin none of the
starts falls into. Both are stated in docs/design-rules.md.
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.stl.forms import General
from stlgen.stl.robustness import form_of, literal_expression, smooth_min_sx
from stlgen.stl.syntax import literal_agents

HESSIAN_SAMPLES = 2000
HELD_SAMPLES = 2
ASCENT_STARTS = 6
_NEWTON: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 200,
           "ipopt.tol": 1e-14, "error_on_fail": False}


def has_general(literals) -> bool:
    return any(isinstance(form_of(lit), General) for lit in literals)


def _symbolic(problem, literals, eta):
    agents = literal_agents(literals)
    xs = {a: ca.SX.sym(f"x_{k}", problem.agent(a).n) for k, a in enumerate(agents)}
    vals = ca.vertcat(*[literal_expression(lit, xs) for lit in literals])
    return agents, xs, smooth_min_sx(vals, eta)


def _sample(regions, agents, count: int, rng) -> np.ndarray:
    cols = []
    for a in agents:
        lo, hi = np.array(regions[a].lower), np.array(regions[a].upper)
        cols.append(lo + (hi - lo) * rng.random((count, lo.size)))
    return np.hstack(cols)


def check_concavity(problem, td, literals, regions, start: np.ndarray) -> AssumptionCheck:
    """The first clause of 7 (i), numerically (module docstring)."""
    agents, xs, rho = _symbolic(problem, literals, td.smoothness)
    x = ca.vertcat(*[xs[a] for a in agents])
    hess = ca.Function("rho_hessian", [x], [ca.hessian(rho, x)[0]])
    rng = np.random.default_rng(1)
    pts = _sample(regions, agents, HESSIAN_SAMPLES, rng)
    path = start + np.linspace(0.0, 1.0, 50)[:, None] * (pts[:50] - start)
    pts = np.vstack([start, path, pts])
    mats = np.array(hess.map(pts.shape[0])(pts.T)).T.reshape(pts.shape[0], x.numel(), x.numel())
    eig = np.linalg.eigvalsh(0.5 * (mats + np.transpose(mats, (0, 2, 1))))
    scale = np.maximum(1.0, np.max(np.abs(eig), axis=1))
    excess = eig[:, -1] / scale
    k = int(np.argmax(excess))
    title = f"task of agent {td.agent}: (i) robustness concave"
    where = "; ".join(f"x_{a} = ({', '.join(f'{v:.4g}' for v in pts[k][sl])})" for a, sl in _slices(problem, agents))
    boxes = "; ".join(f"agent {a}: {regions[a].describe()}" for a in agents)
    ok = bool(excess[k] <= 1e-8)
    return AssumptionCheck(7, title, ok, f"numerical (general predicates): largest Hessian eigenvalue of the smooth "
                           f"robustness over {pts.shape[0]} points of the regions ({boxes}) = {eig[k, -1]:.4g} at "
                           f"{where}" + ("" if ok else ": not concave there"), margin=float(-eig[k, -1]),
                           hint=None if ok else "a general predicate that is not concave (e.g. a distance kept "
                           "above a bound) breaks Assumption 7 (i): write it as a concave predicate or drop it")


def _slices(problem, agents):
    out, pos = [], 0
    for a in agents:
        n = problem.agent(a).n
        out.append((a, slice(pos, pos + n)))
        pos += n
    return out


def _ascent(f_grad, x0: np.ndarray, others: np.ndarray, steps: int = 300) -> np.ndarray:
    """Gradient ascent in x_i with a backtracking step (the others fixed)."""
    x, h = x0.copy(), 0.1
    val, g = (np.array(v).ravel() for v in f_grad(x, others))
    for _ in range(steps):
        if np.linalg.norm(g) < 1e-12:
            break
        while h > 1e-12:
            cand = x + h * g
            cval, cg = (np.array(v).ravel() for v in f_grad(cand, others))
            if cval[0] >= val[0]:
                x, val, g, h = cand, cval, cg, min(2.0 * h, 1.0)
                break
            h *= 0.5
        else:
            break
    return x


def check_stationary(problem, td, literals, regions, view: dict, floor: float) -> AssumptionCheck:
    """The gradient clause of 7 (i) for a task with general predicates (module docstring)."""
    owner = td.agent
    agents, xs, rho = _symbolic(problem, literals, td.smoothness)
    others = [a for a in agents if a != owner]
    xo = ca.vertcat(*[xs[a] for a in others]) if others else ca.SX(0, 1)
    grad = ca.gradient(rho, xs[owner])
    f_grad = ca.Function("fg", [xs[owner], xo], [rho, grad])
    newton = ca.nlpsol("stationary", "ipopt", {"x": xs[owner], "p": xo, "f": ca.sumsqr(grad)}, _NEWTON)
    rng = np.random.default_rng(2)
    held = [np.concatenate([view[a] for a in others]) if others else np.zeros(0)]
    if others:
        held += list(_sample(regions, others, HELD_SAMPLES, rng))
    lo, hi = np.array(regions[owner].lower), np.array(regions[owner].upper)
    start = np.asarray(view[owner], float)
    targets = lo + (hi - lo) * rng.random((ASCENT_STARTS, lo.size))
    starts = [start] + [start + s * (t - start) for t in targets[:2] for s in (0.25, 0.5)] + list(targets)
    tol_in = 1e-9 * max(1.0, float(np.max(np.abs(np.concatenate([lo, hi])))))
    found = None
    for h in held:
        points = []  # (rho, x) of every stationary point found in the region for this placement of the others
        for x0 in starts:
            for x in (_ascent(f_grad, x0, h), np.array(newton(x0=x0, p=h, lbx=lo, ubx=hi)["x"]).ravel()):
                val, g = (np.array(v).ravel() for v in f_grad(x, h))
                inside = np.all(x >= lo - tol_in) and np.all(x <= hi + tol_in)
                if inside and np.linalg.norm(g) <= 1e-6 * max(1.0, abs(val[0])):
                    points.append((float(val[0]), x))
        if not points:
            continue
        best = max(v for v, _x in points)  # the maximum in x_i for this placement: the reach check's concern
        below = [(v, x) for v, x in points if floor <= v < td.rho_max and v < best - 1e-6 * max(1.0, abs(best))]
        if below:
            found = (below[0][0], below[0][1], h)  # the first: from the start with the others at theirs first
            break
    title = f"task of agent {owner}: (i) d rho / d x_{owner} = 0 only at the maximum (general predicates)"
    tried = len(held) * len(starts)
    if found is None:
        return AssumptionCheck(7, title, True, f"numerical: no stationary point of rho in x_{owner} with rho in "
                               f"[{floor:.4g}, rho_max = {td.rho_max:.4g}) from {tried} starts (gradient ascent and "
                               f"a Newton search on ||grad||^2) over {regions[owner].describe()}, the other agents "
                               f"at their starts and {len(held) - 1} points of their regions")
    value, x, h = found
    held_text = "".join(f", x_{a} = ({', '.join(f'{v:.4g}' for v in h[sl])})"
                        for a, sl in _slices(problem, others))
    return AssumptionCheck(7, title, False, f"numerical: d rho / d x_{owner} = 0 at x_{owner} = "
                           f"({', '.join(f'{v:.4g}' for v in x)}){held_text}, where rho = {value:.4g} < rho_max = "
                           f"{td.rho_max:.4g}: the funnel can stall there", margin=float(value - td.rho_max),
                           hint="the robustness has a stationary point below rho_max (a saddle of a non-concave "
                           "predicate): make the predicate concave, or move the start off the symmetric path")
