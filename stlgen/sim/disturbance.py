"""Disturbances w(t) in Python, drawn exactly as the generated C draws them (Assumption 1 (iii): bounded).

The uniform disturbance uses SplitMix64 (Steele, Lea & Flood 2014) as a counter-based generator: component k of
hold interval h is ``splitmix64(splitmix64(splitmix64(seed) ^ h) ^ k)``, its top 53 bits scaled to [0, 1) and
mapped to [-bound, bound]. With no hold interval h is the step index, so the draws depend on dt; with a hold
interval they do not.

The continuous kinds (Assumption 1 (iii) as stated: w continuous and bounded) interpolate knot values linearly
in t, at every Runge-Kutta stage time: with u = t / hold, h = floor(u), s = u - h,
w = (1 - s) w_h + s w_{h+1}, a convex combination, so |w| <= bound holds. ``uniform_interpolated`` takes w_h from
the uniform draws of hold interval h (so its knots are the held draws of ``uniform`` with the same seed and hold);
``table`` takes them from the given values, holding the last knot after the end. The C simulation evaluates the
same expressions in the same order (no fused multiply-add under -std=c99), so both backends agree bitwise.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from stlgen.problem.disturbance import Disturbance
from stlgen.rng import uniform_draw

if TYPE_CHECKING:
    import casadi as ca


def hold_index(step: int, dt: float, hold: float | None) -> int:
    if hold is None:
        return step
    return int(math.floor(step * dt / hold + 1e-9))


class DisturbanceSource:
    """w for every component of every agent (agent order), as the C simulation applies it."""

    def __init__(self, disturbance: Disturbance, agents, seed: int | None = None):
        self.d = disturbance
        self.seed = disturbance.seed if seed is None else seed
        self.agents = tuple(agents)
        self.n = sum(a.n for a in self.agents)
        self._cache: tuple[int, np.ndarray] | None = None
        self._expr: ca.Function | None = None
        self._table = np.array(disturbance.values, dtype=float) if disturbance.values else np.zeros((0, self.n))
        if disturbance.kind == "expression":
            import casadi as ca

            t = ca.SX.sym("t")
            parts = []
            for a in self.agents:
                fn = disturbance.expressions.get(a.id)
                parts.append(fn(t) if fn is not None else ca.SX.zeros(a.n))
            self._expr = ca.Function("w", [t], [ca.vertcat(*parts)])

    def __call__(self, t: float, step: int, dt: float) -> np.ndarray:
        kind = self.d.kind
        if kind == "none":
            return np.zeros(self.n)
        if kind == "uniform":
            h = hold_index(step, dt, self.d.hold)
            if self._cache is None or self._cache[0] != h:
                self._cache = (h, uniform_draw(self.seed, h, self.n, self.d.bound))
            return self._cache[1]
        if kind in ("uniform_interpolated", "table"):
            return self._interpolated(t)
        if kind == "sinusoidal":
            return self.d.bound * np.sin(self.d.frequency * t + np.arange(self.n, dtype=float))
        if self._expr is None:
            raise ValueError(f"disturbance kind {kind!r} has no sampler")
        return np.array(self._expr(t)).reshape(-1)

    def _knot(self, h: int) -> np.ndarray:
        if self.d.kind == "table":
            return self._table[min(h, len(self._table) - 1)]
        return uniform_draw(self.seed, h, self.n, self.d.bound)

    def _interpolated(self, t: float) -> np.ndarray:
        assert self.d.hold is not None, "Disturbance requires a hold for interpolated and table kinds"
        u = t / self.d.hold
        knot = math.floor(u)
        s = u - knot
        h = int(knot)
        if self._cache is None or self._cache[0] != h:
            self._cache = (h, np.stack([self._knot(h), self._knot(h + 1)]))
        a, b = self._cache[1]
        return (1.0 - s) * a + s * b
