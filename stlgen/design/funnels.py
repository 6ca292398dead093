"""The prescribed performance functions of the design (Definition 1 of the paper) as plain immutable data.

Observer funnels rho_r^i(t) and error bounds delta_r(t) (Section 2.5, eq. (observer dynamics)), the tightening
rho^t(t) of a conjunct (Assumption 5, Example 1) and control funnels gamma(t) (eq. (prescribed performance on the
tasks)). Every function of time is one of a few closed forms whose numbers the later stages share: the CasADi laws
(:mod:`stlgen.laws.kernels`) and the sympy reference (:mod:`stlgen.reference.simulate`) each rebuild the same closed
forms from these
numbers, independently.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np


# ----------------------------------------------------------------------------------------------------------
def exponential(t, start: float, final: float, decay: float):
    """(start - final) exp(-decay t) + final: the prescribed performance functions gamma(t) and rho_r^i(t)."""
    return (start - final) * np.exp(-decay * np.asarray(t, dtype=float)) + final


def time_function(f: ca.Function, t):
    """A CasADi function of time evaluated on a number or an array of times (same shape back)."""
    tt = np.asarray(t, dtype=float)
    flat = tt.reshape(1, -1)
    return np.array(f.map(flat.shape[1])(flat), dtype=float).reshape(tt.shape)


def time_derivative(f: ca.Function) -> ca.Function:
    t = ca.SX.sym("t")
    return ca.Function("d_dt", [t], [ca.jacobian(f(t), t)])


@dataclass(frozen=True, eq=False)
class ObserverFunnel:
    """rho_r^i(t), funnel of estimator i of agent r (eq. (observer dynamics)): by default
    (rho0 - rho_inf) e^{-decay t} + rho_inf; with ``funnel`` any prescribed performance function of t."""

    estimator: str
    estimated: str
    rho0: float
    rho_inf: float
    decay: float
    initial_consensus_error: float  # max_c |xi_{r,c}^i(0)|
    funnel: ca.Function | None = None

    def value(self, t):
        if self.funnel is not None:
            return time_function(self.funnel, t)
        return exponential(t, self.rho0, self.rho_inf, self.decay)

    def shrink_rate(self) -> float:
        """-d rho / dt at t = 0."""
        if self.funnel is not None:
            return -float(time_derivative(self.funnel)(0.0))
        return self.decay * (self.rho0 - self.rho_inf)


@dataclass(frozen=True, eq=False)
class ErrorBound:
    """delta_r(t) = scale * sqrt(quadratic e^{-2 decay t} + linear e^{-decay t} + constant)
    = sqrt(n_r) ||rho_r(t)|| / lambda_min(M_r), the guaranteed bound ||x_tilde_r^i|| < delta_r(t).
    With a user-given funnel (the same rho(t) for every estimator of r): delta_r(t) = scale * rho(t),
    scale = sqrt(n_r) sqrt(eta_r) / lambda_min(M_r)."""

    estimated: str
    scale: float
    quadratic: float
    linear: float
    constant: float
    decay: float
    funnel: ca.Function | None = None

    def value(self, t):
        if self.funnel is not None:
            return self.scale * time_function(self.funnel, t)
        e = np.exp(-self.decay * np.asarray(t, dtype=float))
        return self.scale * np.sqrt(self.quadratic * e * e + self.linear * e + self.constant)


TIGHTENING_KINDS = ("none", "radius_squared", "radius_squared_outside", "lipschitz")


@dataclass(frozen=True)
class Tightening:
    """rho^t(t) of one conjunct (Assumption 5, Example 1), a function of d(t) = sum_r weight_r delta_r(t):

    - ``none``: rho^t = 0 (only communicated states, Remark after Lemma 1);
    - ``radius_squared``: r^2 - ||z||^2 <= ..., rho^t = R^2 - max(R - d, 0)^2 (= 2 R d - d^2 for d < R);
    - ``radius_squared_outside``: ||z||^2 - R^2 (negated), rho^t = 2 R d + d^2;
    - ``lipschitz``: rho^t = d (norms with Lipschitz constant 1, linear forms with weight ||a_r||, general
      predicates with weight = their Lipschitz constant).
    """

    kind: str
    radius: float
    weights: tuple[tuple[str, float], ...]

    def value(self, t, bounds: Mapping[str, ErrorBound]):
        t = np.asarray(t, dtype=float)
        if self.kind == "none":
            return np.zeros_like(t)
        d = sum(w * bounds[r].value(t) for r, w in self.weights)
        if self.kind == "radius_squared":
            return self.radius**2 - np.maximum(self.radius - d, 0.0) ** 2
        if self.kind == "radius_squared_outside":
            return 2.0 * self.radius * d + d * d
        return d


@dataclass(frozen=True)
class ControlFunnel:
    """gamma(t) = (gamma0 - gamma_inf) e^{-decay t} + gamma_inf (eq. (prescribed performance on the tasks))."""

    gamma0: float
    gamma_inf: float
    decay: float

    def value(self, t):
        return exponential(t, self.gamma0, self.gamma_inf, self.decay)
