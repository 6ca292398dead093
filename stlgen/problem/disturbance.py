"""The disturbance w_i of eq. (agent's dynamic), bounded by Assumption 1 (iii): its kind, bound, seed and hold
interval, and the kind table the spec reader, the code generator and the Assumption 1 check read."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca

from stlgen.errors import SpecError

DISTURBANCE_KINDS = ("none", "uniform", "sinusoidal", "expression", "uniform_interpolated", "table")


@dataclass(frozen=True, eq=False)
class Disturbance:
    """w_i(t) (Assumption 1 (iii): continuous in the paper, bounded).

    - ``uniform``: each component drawn uniformly in [-bound, bound] from a counter-based generator
      (SplitMix64 of (seed, step, agent, component)), held constant over each hold interval. With
      ``hold = None`` the hold interval is one integration step, so the draws depend on dt; give ``hold`` for
      draws independent of dt.
    - ``sinusoidal``: bound * sin(frequency * t + phase_k) with phase_k = k (component index k over all agents).
    - ``expression``: per agent a CasADi function t -> w_i (n_i x 1).
    - ``uniform_interpolated``: the ``uniform`` draws at knots t = h * hold (h = 0, 1, ...), linearly interpolated
      in t between knots: continuous and bounded, as Assumption 1 (iii) states (``hold`` required).
    - ``table``: given knot values (``values[h]``, one entry per component over all agents in agent order) at
      t = h * hold, linearly interpolated and held after the last knot; every |value| <= bound (used by
      :mod:`stlgen.montecarlo.adversarial` for disturbances along a task's gradient).
    """

    kind: str = "none"
    bound: float = 0.0
    seed: int = 0
    hold: float | None = None
    frequency: float = 1.0
    expressions: Mapping[str, ca.Function] = field(default_factory=dict)
    values: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise SpecError(f"disturbance kind {self.kind!r} is not one of {', '.join(DISTURBANCE_KINDS)}")
        if self.kind in ("uniform_interpolated", "table") and self.hold is None:
            raise SpecError(f"disturbance kind {self.kind!r} needs a knot spacing 'hold' > 0")
        if self.kind == "table":
            _check_table(self.values, self.bound)
        if not (self.bound >= 0 and math.isfinite(self.bound)):
            raise SpecError(f"disturbance bound {self.bound!r} must be a finite number >= 0")
        if self.hold is not None and not self.hold > 0:
            raise SpecError(f"disturbance hold interval {self.hold!r} must be > 0")
        if not 0 <= self.seed < 2**63:
            raise SpecError(f"disturbance seed {self.seed!r} must be in [0, 2^63)")


def _check_table(values, bound: float) -> None:
    """Knot values of a ``table`` disturbance: at least one knot, equal lengths, finite, within the bound."""
    if not values:
        raise SpecError("disturbance kind 'table' needs at least one knot in 'values'")
    for h, row in enumerate(values):
        if len(row) != len(values[0]):
            raise SpecError(f"disturbance table: knot {h} has {len(row)} entries, knot 0 has {len(values[0])}")
        for k, v in enumerate(row):
            if not (math.isfinite(v) and abs(v) <= bound):
                raise SpecError(f"disturbance table: knot {h} entry {k} = {v!r} is not within the bound {bound:g}")
