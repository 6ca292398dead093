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
vanish inside it): :mod:`stlgen.design` lowers rho^max below reach_i, or refuses the task when no rho^max fits.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .existence import region_of
from .stl import literal_expression, smooth_min_sx

#: extreme points of R_H sampled per task (random directions, plus the coordinate directions)
DIRECTIONS = 16
_IPOPT: dict[str, bool | int | float | str] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                               "ipopt.max_iter": 300, "error_on_fail": False}


@dataclass(frozen=True)
class Reach:
    """reach_i of one task with the evidence: the held agents, the region, how many extreme points were tried."""

    agent: str
    value: float
    held: tuple[str, ...]
    samples: int
    detail: str


def held_agents(problem, analysis, owner: str) -> tuple[str, ...]:
    """The task's agents outside the owner's cluster, closed under the agents their own tasks use."""
    cluster = analysis.cluster_of[owner]
    held: list[str] = [a for a in problem.task_of(owner).formula.body.agents if analysis.cluster_of[a] != cluster]
    k = 0
    while k < len(held):
        t = problem.task_of(held[k])
        for a in (t.formula.body.agents if t is not None else ()):
            if a not in held and analysis.cluster_of[a] != cluster:
                held.append(a)
        k += 1
    return tuple(held)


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


def task_reach(problem, analysis, task, td, designs, bounds, window_grid) -> Reach | None:
    """reach_i of ``task`` (designed as ``td``), or None when every agent of the task is in the owner's cluster."""
    owner = task.agent
    held = held_agents(problem, analysis, owner)
    if not held:
        return None
    free = [a for a in task.formula.body.agents if a not in held]
    dims = {a: problem.agent(a).n for a in (*free, *held)}
    xs = {a: ca.SX.sym(f"x_{a}", dims[a]) for a in dims}
    x_free = ca.vertcat(*[xs[a] for a in free])
    x_held = ca.vertcat(*[xs[a] for a in held])
    boxes = [region_of(problem, (problem.agent(a),)) for a in held]
    lo = np.concatenate([b.lower for b in boxes])
    hi = np.concatenate([b.upper for b in boxes])
    cons = held_constraints(problem, held, designs, bounds, window_grid)
    direction = ca.SX.sym("v", x_held.shape[0])
    g = ca.vertcat(*[literal_expression(lit, xs) for lit, _ in cons]) if cons else ca.SX(0, 1)
    push = ca.nlpsol("reach_push", "ipopt", {"x": x_held, "f": -ca.dot(direction, x_held), "g": g, "p": direction},
                     _IPOPT)
    rho = smooth_min_sx(ca.vertcat(*[literal_expression(lit, xs) for lit in task.formula.body.literals]),
                        td.smoothness)
    inner = ca.nlpsol("reach_inner", "ipopt", {"x": x_free, "f": -rho, "p": x_held}, _IPOPT)
    levels = np.array([lv for _, lv in cons])
    rng = np.random.default_rng(0)
    n_h = x_held.shape[0]
    dirs = [np.eye(n_h)[k] * s for k in range(n_h) for s in (1.0, -1.0)]
    dirs += [v / np.linalg.norm(v) for v in rng.normal(size=(DIRECTIONS, n_h))]
    start_free = np.concatenate([np.array(problem.agent(a).initial_state, dtype=float) for a in free])
    worst, tried = math.inf, 0
    for v in dirs:
        sol = push(x0=np.clip(np.concatenate([problem.agent(a).initial_state for a in held]), lo, hi), p=v,
                   lbx=lo, ubx=hi, lbg=levels, ubg=np.inf)
        if not push.stats().get("success"):
            continue
        point = np.array(sol["x"]).ravel()
        best = inner(x0=start_free, p=point)
        if not inner.stats().get("success"):
            continue
        tried += 1
        worst = min(worst, -float(best["f"]))
    box = " x ".join(b.describe() for b in boxes)
    detail = (f"numerical over T_wdw: agents {', '.join(held)} (other clusters) held where their funnels keep them "
              f"({len(cons)} constraints, inside {box}); {tried} extreme points of that region")
    return Reach(owner, worst, held, tried, detail)
