"""The forms of a predicate mu (Section 2.1): a ball around a point, a relative ball between two agents (formation), a
half-space, or a general CasADi expression with a Lipschitz bound (for the tightening of Assumption 5 and Example
1)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Union

import casadi as ca

from stlgen.errors import SpecError


def _vec(values: Sequence[float], what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    for v in out:
        if not math.isfinite(v):
            raise SpecError(f"{what}: non-finite number {v!r}")
    return out


# ----------------------------------------------------------------------------------------------------------
# Predicate forms
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ball:
    """``||x_agent - center||^q <= bound`` (q = 2 if ``squared`` else 1): containment in a disc.

    Robustness ``P = bound - ||x - c||^q``; rho^opt = bound (at x = c). The radius is ``bound`` (q = 1) or
    ``sqrt(bound)`` (q = 2).
    """

    agent: str
    center: tuple[float, ...]
    bound: float
    squared: bool

    @property
    def agents(self) -> tuple[str, ...]:
        return (self.agent,)

    @property
    def radius(self) -> float:
        return math.sqrt(self.bound) if self.squared else self.bound

    def describe(self) -> str:
        c = ", ".join(f"{v:g}" for v in self.center)
        return f"norm(x[{self.agent}] - [{c}]){'^2' if self.squared else ''} <= {self.bound:g}"


@dataclass(frozen=True)
class Relative:
    """``||x_agent - x_other - offset||^q <= bound``: formation / proximity of two agents (Example 1).

    Robustness ``P = bound - ||x_agent - x_other - offset||^q``; rho^opt = bound.
    """

    agent: str
    other: str
    offset: tuple[float, ...]
    bound: float
    squared: bool

    @property
    def agents(self) -> tuple[str, ...]:
        return (self.agent, self.other)

    @property
    def radius(self) -> float:
        return math.sqrt(self.bound) if self.squared else self.bound

    def describe(self) -> str:
        off = ""
        if any(v != 0.0 for v in self.offset):
            off = " - [" + ", ".join(f"{v:g}" for v in self.offset) + "]"
        return f"norm(x[{self.agent}] - x[{self.other}]{off}){'^2' if self.squared else ''} <= {self.bound:g}"


@dataclass(frozen=True)
class Linear:
    """``sum_j a_j . x_j <= b``: half-space. Robustness ``P = b - sum_j a_j . x_j``; rho^opt = +inf."""

    coefficients: tuple[tuple[str, tuple[float, ...]], ...]
    offset: float

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(a for a, _ in self.coefficients)

    def describe(self) -> str:
        terms = " + ".join(
            "[" + ", ".join(f"{v:g}" for v in coef) + f"] . x[{a}]" for a, coef in self.coefficients
        )
        return f"{terms} <= {self.offset:g}"


@dataclass(frozen=True, eq=False)
class General:
    """Any other continuously differentiable ``P(x) >= 0``.

    ``function`` is a CasADi function of the involved agents' states (in the order of ``agents``) returning P.
    ``lipschitz`` bounds ||dP/dx_j|| over the well-posed set, for every agent j; it is the tightening
    rho^t = lipschitz * sum_j delta_j when estimated states enter (Assumption 5). ``optimum`` is rho^opt if known.
    """

    agents: tuple[str, ...]
    function: ca.Function
    text: str
    lipschitz: float | None = None
    optimum: float | None = None

    def describe(self) -> str:
        return self.text


PredicateForm = Union[Ball, Relative, Linear, General]
