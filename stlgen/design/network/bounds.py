"""Bounds on the dynamics over the stated box of each agent, for the design for a network (docs/network.md, "Sender
speeds"): sup ||f_j||, sup ||g_j||_2, Lipschitz constants of f_j and g_j (eq. (agent's dynamic)), and the gradient
bounds sup ||d rho^psi_l / d x_j|| of every task (eq. (agent's input)) from the closed forms of its conjuncts.

The box is the one Assumption 1 (ii) is checked over (:func:`stlgen.design.checks.existence.region_of`). A sup
of f or g is read on a grid of the box and widened by twice the largest sampled Jacobian norm times the grid's
half cell diagonal (stated as generous: a grid maximum of a Lipschitz function is within L h/2 of its sup, and the
factor 2 covers the sampled L). Gradient bounds of balls, relative balls and half-spaces are exact over boxes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.design.checks.existence import Region, RegionIndex, region_of
from stlgen.problem.agent import Agent
from stlgen.problem.problem import Problem
from stlgen.stl.robustness import form_of

#: points per coordinate of the grid by state size (n <= 3) and random points (n > 3) on which the sups are read
GRID_POINTS, RANDOM_POINTS = {1: 2001, 2: 101, 3: 31}, 4000


@dataclass(frozen=True)
class DynamicsBound:
    """Over agent j's box: sup ||f_j||, sup ||g_j||_2, sup sigma_min(g_j), and the Lipschitz constants of f_j and
    of vec(g_j) (sup of the Jacobian's spectral norm), each widened as the module says."""

    agent: str
    box: Region
    drift: float
    input_gain: float
    input_gain_min: float
    drift_lipschitz: float
    input_lipschitz: float


def _points(box: Region) -> tuple[np.ndarray, float]:
    """Sample points of the box (rows) and the half diagonal of one grid cell."""
    lo, hi = np.array(box.lower), np.array(box.upper)
    n = lo.size
    if n <= 3:
        count = GRID_POINTS[n]
        axes = [np.linspace(a, b, count) for a, b in zip(lo, hi, strict=True)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
        cell = (hi - lo) / (count - 1)
    else:
        pts = lo + (hi - lo) * np.random.default_rng(0).random((RANDOM_POINTS, n))
        cell = (hi - lo) / RANDOM_POINTS ** (1.0 / n)
    return pts, 0.5 * float(np.linalg.norm(cell))


def _sup(values: np.ndarray, lipschitz: float, half_cell: float) -> float:
    return float(values.max()) + 2.0 * lipschitz * half_cell


def dynamics_bound(problem: Problem, agent: Agent, index: RegionIndex) -> DynamicsBound:
    """The bounds of :class:`DynamicsBound` for ``agent`` over its box."""
    box = region_of(problem, (agent,), index)
    pts, half = _points(box)
    x = ca.SX.sym("x", agent.n)
    f, g = agent.drift(x), agent.input_matrix(x)
    fun = ca.Function("b", [x], [f, ca.jacobian(f, x), ca.vec(g), ca.jacobian(ca.vec(g), x)])
    k = pts.shape[0]
    fv, jf, gv, jg = (np.array(v).T for v in fun.map(k)(pts.T))
    n, m = agent.n, agent.m
    fn = np.linalg.norm(fv.reshape(k, -1), axis=1)
    lf = np.linalg.norm(jf.reshape(k, n, n), ord=2, axis=(1, 2)) if n else np.zeros(k)
    gm = gv.reshape(k, m, n).transpose(0, 2, 1)  # vec is column-major: columns of g
    sv = np.linalg.svd(gm, compute_uv=False)
    lg = np.linalg.norm(jg.reshape(k, n * m, n), ord=2, axis=(1, 2))
    lip_f, lip_g = float(lf.max()), float(lg.max())
    return DynamicsBound(agent=agent.id, box=box, drift=_sup(fn, lip_f, half),
                         input_gain=_sup(sv[:, 0], lip_g, half),
                         input_gain_min=max(0.0, float(sv[:, -1].min()) - 2.0 * lip_g * half),
                         drift_lipschitz=2.0 * lip_f, input_lipschitz=2.0 * lip_g)


def conjunct_gradient(literal, agent: str, boxes: dict[str, tuple[np.ndarray, np.ndarray]]) -> float | None:
    """sup over the boxes of ||d P / d x_agent|| for one conjunct (negation does not change the norm); None when
    the form has no bound (a general predicate without a Lipschitz constant)."""
    form = form_of(literal)
    if agent not in form.agents:
        return 0.0
    return form.gradient_bound(agent, boxes)


def task_gradient(task, agent: str, boxes) -> float:
    """sup ||d rho^psi / d x_agent|| of a task: the smooth min's gradient is a convex combination of its conjuncts'
    gradients (Section 2.1), so the largest conjunct bound bounds it; inf when a conjunct has none."""
    out = 0.0
    for lit in task.formula.body.literals:
        g = conjunct_gradient(lit, agent, boxes)
        out = max(out, math.inf if g is None else g)
    return out
