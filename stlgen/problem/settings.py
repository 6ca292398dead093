"""The settings of a run: horizon, step, saving and the integrator (the one table of integrators and their orders)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from stlgen.errors import SpecError


@dataclass(frozen=True)
class Integrator:
    """A fixed-step integrator of the closed loop: ``code`` selects it in the C loop (``templates/sim.c.j2``), and
    ``order`` is the order of its global error (the step-size certification's Richardson estimate reads it)."""

    name: str
    code: int
    order: int


#: every integrator stlgen runs; the C loop, the reference loop and the CLI take their names from here
INTEGRATORS: Mapping[str, Integrator] = {
    "rk4": Integrator("rk4", 4, 4),
    "rk2": Integrator("rk2", 2, 2),
    "euler": Integrator("euler", 1, 1),
}


@dataclass(frozen=True)
class SimulationSettings:
    t_end: float = 2.5
    dt: float = 1e-4
    save_every: int = 10
    method: str = "rk4"

    def __post_init__(self) -> None:
        if not (self.t_end > 0 and math.isfinite(self.t_end)):
            raise SpecError(f"simulation t_end {self.t_end!r} must be > 0")
        if not (self.dt > 0 and self.dt <= self.t_end):
            raise SpecError(f"simulation dt {self.dt!r} must be in (0, t_end]")
        if self.save_every < 1:
            raise SpecError(f"simulation save_every {self.save_every!r} must be >= 1")
        if self.method not in INTEGRATORS:
            raise SpecError(f"integrator {self.method!r} is not one of {', '.join(INTEGRATORS)}")

    @property
    def steps(self) -> int:
        return int(round(self.t_end / self.dt))
