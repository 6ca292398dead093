"""STL syntax tree for the paper's fragment (Section 2.1, eqs. (non-temporal formula), (temporal formula)).

    psi ::= true | mu | not mu | psi_1 and psi_2
    phi ::= G[a,b] psi | F[a,b] psi | F[a,b] G[c,d] psi

The literal ``true`` (the paper's top) has robustness +inf, so as a conjunct it changes no minimum: a conjunction
keeps only its predicates and remembers that ``true`` was written (``top``). A formula whose body is only
``true`` is trivially satisfied; :class:`stlgen.problem.problem.Problem` keeps such tasks apart (``trivial_tasks``):
they
need no funnel and no controller term.

A predicate ``mu`` is ``P(x) >= 0`` for a continuously differentiable ``P`` of the states of one or more
agents. Predicates carry their *form* (ball, relative ball, linear, general): the form decides the robustness
tightening of Assumption 5 / Example 1 and the closed-form optimum rho^opt, and its numbers are the data that
lets agents of one structure share one generated kernel.

The tree is plain immutable data. Semantics live elsewhere: exact robust semantics on sampled trajectories in
:mod:`stlgen.stl.semantics`, the symbolic (CasADi) robustness in :mod:`stlgen.laws.kernels`, the sympy one in
:mod:`stlgen.reference.simulate`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import casadi as ca

from stlgen.errors import SpecError
from stlgen.stl.forms import Ball, General, Linear, PredicateForm, Relative, _vec


@dataclass(frozen=True)
class Predicate:
    """An STL predicate ``mu := P(x) >= 0`` (Section 2.1)."""

    form: PredicateForm

    @property
    def agents(self) -> tuple[str, ...]:
        return self.form.agents

    @property
    def text(self) -> str:
        return self.form.describe()


@dataclass(frozen=True)
class Negation:
    """``not mu``: robustness ``-P``. Only predicates may be negated (the paper's fragment)."""

    predicate: Predicate

    @property
    def agents(self) -> tuple[str, ...]:
        return self.predicate.agents

    @property
    def text(self) -> str:
        return f"!({self.predicate.text})"


Literal = Union[Predicate, Negation]


@dataclass(frozen=True)
class Top:
    """The literal ``true`` of eq. (definition of non temporal formula): robustness +inf."""

    @property
    def text(self) -> str:
        return "true"


#: the literal ``true``, for the helpers :func:`always`, :func:`eventually`, :func:`eventually_always`
TRUE = Top()


def literal_agents(literals) -> tuple[str, ...]:
    """The agents of ``literals``, in the order of their first appearance (the order states are stacked in)."""
    seen: list[str] = []
    for lit in literals:
        for a in lit.agents:
            if a not in seen:
                seen.append(a)
    return tuple(seen)


@dataclass(frozen=True)
class Conjunction:
    """``psi = psi_1 and ... and psi_p``; each conjunct a (possibly negated) predicate. ``top``: the formula also
    had the conjunct ``true`` (dropped: min(+inf, v) = v); with ``top`` the predicates may be none (psi = true)."""

    literals: tuple[Literal, ...]
    top: bool = False

    @property
    def trivial(self) -> bool:
        """psi = true: robustness +inf, satisfied by every trajectory."""
        return not self.literals

    def __post_init__(self) -> None:
        if not self.literals and not self.top:
            raise SpecError("a conjunction needs at least one predicate (or the literal true)")
        for lit in self.literals:
            if not isinstance(lit, (Predicate, Negation)):
                raise SpecError(f"conjunct {lit!r} is not a predicate or a negated predicate")

    @property
    def agents(self) -> tuple[str, ...]:
        return literal_agents(self.literals)

    @property
    def text(self) -> str:
        return " & ".join(["true"] * self.top + [f"({lit.text})" for lit in self.literals])


def _check_interval(a: float, b: float, what: str) -> None:
    if not (math.isfinite(a) and math.isfinite(b)):
        raise SpecError(f"{what}: interval [{a}, {b}] is not finite")
    if a < 0:
        raise SpecError(f"{what}: interval [{a:g}, {b:g}] starts before 0")
    if a > b:
        raise SpecError(f"{what}: interval [{a:g}, {b:g}] has a > b")


@dataclass(frozen=True)
class Always:
    """``G[a,b] psi``."""

    a: float
    b: float
    body: Conjunction

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b, "G")

    @property
    def text(self) -> str:
        return f"G[{self.a:g},{self.b:g}]({self.body.text})"


@dataclass(frozen=True)
class Eventually:
    """``F[a,b] psi``."""

    a: float
    b: float
    body: Conjunction

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b, "F")

    @property
    def text(self) -> str:
        return f"F[{self.a:g},{self.b:g}]({self.body.text})"


