"""Assumption 7 (i), its gradient clause: dρ^{psi_i}/dx_i = 0 only at the global maximum.

The clause fails whenever agents that agent i does not steer can sit where the robustness i can reach with its own
state (and its cluster-mates', which receive i's task terms, eq. (agent's input)) stays below what i's funnel
demands: a stationary point of rho in x_i below rho^opt. stlgen checks it numerically over T_wdw as

    reach_i = min over x_H in R_H of max over x_free of rho^{psi_i}(x_free, x_H),

where H are the task's agents outside i's cluster (they follow their own tasks, Step B of the theorem's proof) and
R_H is where their own funnels keep them during i's window: every conjunct of their tasks among H stays above
rho^max - Gamma_psi(t) - rho^t(t) (:func:`held_constraints`), inside a stated box. The inner max is concave in x_H
(the partial sup of a jointly concave function), so the outer min lies at extreme points of the convex set R_H; they
are sampled by maximising random directions over R_H. The funnel needs reach_i > rho^max (then the gradient cannot
vanish inside it): :mod:`stlgen.design.assembly` lowers rho^max below reach_i, or refuses the task when no rho^max fits.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.design.checks.existence import RegionIndex, region_of
from stlgen.design.funnel_region import funnel_boxes, level_radius, relative_balls
from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import (
    form_of,
    literal_expression,
    literal_numbers,
    literal_shape,
    numbers_symbols,
    smooth_min_sx,
)
from stlgen.stl.syntax import Negation

#: extreme points of R_H sampled per task (random directions, plus the coordinate directions)
DIRECTIONS = 4
_IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 100, "ipopt.tol": 1e-6,
          "error_on_fail": False}


@dataclass(frozen=True)
class Reach:
    """reach_i of one task with the evidence: the held agents, the region, how many extreme points were tried."""

    agent: str
    value: float
    held: tuple[str, ...]
    samples: int
    detail: str


#: how many levels of G_T below the task's agents of other clusters the held set may grow to bound them
MAX_LEVELS = 8


def held_agents(problem, analysis, owner: str, levels: int = 1) -> tuple[str, ...]:
    """The task's agents outside the owner's cluster, and the agents their own tasks use, ``levels`` deep in G_T
    (fewer constraints only enlarge the region, so stopping early is conservative; :func:`bounded_held` grows
    the levels until the funnels bound every held agent)."""
    cluster = analysis.cluster_of[owner]
    held: list[str] = [a for a in problem.task_of(owner).formula.body.agents if analysis.cluster_of[a] != cluster]
    frontier = list(held)
    for _ in range(levels):
        nxt = []
        for a in frontier:
            t = problem.task_of(a)
            for b in (t.formula.body.agents if t is not None else ()):
                if b not in held and analysis.cluster_of[b] != cluster:
                    held.append(b)
                    nxt.append(b)
        frontier = nxt
        if not frontier:
            break
    return tuple(held)


def bounded_held(problem, analysis, owner: str, designs, bounds, window_grid):
    """(held, constraints, balls): the held set grown level by level (at most :data:`MAX_LEVELS`) until the balls
    of :func:`bounding_balls` contain every held agent, or the last level when they never do."""
    prev = None
    for levels in range(1, MAX_LEVELS + 1):
        held = held_agents(problem, analysis, owner, levels)
        cons = held_constraints(problem, held, designs, bounds, window_grid)
        balls = bounding_balls(problem, held, cons)
        if balls is not None or held == prev:
            return held, cons, balls
        prev = held
    return held, cons, balls


def held_constraints(problem, held, designs, bounds, window_grid):
    """(literal, level) pairs: each conjunct of a held agent's task whose agents are all held stays above
    rho^max - Gamma_psi(t) - rho^t_j(t) over the owner's window (the lowest level there)."""
    out = []
    hs = set(held)
    for a in held:
        t, td = problem.task_of(a), designs.get(a)
        if t is None or td is None:
            continue
        gpsi = td.tightened_funnel(window_grid, bounds)
        for lit, c in zip(t.formula.body.literals, td.conjuncts, strict=True):
            if set(lit.agents) <= hs:
                level = td.rho_max - gpsi - c.tightening.value(window_grid, bounds)
                out.append((lit, float(np.min(level))))
    return out


_SOLVERS = threading.local()


def _parametric(literals, roles: dict, dims: dict, par: ca.SX, pos: int, xs: dict) -> tuple[list, int]:
    vals = []
    for lit in literals:
        nums, pos = numbers_symbols(lit, par, pos, dims.__getitem__)
        vals.append(literal_expression(lit, xs, nums))
    return vals, pos


