"""STL syntax tree for the paper's fragment (Section 2.1, eqs. (non-temporal formula), (temporal formula)).

    psi ::= true | mu | not mu | psi_1 and psi_2
    phi ::= G[a,b] psi | F[a,b] psi | F[a,b] G[c,d] psi

The literal ``true`` (the paper's top) has robustness +inf, so as a conjunct it changes no minimum: a conjunction
keeps only its predicates and remembers that ``true`` was written (``top``). A formula whose body is only
``true`` is trivially satisfied; :class:`stlgen.model.Problem` keeps such tasks apart (``trivial_tasks``): they
need no funnel and no controller term.

A predicate ``mu`` is ``P(x) >= 0`` for a continuously differentiable ``P`` of the states of one or more
agents. Predicates carry their *form* (ball, relative ball, linear, general): the form decides the robustness
tightening of Assumption 5 / Example 1 and the closed-form optimum rho^opt, and its numbers are the data that
lets agents of one structure share one generated kernel.

The tree is plain immutable data. Semantics live elsewhere: exact robust semantics on sampled trajectories in
:mod:`stlgen.semantics`, the symbolic (CasADi) robustness in :mod:`stlgen.laws`, the sympy one in
:mod:`stlgen.reference`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import casadi as ca

from .errors import SpecError

#: guard added under the square root of non-squared norms, sqrt(v.v + NORM_GUARD**2): the gradient of
#: ||v|| does not exist at v = 0 (docs/numerics.md, "Norm predicates"). The guarded value is never larger than the
#: exact norm plus NORM_GUARD, so the robustness is conservative by at most 1e-9.
NORM_GUARD = 1e-9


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

    def expression(self, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None) -> ca.SX:
        """The CasADi expression of P, over the given symbolic states (agent id -> column).

        ``numbers`` optionally replaces the form's numbers by symbols (keys ``center``, ``offset``, ``bound``,
        ``coefficients``, ``b``): that is how one kernel serves agents of the same structure.
        """
        return predicate_expression(self.form, states, numbers)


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
# Symbolic robustness (CasADi)
# ----------------------------------------------------------------------------------------------------------
def guarded_norm(v: ca.SX) -> ca.SX:
    """sqrt(v.v + NORM_GUARD^2): a norm with a gradient everywhere (docs/numerics.md, "Norm predicates")."""
    return ca.sqrt(ca.dot(v, v) + NORM_GUARD**2)


def predicate_expression(
    form: PredicateForm, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """P(x) for one predicate form, as a CasADi expression (robust semantics rho^mu = P, Section 2.1)."""
    nums = dict(numbers or {})
    if isinstance(form, Ball):
        c = nums.get("center", ca.DM(form.center))
        bound = nums.get("bound", form.bound)
        v = states[form.agent] - c
        return bound - (ca.dot(v, v) if form.squared else guarded_norm(v))
    if isinstance(form, Relative):
        d = nums.get("offset", ca.DM(form.offset))
        bound = nums.get("bound", form.bound)
        v = states[form.agent] - states[form.other] - d
        return bound - (ca.dot(v, v) if form.squared else guarded_norm(v))
    if isinstance(form, Linear):
        b = nums.get("b", form.offset)
        coefs = nums.get("coefficients")
        terms = [ca.dot(coefs[idx] if coefs is not None else ca.DM(coef), states[agent])
                 for idx, (agent, coef) in enumerate(form.coefficients)]
        total = terms[0]  # a linear predicate has at least one coefficient vector
        for term in terms[1:]:
            total = total + term
        return b - total
    if isinstance(form, General):
        return form.function(*[states[a] for a in form.agents])
    raise TypeError(f"unknown predicate form {form!r}")


def literal_expression(
    literal: Literal, states: Mapping[str, ca.SX], numbers: "Mapping[str, ca.SX] | None" = None
) -> ca.SX:
    """rho of a literal: P for a predicate, -P for its negation (Section 2.1)."""
    if isinstance(literal, Negation):
        return -predicate_expression(literal.predicate.form, states, numbers)
    return predicate_expression(literal.form, states, numbers)


def literal_numbers(lit) -> list[float]:
    """The numbers of a literal's form, in the order :func:`numbers_symbols` reads them back."""
    form = form_of(lit)
    if isinstance(form, Ball):
        return [*form.center, form.bound]
    if isinstance(form, Relative):
        return [*form.offset, form.bound]
    if isinstance(form, Linear):
        return [v for _a, coef in form.coefficients for v in coef] + [form.offset]
    return []


def numbers_symbols(lit, par, pos, dims_of):
    """Symbols that replace the literal's numbers, read from the parameter vector at ``pos``."""
    form = form_of(lit)
    if isinstance(form, Ball):
        n = dims_of(form.agent)
        return {"center": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1
    if isinstance(form, Relative):
        n = dims_of(form.agent)
        return {"offset": par[pos:pos + n], "bound": par[pos + n]}, pos + n + 1
    if isinstance(form, Linear):
        coefs = []
        for a, _c in form.coefficients:
            n = dims_of(a)
            coefs.append(par[pos:pos + n])
            pos += n
        return {"coefficients": coefs, "b": par[pos]}, pos + 1
    return {}, pos


def form_of(literal: Literal) -> PredicateForm:
    return literal.predicate.form if isinstance(literal, Negation) else literal.form

def literal_shape(literal: Literal, roles: Mapping[str, object]) -> tuple:
    """What code built from a literal depends on besides its numbers: the form, negation, the roles of its agents
    (``roles`` maps agent id -> role) and, for norms, squared or not; for general predicates their function."""
    form = form_of(literal)
    extra: tuple[object, ...]
    if isinstance(form, General):
        extra = (form.function.serialize(),)
    elif isinstance(form, (Ball, Relative)):
        extra = (form.squared,)
    else:
        extra = ()
    return (type(form).__name__, isinstance(literal, Negation), tuple(roles[a] for a in form.agents), extra)


def smooth_min_sx(values: ca.SX, eta) -> ca.SX:
    """Smooth conjunction -(1/eta) ln sum_j exp(-eta v_j) (Section 2.1), symbolic, with the shift by the minimum
    (exact for one value). The numeric twin is :func:`stlgen.semantics.smooth_min`."""
    if values.numel() == 1:
        return values
    m = ca.mmin(values)
    return m - ca.log(ca.sum1(ca.exp(-eta * (values - m)))) / eta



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