@dataclass(frozen=True)
class EventuallyAlways:
    """``F[a,b] G[c,d] psi``."""

    a: float
    b: float
    c: float
    d: float
    body: Conjunction

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b, "F")
        _check_interval(self.c, self.d, "G")

    @property
    def text(self) -> str:
        return f"F[{self.a:g},{self.b:g}]G[{self.c:g},{self.d:g}]({self.body.text})"


Formula = Union[Always, Eventually, EventuallyAlways]


def window(formula: Formula) -> tuple[float, float]:
    """The time window T_wdw whose robustness the formula's value at t = 0 depends on (Assumption 7)."""
    if isinstance(formula, EventuallyAlways):
        return (formula.a + formula.c, formula.b + formula.d)
    return (formula.a, formula.b)


# ----------------------------------------------------------------------------------------------------------
# Helpers that read like the paper
# ----------------------------------------------------------------------------------------------------------
def ball(agent: str, center: Sequence[float], bound: float, squared: bool = False) -> Predicate:
    """``norm(x_agent - center) <= bound`` (``squared``: ``norm(...)**2 <= bound``)."""
    return Predicate(Ball(str(agent), _vec(center, f"center of ball around agent {agent}"), float(bound), squared))


def near(agent: str, other: str, bound: float, squared: bool = True, offset: Sequence[float] | None = None,
         dimension: int | None = None) -> Predicate:
    """``norm(x_agent - x_other - offset)**2 <= bound`` (formation / proximity)."""
    if offset is None:
        if dimension is None:
            raise SpecError(f"near({agent}, {other}): give an offset or the state dimension")
        offset = [0.0] * dimension
    if str(agent) == str(other):
        raise SpecError(f"near({agent}, {other}): an agent cannot be near itself")
    return Predicate(Relative(str(agent), str(other), _vec(offset, "offset"), float(bound), squared))


def linear(coefficients: Mapping[str, Sequence[float]], offset: float) -> Predicate:
    """``sum_j a_j . x_j <= offset``."""
    coefs = tuple((str(a), _vec(c, f"coefficients of agent {a}")) for a, c in coefficients.items())
    if not coefs:
        raise SpecError("linear predicate without any agent")
    return Predicate(Linear(coefs, float(offset)))


def predicate(expression: ca.SX, states: Mapping[str, ca.SX], text: str | None = None,
              lipschitz: float | None = None, optimum: float | None = None) -> Predicate:
    """``expression >= 0`` for any CasADi expression of agents' state symbols (``states``: agent id -> the symbol
    the expression uses for that agent's state). Only the agents whose symbols appear are involved. ``lipschitz``
    bounds ||dP/dx_j|| (needed when a task estimates one of them, Assumption 5); ``optimum`` is rho^opt if known.
    ``text`` names the predicate in reports (default: the expression); it reads ``text >= 0`` unless it has its
    own comparison.
    """
    expr = ca.SX(expression)
    if expr.numel() != 1:
        raise SpecError(f"predicate expression must be scalar, got shape {expr.shape}")
    used = set(ca.symvar(expr))
    agents = tuple(str(a) for a, sym in states.items() if used & set(ca.symvar(sym)))
    if not agents:
        raise SpecError(f"predicate {text or expr} uses no agent's state")
    allowed = set().union(*(set(ca.symvar(states[a])) for a in states))
    if not used <= allowed:
        extra = ", ".join(sorted(str(s) for s in used - allowed))
        raise SpecError(f"predicate {text or expr} uses symbols that are no agent's state: {extra}")
    function = ca.Function("predicate", [states[a] for a in agents], [expr])
    shown = text or str(expr)
    if not any(op in shown for op in ("<", ">")):
        shown = f"{shown} >= 0"
    return Predicate(General(agents, function, shown, lipschitz, optimum))


def conjunction(*literals: "Literal | Top") -> Conjunction:
    """psi from literals; :data:`TRUE` among them is dropped and remembered (``top``)."""
    return Conjunction(tuple(lit for lit in literals if not isinstance(lit, Top)),
                       top=any(isinstance(lit, Top) for lit in literals))


def always(a: float, b: float, *literals: "Literal | Top") -> Always:
    return Always(float(a), float(b), conjunction(*literals))


def eventually(a: float, b: float, *literals: "Literal | Top") -> Eventually:
    return Eventually(float(a), float(b), conjunction(*literals))


def eventually_always(a: float, b: float, c: float, d: float, *literals: "Literal | Top") -> EventuallyAlways:
    return EventuallyAlways(float(a), float(b), float(c), float(d), conjunction(*literals))


def negate(predicate: Predicate) -> Negation:
    if not isinstance(predicate, Predicate):
        raise SpecError("only a predicate can be negated (the paper's fragment, eq. (non-temporal formula))")
    return Negation(predicate)
