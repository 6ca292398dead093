"""Where the funnels can take each agent: the region over which the design's numerical checks sample.

Under the theorem (Theorem 1 with Assumptions 5 and 6) every conjunct j of agent i's task keeps, with the TRUE
states, rho_j(x) > rho^max - Gamma_psi(t) - rho^t_j(t) at all times (rho_hat_j >= rho_hat_psi > rho^max -
Gamma_psi, and rho_j >= rho_hat_j - rho^t_j by Assumption 5, the observer's error balls being what rho^t covers).
The level of conjunct j over a set of times T is the lowest of these floors,

    L_j(T) = min over t in T of (rho^max - Gamma_psi(t) - rho^t_j(t)),

and {rho_j >= L_j} is the task's super-level region at the funnel's floor. This module bounds it per agent by a box:
a ball conjunct on x_a gives its centre +- the radius at L_j, a relative ball moves the partner's box by the
offset and widens it by the radius (propagated until no box changes), the half-spaces on x_a alone cut the box by
one LP per coordinate and sign. The region of an agent is the bounding box of that box, its initial state (so the
straight path from the start to the target set lies inside: both ends do and the box is convex) and the initial
estimates of it. A coordinate no funnel bounds (no task, a single half-space, a general predicate) keeps the hull of
the start and the estimates, widened by half its size and 1, and the region says it is not bounded by a funnel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np
from scipy.optimize import linprog

from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import form_of
from stlgen.stl.syntax import Negation

#: the asymptotic time at which the floor is also evaluated (beyond the horizon, as Assumption 6's check does)
LATE = 1e6


@dataclass(frozen=True)
class FunnelRegion:
    """A box per state coordinate, and which coordinates a funnel bounds (the rest is the widened start hull)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    bounded: tuple[bool, ...]

    def describe(self) -> str:
        box = " x ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(self.lower, self.upper, strict=True))
        if all(self.bounded):
            return box
        free = ", ".join(str(k) for k, b in enumerate(self.bounded) if not b)
        return f"{box} (coordinates {free} bounded by no funnel: the start widened)"


def conjunct_levels(td, bounds, times: np.ndarray) -> np.ndarray:
    """L_j(T) of every conjunct of the designed task ``td`` over ``times`` (see the module docstring)."""
    times = np.asarray(times, dtype=float)
    gpsi = td.tightened_funnel(times, bounds)
    return np.array([float(np.min(td.rho_max - gpsi - c.tightening.value(times, bounds))) for c in td.conjuncts])


def level_radius(bound: float, level: float, squared: bool) -> float | None:
    """The radius of {z : bound - ||z||^q >= level} (q = 2 if ``squared``), or None when the set is empty."""
    room = bound - level
    if room < 0:
        return None
    return math.sqrt(room) if squared else room


def relative_balls(constraints) -> Iterator[tuple[Relative, np.ndarray, float]]:
    """The relative balls among ``constraints`` ((literal, level) pairs) that bound their two agents: each
    non-negated relative conjunct with its offset and the radius of its level set (empty ones left out)."""
    for lit, level in constraints:
        form = form_of(lit)
        if not isinstance(form, Relative) or isinstance(lit, Negation):
            continue
        r = level_radius(form.bound, level, form.squared)
        if r is not None:
            yield form, np.array(form.offset, dtype=float), r


