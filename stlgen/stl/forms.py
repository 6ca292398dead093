"""The forms of a predicate mu (Section 2.1): a ball around a point, a relative ball between two agents (formation), a
half-space, or a general CasADi expression with a Lipschitz bound (for the tightening of Assumption 5 and Example
1).

Each form carries what every stage needs of it (CVXPY's way with atoms): its P(x) as a CasADi expression with its
numbers as parameters (eq. (robustness); one kernel per structure), its numbers and their symbols, its structure
key, its exact value on sampled signals (numpy, the yardstick of :mod:`stlgen.stl.semantics`), the check of its
dimensions against the agents, the sup of P when it has a closed form (rho^opt, Assumption 7), and a bound on
||dP/dx_j|| (the Lipschitz tightening of Assumption 5 and the network's sender bounds). The design's checks
specialise on the forms they know in closed form and treat any other form through these methods, so a new form is
a class here, its recognition in :mod:`stlgen.spec.predicate_forms` and its independent twin in
:mod:`stlgen.reference.predicates` (docs/architecture.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence, Union

import casadi as ca
import numpy as np

from stlgen.errors import SpecError
from stlgen.stl.norms import check_dimension, farthest, guarded_norm, norm_term

#: a box per agent, (lower corner, upper corner), over which a gradient bound is taken
Boxes = Mapping[str, "tuple[np.ndarray, np.ndarray]"]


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

    def expression(self, states: Mapping[str, ca.SX], numbers: Mapping[str, ca.SX]) -> ca.SX:
        c = numbers.get("center", ca.DM(self.center))
        bound = numbers.get("bound", self.bound)
        v = states[self.agent] - c
        return bound - (ca.dot(v, v) if self.squared else guarded_norm(v))

    def numbers(self) -> list[float]:
        return [*self.center, self.bound]

    def number_symbols(self, par, pos: int, dims_of: Callable[[str], int]) -> tuple[dict, int]:
        n = dims_of(self.agent)
        return {"center": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1

    def structure(self) -> tuple:
        return (self.squared,)

    def values(self, signals: Mapping[str, np.ndarray], what: str) -> np.ndarray:
        x = signals[self.agent]
        c = check_dimension(x, self.center, self.agent, what)
        return self.bound - norm_term(x - c, self.squared)

    def check_dimensions(self, dims: Mapping[str, int], where: str) -> None:
        if len(self.center) != dims[self.agent]:
            raise SpecError(f"{where}: centre has {len(self.center)} components, "
                            f"x[{self.agent}] has {dims[self.agent]}")

    def supremum(self) -> float:
        return float(self.bound)

    def gradient_bound(self, agent: str, boxes: Boxes | None) -> float | None:
        if agent != self.agent:
            return 0.0
        if not self.squared:
            return 1.0
        if boxes is None:
            return None
        lo, hi = boxes[self.agent]
        return 2.0 * farthest(lo, hi, np.array(self.center))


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

    def expression(self, states: Mapping[str, ca.SX], numbers: Mapping[str, ca.SX]) -> ca.SX:
        d = numbers.get("offset", ca.DM(self.offset))
        bound = numbers.get("bound", self.bound)
        v = states[self.agent] - states[self.other] - d
        return bound - (ca.dot(v, v) if self.squared else guarded_norm(v))

    def numbers(self) -> list[float]:
        return [*self.offset, self.bound]

    def number_symbols(self, par, pos: int, dims_of: Callable[[str], int]) -> tuple[dict, int]:
        n = dims_of(self.agent)
        return {"offset": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1

    def structure(self) -> tuple:
        return (self.squared,)

    def values(self, signals: Mapping[str, np.ndarray], what: str) -> np.ndarray:
        x, y = signals[self.agent], signals[self.other]
        d = check_dimension(x, self.offset, self.agent, what)
        check_dimension(y, self.offset, self.other, what)
        return self.bound - norm_term(x - y - d, self.squared)

    def check_dimensions(self, dims: Mapping[str, int], where: str) -> None:
        na, no = dims[self.agent], dims[self.other]
        if na != no:
            raise SpecError(f"{where}: x[{self.agent}] has dimension {na}, x[{self.other}] has {no}")
        if len(self.offset) != na:
            raise SpecError(f"{where}: offset has {len(self.offset)} components, expected {na}")

    def supremum(self) -> float:
        return float(self.bound)

    def gradient_bound(self, agent: str, boxes: Boxes | None) -> float | None:
        if agent not in self.agents:
            return 0.0
        if not self.squared:
            return 1.0
        if boxes is None:
            return None
        (alo, ahi), (blo, bhi) = boxes[self.agent], boxes[self.other]
        off = np.array(self.offset)
        spread = np.maximum(np.abs(alo - bhi - off), np.abs(ahi - blo - off))
        return 2.0 * float(np.linalg.norm(spread))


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

    def expression(self, states: Mapping[str, ca.SX], numbers: Mapping[str, ca.SX]) -> ca.SX:
        b = numbers.get("b", self.offset)
        coefs = numbers.get("coefficients")
        terms = [ca.dot(coefs[idx] if coefs is not None else ca.DM(coef), states[agent])
                 for idx, (agent, coef) in enumerate(self.coefficients)]
        total = terms[0]  # a linear predicate has at least one coefficient vector
        for term in terms[1:]:
            total = total + term
        return b - total

    def numbers(self) -> list[float]:
        return [v for _a, coef in self.coefficients for v in coef] + [self.offset]

    def number_symbols(self, par, pos: int, dims_of: Callable[[str], int]) -> tuple[dict, int]:
        coefs = []
        for a, _c in self.coefficients:
            n = dims_of(a)
            coefs.append(par[pos:pos + n])
            pos += n
        return {"coefficients": coefs, "b": par[pos]}, pos + 1

    def structure(self) -> tuple:
        return ()

    def values(self, signals: Mapping[str, np.ndarray], what: str) -> np.ndarray:
        total = np.zeros(next(iter(signals.values())).shape[0])
        for agent, coef in self.coefficients:
            x = signals[agent]
            total = total + x @ check_dimension(x, coef, agent, what)
        return self.offset - total

    def check_dimensions(self, dims: Mapping[str, int], where: str) -> None:
        for agent, coef in self.coefficients:
            if len(coef) != dims[agent]:
                raise SpecError(f"{where}: coefficients of x[{agent}] have {len(coef)} components, "
                                f"expected {dims[agent]}")

    def supremum(self) -> float:
        return math.inf

    def gradient_bound(self, agent: str, boxes: Boxes | None) -> float | None:
        coef = dict(self.coefficients)
        return float(np.linalg.norm(coef[agent])) if agent in coef else 0.0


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

    def expression(self, states: Mapping[str, ca.SX], numbers: Mapping[str, ca.SX]) -> ca.SX:
        return self.function(*[states[a] for a in self.agents])

    def numbers(self) -> list[float]:
        return []

    def number_symbols(self, par, pos: int, dims_of: Callable[[str], int]) -> tuple[dict, int]:
        return {}, pos

    def structure(self) -> tuple:
        return (self.function.serialize(),)

    def values(self, signals: Mapping[str, np.ndarray], what: str) -> np.ndarray:
        function: ca.Function = self.function
        if function.n_out() < 1 or function.size1_out(0) * function.size2_out(0) != 1:
            raise ValueError(f"{what}: the CasADi function must return one scalar P")
        T = next(iter(signals.values())).shape[0]
        args = [np.ascontiguousarray(signals[a].T) for a in self.agents]
        out = function.map(T)(*args)
        if isinstance(out, (tuple, list)):
            out = out[0]
        return np.asarray(ca.DM(out), dtype=float).reshape(-1)

    def check_dimensions(self, dims: Mapping[str, int], where: str) -> None:
        """Nothing to check: the spec reader builds the function from the agents' own state symbols."""

    def supremum(self) -> float:
        return math.nan if self.optimum is None else float(self.optimum)

    def gradient_bound(self, agent: str, boxes: Boxes | None) -> float | None:
        if agent not in self.agents:
            return 0.0
        return None if self.lipschitz is None else float(self.lipschitz)


PredicateForm = Union[Ball, Relative, Linear, General]
