"""An agent of eq. (agent's dynamic): x_i' = f_i(x_i) + g_i(x_i) u_i + w_i, its state symbols, initial state and
controller (eq. (agent's input), or the remark after the proof of Theorem 1)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import casadi as ca

from stlgen.errors import SpecError

#: eq. (agent's input) and the remark after the proof of Theorem 1
CONTROLLERS = ("gradient", "remark")


@dataclass(frozen=True, eq=False)
class Agent:
    """Agent i: x_i' = f_i(x_i) + g_i(x_i) u_i + w_i (eq. (agent's dynamic)).

    ``drift`` is a CasADi function x_i -> f_i(x_i) (n_i x 1) and ``input_matrix`` x_i -> g_i(x_i) (n_i x m_i).
    ``model`` names the dynamics; agents with the same model share the same drift and input matrix.
    ``controller``: ``gradient`` (eq. (agent's input), u = -g^T sum ...) or ``remark`` (the remark after the proof
    of Theorem 1, for square symmetric g of known sign: u = -s sum ...; see :mod:`stlgen.design.checks.remark`).
    """

    id: str
    state_names: tuple[str, ...]
    input_size: int
    drift: ca.Function
    input_matrix: ca.Function
    initial_state: tuple[float, ...]
    model: str = ""
    controller: str = "gradient"

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return self.input_size


def make_agent(
    id: object,
    f: "ca.SX | Sequence",
    g: "ca.SX | Sequence",
    x: ca.SX,
    initial_state: Sequence[float],
    state_names: Sequence[str] | None = None,
    model: str = "",
    controller: str = "gradient",
) -> Agent:
    """Build an :class:`Agent` from CasADi expressions f(x), g(x) of the state symbol ``x`` (n x 1)."""
    aid = str(id)
    n = x.shape[0]
    f_expr = ca.SX(ca.vertcat(*f)) if isinstance(f, (list, tuple)) else ca.SX(f)
    g_expr = ca.SX(g) if not isinstance(g, (list, tuple)) else ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in g]))
    if f_expr.shape != (n, 1):
        raise SpecError(f"agent {aid}: drift f has shape {f_expr.shape}, expected ({n}, 1)")
    if g_expr.shape[0] != n:
        raise SpecError(f"agent {aid}: input matrix g has {g_expr.shape[0]} rows, expected {n}")
    free = set(ca.symvar(ca.vertcat(f_expr, ca.vec(g_expr))))
    allowed = set(ca.symvar(x))
    if not free <= allowed:
        extra = sorted(str(s) for s in free - allowed)
        raise SpecError(f"agent {aid}: dynamics use symbols that are not its state: {', '.join(extra)}")
    names = tuple(state_names) if state_names is not None else tuple(f"x{k}" for k in range(n))
    if len(names) != n:
        raise SpecError(f"agent {aid}: {len(names)} state names for a state of dimension {n}")
    x0 = tuple(float(v) for v in initial_state)
    if len(x0) != n:
        raise SpecError(f"agent {aid}: initial state has {len(x0)} components, the state has {n}")
    if not all(math.isfinite(v) for v in x0):
        raise SpecError(f"agent {aid}: initial state is not finite")
    return Agent(
        id=aid,
        state_names=names,
        input_size=int(g_expr.shape[1]),
        drift=ca.Function("drift", [x], [f_expr], ["x"], ["f"]),
        input_matrix=ca.Function("input_matrix", [x], [g_expr], ["x"], ["g"]),
        initial_state=x0,
        model=model,
        controller=controller,
    )
