"""A kernel: one CasADi Function of an agent structure and phase (observer, task terms, input, plant), with its
signature and the rows of numbers it takes as parameters."""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True, eq=False)
class Kernel:
    """One CasADi function shared by every agent of one structure, and its parameter count."""

    kind: str            # "observer" | "task" | "input" | "plant"
    key: str             # structure key (hash)
    function: ca.Function
    n_params: int
    #: observer and task kernels: the part that depends on t alone, (t, p) -> time values (observer: rho_r^i(t)
    #: per estimated agent; task: Gamma_psi(t), the smooth min of gamma_j(t) - rho^t_j(t)), and the rest,
    #: (time values, the other inputs but t) -> the outputs but Gamma_psi. ``function`` is their composition.
    time_function: ca.Function | None = None
    stage_function: ca.Function | None = None

    def split(self) -> tuple[ca.Function, ca.Function]:
        """(time function, stage function) of an observer or task kernel; an error naming the kernel if it has none."""
        if self.time_function is None or self.stage_function is None:
            raise ValueError(f"the {self.kind} kernel {self.key} is not split at its time values")
        return self.time_function, self.stage_function