def _intersect(boxes: dict, a: str, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Intersect (or set) agent a's box with [lo, hi]; True when it changed."""
    if a not in boxes:
        boxes[a] = (lo.copy(), hi.copy())
        return True
    olo, ohi = boxes[a]
    nlo, nhi = np.maximum(olo, lo), np.minimum(ohi, hi)
    if np.allclose(nlo, olo) and np.allclose(nhi, ohi):
        return False
    boxes[a] = (nlo, nhi)
    return True


def _cut_by_half_spaces(rows: list, box: tuple | None, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box of {x : a.x <= b for (a, b) in rows} inside ``box`` (+-inf where unbounded)."""
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    bnds = [(None, None)] * n if box is None else [(float(box[0][k]), float(box[1][k])) for k in range(n)]
    A = np.array([r[0] for r in rows])
    b = np.array([r[1] for r in rows])
    for k in range(n):
        for sign in (1.0, -1.0):
            c = np.zeros(n)
            c[k] = sign
            res = linprog(c, A_ub=A, b_ub=b, bounds=bnds, method="highs")
            if res.status == 0:
                if sign > 0:
                    lo[k] = res.x[k]
                else:
                    hi[k] = res.x[k]
    return lo, hi


def funnel_boxes(problem, constraints) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Boxes of the agents bounded by ``constraints`` ((literal, level) pairs): own balls, then half-spaces on one
    agent, then relative balls propagated from agents already bounded."""
    boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    halves: dict[str, list] = {}
    for lit, level in constraints:
        form = form_of(lit)
        if isinstance(form, Ball) and not isinstance(lit, Negation):
            r = level_radius(form.bound, level, form.squared)
            if r is not None:
                c = np.array(form.center, dtype=float)
                _intersect(boxes, form.agent, c - r, c + r)
        elif isinstance(form, Linear) and len(form.coefficients) == 1:
            a, coef = form.coefficients[0]
            sign = -1.0 if isinstance(lit, Negation) else 1.0  # rho = s (b - a.x) >= L  <=>  s a.x <= s b - L
            halves.setdefault(a, []).append((sign * np.array(coef), sign * form.offset - level))
    for a, rows in halves.items():
        lo, hi = _cut_by_half_spaces(rows, boxes.get(a), problem.agent(a).n)
        _intersect(boxes, a, lo, hi)
    relative: dict[str, list] = {}  # agent -> the relative balls it anchors: (other, offset sign, radius)
    for form, d, r in relative_balls(constraints):
        relative.setdefault(form.other, []).append((form.agent, d, r))
        relative.setdefault(form.agent, []).append((form.other, -d, r))
    queue = [a for a, (lo, hi) in boxes.items() if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))]
    budget = 4 * (len(queue) + sum(len(v) for v in relative.values()))  # boxes only shrink; stop a slow creep
    while queue and budget > 0:
        b = queue.pop()
        for a, d, r in relative.get(b, ()):
            budget -= 1
            if _intersect(boxes, a, boxes[b][0] + d - r, boxes[b][1] + d + r):
                queue.append(a)
    return boxes


def task_constraints(problem, designs, bounds, times: np.ndarray, owners=None) -> list:
    """(literal, L_j) of every conjunct of the designed tasks (of ``owners``, default every designed task)."""
    out = []
    for t in problem.tasks:
        td = designs.get(t.agent)
        if td is None or (owners is not None and t.agent not in owners):
            continue
        levels = conjunct_levels(td, bounds, times)
        out += list(zip(t.formula.body.literals, levels, strict=True))
    return out


def funnel_regions(problem, designs, bounds, times: np.ndarray) -> dict[str, FunnelRegion]:
    """The region of every agent over ``times`` (and t = :data:`LATE`), by the rules of the module docstring."""
    grid = np.concatenate([np.asarray(times, dtype=float), [LATE]])
    boxes = funnel_boxes(problem, task_constraints(problem, designs, bounds, grid))
    estimates: dict[str, list] = {}
    for (_i, r), v in problem.initial_estimates.items():
        estimates.setdefault(r, []).append(np.array(v, dtype=float))
    out = {}
    for a in problem.agents:
        pts = np.vstack([np.array(a.initial_state, dtype=float)] + estimates.get(a.id, []))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.5 * (hi - lo) + 1.0
        blo, bhi = boxes.get(a.id, (np.full(a.n, -np.inf), np.full(a.n, np.inf)))
        bounded = np.isfinite(blo) & np.isfinite(bhi)
        low = np.where(bounded, np.minimum(lo, np.where(bounded, blo, 0.0)), lo - pad)
        high = np.where(bounded, np.maximum(hi, np.where(bounded, bhi, 0.0)), hi + pad)
        out[a.id] = FunnelRegion(tuple(float(v) for v in low), tuple(float(v) for v in high),
                                 tuple(bool(b) for b in bounded))
    return out