def _solvers(task_literals, cons_literals, free, held, dims):
    """The inner max and the push NLPs of one structure (numbers, levels, directions and held states are
    parameters), cached per thread: agents of one structure share them, a CasADi function's memory is per thread."""
    roles = {a: k for k, a in enumerate((*free, *held))}
    key = (tuple(dims[a] for a in free), tuple(dims[a] for a in held),
           tuple(literal_shape(lit, roles) for lit in task_literals),
           tuple(literal_shape(lit, roles) for lit in cons_literals))
    cache = getattr(_SOLVERS, "cache", None)
    if cache is None:
        cache = _SOLVERS.cache = {}
    if key not in cache:
        xs = {a: ca.SX.sym(f"x_{roles[a]}", dims[a]) for a in (*free, *held)}
        x_free = ca.vertcat(*[xs[a] for a in free])
        x_held = ca.vertcat(*[xs[a] for a in held])
        n_task = sum(len(literal_numbers(lit)) for lit in task_literals)
        n_cons = sum(len(literal_numbers(lit)) for lit in cons_literals)
        p_in = ca.SX.sym("p", x_held.shape[0] + 1 + n_task)
        eta = p_in[x_held.shape[0]]
        vals, _ = _parametric(task_literals, roles, dims, p_in, x_held.shape[0] + 1, xs)
        held_subst = ca.substitute(smooth_min_sx(ca.vertcat(*vals), eta), x_held, p_in[:x_held.shape[0]])
        inner = ca.nlpsol("reach_inner", "ipopt", {"x": x_free, "f": -held_subst, "p": p_in}, _IPOPT)
        p_push = ca.SX.sym("q", x_held.shape[0] + n_cons)
        g_vals, _ = _parametric(cons_literals, roles, dims, p_push, x_held.shape[0], xs)
        g = ca.vertcat(*g_vals) if g_vals else ca.SX(0, 1)
        push = ca.nlpsol("reach_push", "ipopt", {"x": x_held, "f": -ca.dot(p_push[:x_held.shape[0]], x_held),
                                                 "g": g, "p": p_push}, _IPOPT)
        cache[key] = (inner, push)
    return cache[key]


def bounding_balls(problem, held, cons) -> dict[str, tuple[np.ndarray, float]] | None:
    """A ball (centre, radius) containing every held agent's region: own balls, then relative balls to agents
    already bounded (propagated); None when some held agent stays unbounded."""
    balls: dict[str, tuple[np.ndarray, float]] = {}
    for lit, level in cons:
        form = form_of(lit)
        if isinstance(form, Ball) and not isinstance(lit, Negation):
            r = level_radius(form.bound, level, form.squared)
            if r is not None and (form.agent not in balls or r < balls[form.agent][1]):
                balls[form.agent] = (np.array(form.center, dtype=float), r)
    for _ in range(len(held)):
        for form, d, r in relative_balls(cons):
            for a, b, sign in ((form.agent, form.other, 1.0), (form.other, form.agent, -1.0)):
                if b in balls:
                    cb, rb = balls[b]
                    cand = (cb + sign * d, rb + r)
                    if a not in balls or cand[1] < balls[a][1]:
                        balls[a] = cand
    return balls if all(a in balls for a in held) else None


def _conjunct_floor(lit, x_free: dict, balls: dict) -> float:
    """A lower bound of one conjunct over the held agents' bounding balls, the free agents at ``x_free``."""
    form = form_of(lit)

    def at(a):  # (centre, radius) of an agent: a point for free agents
        return (x_free[a], 0.0) if a in x_free else balls[a]

    if isinstance(lit, Negation) or not isinstance(form, (Ball, Relative, Linear)):
        return -math.inf
    if isinstance(form, Ball):
        c, r = at(form.agent)
        far = float(np.linalg.norm(c - np.array(form.center))) + r
        return form.bound - (far * far if form.squared else far)
    if isinstance(form, Relative):
        (ca_, ra), (cb, rb) = at(form.agent), at(form.other)
        far = float(np.linalg.norm(ca_ - cb - np.array(form.offset))) + ra + rb
        return form.bound - (far * far if form.squared else far)
    total = form.offset
    for a, coef in form.coefficients:
        c, r = at(a)
        total -= float(np.dot(coef, c)) + float(np.linalg.norm(coef)) * r
    return total


def reach_lower_bound(problem, task, td, free, held, cons, x_free: np.ndarray) -> float:
    """A sound lower bound of reach_i: the free agents at ``x_free`` against the worst held agents in their bounding
    balls, conjunct by conjunct, minus the smooth min's ln(p)/eta; -inf when a held region is not bounded by balls."""
    balls = bounding_balls(problem, held, cons)
    if balls is None:
        return -math.inf
    xs, pos = {}, 0
    for a in free:
        n = problem.agent(a).n
        xs[a] = x_free[pos:pos + n]
        pos += n
    lits = task.formula.body.literals
    return min(_conjunct_floor(lit, xs, balls) for lit in lits) - math.log(len(lits)) / td.smoothness


