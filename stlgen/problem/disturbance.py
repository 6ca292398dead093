"""The disturbance w_i of eq. (agent's dynamic), bounded by Assumption 1 (iii): its kind, bound, seed and hold
interval, and the kind table (:data:`DISTURBANCE_KINDS`) that the spec reader, the code generator, the
Assumption 1 (iii) check and the step-size certification read.

A new kind is one row of the table here, its sampler in :mod:`stlgen.sim.disturbance` (numpy) and its branch in
``templates/disturbance.c.j2`` (C, the same expressions in the same order)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import casadi as ca

from stlgen.errors import SpecError


@dataclass(frozen=True)
class DisturbanceKind:
    """One kind of w(t): which spec keys apply and which are required, what Assumption 1 (iii) (w continuous and
    uniformly bounded) can say of it, whether it is drawn once per integration step (then it depends on the step
    alone, not on the Runge-Kutta stage times), and how the generated C describes it."""

    name: str
    keys: tuple[str, ...]
    required: tuple[str, ...]
    #: Assumption 1 (iii): True (exact), None (assumed / holds only piecewise), with the line's text
    continuity: Callable[[Disturbance], tuple[bool | None, str]]
    per_step: bool
    describe: Callable[[Disturbance], str]


def _held(d: Disturbance) -> str:
    return "each step" if d.hold is None else f"intervals of {d.hold:g} s"


def _exact(d: Disturbance) -> tuple[bool | None, str]:
    return True, f"exact: {d.kind}, continuous and bounded by {d.bound:g} per component"


_KINDS = (
    DisturbanceKind("none", (), (), lambda d: (True, "exact: no disturbance (w = 0)"), True, lambda d: "none."),
    DisturbanceKind(
        "uniform", ("bound", "seed", "hold"), ("bound",),
        lambda d: (None, f"bounded by {d.bound:g} per component; draws "
                         f"{f'held over {d.hold:g} s' if d.hold else 'held over each integration step'} are "
                         "piecewise constant, not continuous (the theorem's hypothesis holds literally for "
                         "continuous kinds, e.g. sinusoidal)"),
        True,
        lambda d: f"uniform in [-{d.bound:g}, {d.bound:g}] per component (SplitMix64 of seed, hold index, "
                  f"component), held over {_held(d)}."),
    DisturbanceKind("sinusoidal", ("bound", "frequency"), ("bound",), _exact, False,
                    lambda d: f"{d.bound:g} sin({d.frequency:g} t + k) on component k."),
    DisturbanceKind("expression", ("bound", "expressions"), ("expressions",),
                    lambda d: (None, "given expressions of t: boundedness and continuity assumed"), False,
                    lambda d: "the spec's expressions of t, evaluated at every stage."),
    DisturbanceKind(
        "uniform_interpolated", ("bound", "seed", "hold"), ("bound", "hold"), _exact, False,
        lambda d: f"uniform draws in [-{d.bound:g}, {d.bound:g}] at knots every {(d.hold or 0):g} s (SplitMix64 of "
                  "seed, knot, component), linear in t between."),
    DisturbanceKind("table", ("bound", "hold", "values"), ("bound", "hold", "values"), _exact, False,
                    lambda d: f"{len(d.values)} given knots every {(d.hold or 0):g} s, linear in t between, held "
                              "after."),
)

#: the kinds of w(t) by name (the spec's ``disturbance: kind``)
DISTURBANCE_KIND_TABLE: Mapping[str, DisturbanceKind] = {k.name: k for k in _KINDS}
DISTURBANCE_KINDS = tuple(DISTURBANCE_KIND_TABLE)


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
        if "hold" in self.kind_row.required and self.hold is None:
            raise SpecError(f"disturbance kind {self.kind!r} needs a knot spacing 'hold' > 0")
        if self.kind == "table":
            _check_table(self.values, self.bound)
        if not (self.bound >= 0 and math.isfinite(self.bound)):
            raise SpecError(f"disturbance bound {self.bound!r} must be a finite number >= 0")
        if self.hold is not None and not self.hold > 0:
            raise SpecError(f"disturbance hold interval {self.hold!r} must be > 0")
        if not 0 <= self.seed < 2**63:
            raise SpecError(f"disturbance seed {self.seed!r} must be in [0, 2^63)")

    @property
    def kind_row(self) -> DisturbanceKind:
        """This disturbance's row of :data:`DISTURBANCE_KIND_TABLE`."""
        return DISTURBANCE_KIND_TABLE[self.kind]

    @property
    def depends_on_step(self) -> bool:
        """Drawn afresh at every integration step with no hold interval: runs at dt and dt/2 see other draws."""
        return self.kind_row.per_step and "hold" in self.kind_row.keys and self.hold is None and self.bound > 0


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