def _held_box(problem, held, cons, regions) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The box of the sampled search: per held agent the box its funnels keep it in over the window
    (:func:`stlgen.design.funnel_region.funnel_boxes`), the widened start box where no funnel bounds a coordinate."""
    fboxes = funnel_boxes(problem, cons)
    lo, hi, text = [], [], []
    for a in held:
        wide = region_of(problem, (problem.agent(a),), regions)
        flo, fhi = fboxes.get(a, (np.full(len(wide.lower), -np.inf), np.full(len(wide.lower), np.inf)))
        alo = np.where(np.isfinite(flo), flo, wide.lower)
        ahi = np.where(np.isfinite(fhi), fhi, wide.upper)
        lo.append(alo)
        hi.append(ahi)
        how = "its funnels" if np.all(np.isfinite(flo) & np.isfinite(fhi)) else "its funnels and the widened start"
        text.append(f"agent {a} in " + " x ".join(f"[{u:.3g}, {v:.3g}]" for u, v in zip(alo, ahi, strict=True))
                    + f" ({how})")
    return np.concatenate(lo), np.concatenate(hi), text


def task_reach(problem, analysis, task, td, designs, bounds, window_grid, sample=lambda: True,
               regions: RegionIndex | None = None) -> Reach | None:
    """reach_i of ``task`` (designed as ``td``), or None when every agent of the task is in the owner's cluster.
    ``sample()`` is asked before the sampled search (a budget); refused, the value is NaN (not checked).
    ``regions``: the problem's :class:`stlgen.design.checks.existence.RegionIndex` (built here when not given)."""
    owner = task.agent
    if not held_agents(problem, analysis, owner):
        return None
    held, cons, balls = bounded_held(problem, analysis, owner, designs, bounds, window_grid)
    literals = task.formula.body.literals
    free = [a for a in task.formula.body.agents if a not in held]
    dims = {a: problem.agent(a).n for a in (*free, *held)}
    inner, push = _solvers(literals, [lit for lit, _ in cons], free, held, dims)
    regions = RegionIndex(problem) if regions is None else regions
    lo, hi, boxes = _held_box(problem, held, cons, regions)
    levels = np.array([lv for _, lv in cons])
    task_nums = np.array([v for lit in literals for v in literal_numbers(lit)], dtype=float)
    cons_nums = np.array([v for lit, _ in cons for v in literal_numbers(lit)], dtype=float)
    rng = np.random.default_rng(0)
    n_h = lo.size
    dirs = [np.eye(n_h)[k] * s for k in range(n_h) for s in (1.0, -1.0)]
    dirs += [v / np.linalg.norm(v) for v in rng.normal(size=(DIRECTIONS, n_h))]
    start_free = np.concatenate([np.array(problem.agent(a).initial_state, dtype=float) for a in free])
    start_held = np.clip(np.concatenate([problem.agent(a).initial_state for a in held]), lo, hi)
    if balls is not None:  # first a closed-form lower bound, at the free agents' best reply to the balls' centres
        centres = np.concatenate([balls[a][0] for a in held])
        reply = np.array(inner(x0=start_free, p=np.concatenate([centres, [td.smoothness], task_nums]))["x"]).ravel()
        bound = reach_lower_bound(problem, task, td, free, held, cons, reply)
        if bound > td.rho_max:
            return Reach(owner, bound, held, 0, f"exact lower bound: agents {', '.join(held)} (other clusters) in "
                         f"balls that contain where their funnels keep them over T_wdw, against agent {owner}'s "
                         f"best reply to their centres; reach >= {bound:.4g}")
    if not sample():
        return Reach(owner, math.nan, held, 0, "the closed-form lower bound does not decide it, and the sampled "
                     "search of this design was spent (stlgen.design.assembly.REACH_SAMPLED_TASKS tasks)")
    worst, tried = math.inf, 0
    for v in dirs:
        sol = push(x0=start_held, p=np.concatenate([v, cons_nums]), lbx=lo, ubx=hi, lbg=levels, ubg=np.inf)
        if not push.stats().get("success"):
            continue
        point = np.array(sol["x"]).ravel()
        best = inner(x0=start_free, p=np.concatenate([point, [td.smoothness], task_nums]))
        if not inner.stats().get("success"):
            continue
        tried += 1
        worst = min(worst, -float(best["f"]))
    box = "; ".join(boxes)
    detail = (f"numerical over T_wdw: agents {', '.join(held)} (other clusters) held where their funnels keep them "
              f"({len(cons)} constraints, inside {box}); {tried} extreme points of that region")
    return Reach(owner, worst, held, tried, detail)
