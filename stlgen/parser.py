"""Parsers for the strings inside a spec: arithmetic expressions (dynamics, disturbances) and STL tasks.

Both use one lark grammar (``stlgen/grammar.lark``, LALR(1)); nothing is ever ``eval``-ed. Expressions become
CasADi SX. A task becomes a :mod:`stlgen.stl` formula of the paper's fragment (Section 2.1,
eqs. (non-temporal formula), (temporal formula)):

    phi ::= G[a,b] psi | F[a,b] psi | F[a,b] G[c,d] psi,     psi ::= mu | not mu | psi_1 and psi_2

Each predicate is given its *form* by pattern matching on the parse tree, after turning ``c >= lhs`` into
``lhs <= c``:

- ``norm(x[i] - V) <= c``, ``norm(x[i] - V)^2 <= c``, ``dot(x[i] - V, x[i] - V) <= c``  -> :class:`~stlgen.stl.Ball`
- ``norm(x[i] - x[j] - V)^q <= c`` (also ``+ V``)                                     -> :class:`~stlgen.stl.Relative`
- anything affine in the states (CasADi: the Jacobian does not depend on them)        -> :class:`~stlgen.stl.Linear`
- everything else                                                                     -> :class:`~stlgen.stl.General`

A norm bounded from below, ``norm(...) >= c``, is the negation of the ball ``norm(...) < c``; strict and non-strict
comparisons are treated alike (the robustness is the same function).
"""
from __future__ import annotations

import functools
import importlib.resources
import math
import re
import sys
from typing import Callable, Mapping

import casadi as ca
from lark import Lark, Token, Tree
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from . import stl
from .errors import SpecError
from .limits import MAX_TEXT_CHARS, check_text
from .model import Agent

__all__ = ["parse_expression", "parse_formula", "parse_predicate", "SCALAR_FUNCTIONS", "CONSTANTS"]

#: scalar functions usable in expressions and formulas: name -> (number of arguments, CasADi implementation)
SCALAR_FUNCTIONS: dict[str, tuple[int, Callable]] = {
    "sin": (1, ca.sin),
    "cos": (1, ca.cos),
    "tan": (1, ca.tan),
    "asin": (1, ca.asin),
    "acos": (1, ca.acos),
    "atan": (1, ca.atan),
    "sinh": (1, ca.sinh),
    "cosh": (1, ca.cosh),
    "tanh": (1, ca.tanh),
    "exp": (1, ca.exp),
    "log": (1, ca.log),
    "sqrt": (1, ca.sqrt),
    "abs": (1, ca.fabs),
    "atan2": (2, ca.atan2),
    "min": (2, ca.fmin),
    "max": (2, ca.fmax),
}
#: named constants
CONSTANTS: dict[str, float] = {"pi": math.pi}
#: functions of vectors, only in formulas
VECTOR_FUNCTIONS = ("norm", "dot")

#: the paper's fragment (Section 2.1, eqs. (non-temporal formula), (temporal formula)), as error messages name it
_FRAGMENT = "the supported fragment (G, F, F\u2218G over conjunctions)"
#: operators of full STL (and of past-time STL) that the fragment does not have, by their usual spellings
_INFIX_OPERATORS = {
    "U": "until", "until": "until", "R": "release", "release": "release", "W": "weak until", "S": "since",
    "since": "since", "implies": "implication", "iff": "equivalence", "xor": "exclusive or",
}
_PREFIX_OPERATORS = {
    "X": "next", "next": "next", "H": "historically", "historically": "historically", "O": "once", "once": "once",
    "Y": "previous", "previous": "previous", "P": "once (past eventually)",
}
_SYMBOL_OPERATORS = (("<->", "equivalence"), ("<=>", "equivalence"), ("->", "implication"), ("=>", "implication"))
_PREFIX_BEFORE = re.compile(r"(?<![\w.\[\]'\"])([A-Za-z]+)\s*(\[\s*[-+]?[\d.eE+-]*\s*)?$")
_LEADING_WORD = re.compile(r"\s*([A-Za-z]+)\s*[\[(]")
_TEMPORAL_RULES = ("always", "eventually")


# ----------------------------------------------------------------------------------------------------------
# The lark parser
# ----------------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _lark() -> Lark:
    grammar = importlib.resources.files("stlgen").joinpath("grammar.lark").read_text(encoding="utf-8")
    return Lark(grammar, parser="lalr", start=["expression_text", "formula_text"], propagate_positions=True)


def _short(text: str, limit: int = 120) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


_TERMINAL_NAMES = {"NAME": "a name", "NUMBER": "a number", "STRING": "a quoted agent id", "$END": "the end"}


def _describe_terminals(names, start: str = "formula_text") -> str:
    lark = _lark()
    out = set()
    for name in names:
        if name == "STRING" and start != "formula_text":
            continue
        if name in _TERMINAL_NAMES:
            out.add(_TERMINAL_NAMES[name])
            continue
        try:
            term = lark.get_terminal(name)
        except KeyError:
            out.add(name)
            continue
        value = term.pattern.value
        out.add(f"'{value}'" if term.pattern.type == "str" else name)
    return ", ".join(sorted(out))


_TEMPORAL_INSIDE = re.compile(r"(&|\||\band\b|\bor\b|!|~|\bnot\b)\s*\(?\s*(G|F|always|eventually)\s*\[")


def _syntax_error(text: str, err: UnexpectedInput, what: str, start: str) -> SpecError:
    column = getattr(err, "column", None)
    if isinstance(err, UnexpectedCharacters):
        pos = err.pos_in_stream
        found = f"character {text[pos]!r}" if pos is not None and 0 <= pos < len(text) else "character"
        expected = _describe_terminals(err.allowed or (), start)
    elif isinstance(err, UnexpectedToken):
        tok = err.token
        found = "end of text" if tok.type == "$END" else f"{tok.value!r}"
        expected = _describe_terminals(err.expected or (), start)
    elif isinstance(err, UnexpectedEOF):
        found = "end of text"
        expected = _describe_terminals(err.expected or (), start)
    else:  # pragma: no cover - lark has no other kinds
        found, expected = "input", ""
    inside = _TEMPORAL_INSIDE.search(text) if start == "formula_text" else None
    if inside is not None and inside.start(2) <= _error_position(err, len(text)):
        # a temporal operator after a connective: the grammar reads it as a name, the real cause is the fragment
        return SpecError(
            f"{what}: {_short(text)!r}: {inside.group(2)}[...] after {inside.group(1)!r} (column {inside.start(2) + 1})"
            f" is not in {_FRAGMENT}: a temporal operator may only stand at the front of the task, as G[a,b] psi,"
            " F[a,b] psi or F[a,b] G[c,d] psi"
        )
    where = f" at column {column}" if isinstance(column, int) and column > 0 else ""
    msg = f"{what}: cannot parse {_short(text)!r}: unexpected {found}{where}"
    if expected:
        msg += f" (expected {expected})"
    return SpecError(msg)


def _error_position(err: UnexpectedInput, end: int) -> int:
    """The offset in the text at which lark gave up (the offending token's start, else the end of the text)."""
    if isinstance(err, UnexpectedToken) and err.token.type != "$END":
        return err.token.start_pos
    pos = getattr(err, "pos_in_stream", None)
    return pos if isinstance(pos, int) and 0 <= pos <= end else end


def _unsupported_operator(text: str, err: UnexpectedInput) -> str | None:
    """The STL operator outside the fragment that made the parse fail (until, release, next, implication, ...),
    read from the text at and just before the error position; None if the error is of another kind."""
    pos = _error_position(err, len(text))
    word = re.match(r"[A-Za-z]+", text[pos:])
    if word and word.group(0) in _INFIX_OPERATORS:
        return _INFIX_OPERATORS[word.group(0)]
    for start in (pos, pos - 1, pos - 2):  # "->" fails on its '>', "<->" on its '<' or '-'
        for symbol, name in _SYMBOL_OPERATORS:
            if start >= 0 and text.startswith(symbol, start):
                return name
    before = _PREFIX_BEFORE.search(text[:pos])
    if before and before.group(1) in _PREFIX_OPERATORS:
        return _PREFIX_OPERATORS[before.group(1)]
    leading = _LEADING_WORD.match(text)  # "U[1,2](...)", "X (...)": an operator where G or F must stand
    if leading and leading.group(1) in _PREFIX_OPERATORS:
        return _PREFIX_OPERATORS[leading.group(1)]
    if leading and leading.group(1) in _INFIX_OPERATORS:
        return _INFIX_OPERATORS[leading.group(1)] + " (a binary operator, here in front)"
    return None


def _parse(text: object, start: str, what: str) -> Tree:
    if not isinstance(text, str):
        raise SpecError(f"{what}: expected a string, got {type(text).__name__}")
    if not text.strip():
        raise SpecError(f"{what}: empty text")
    check_text(text, what)  # length and nesting limits before lark sees it
    try:
        return _lark().parse(text, start=start)
    except UnexpectedInput as err:
        operator = _unsupported_operator(text, err) if start == "formula_text" else None
        if operator is not None:
            raise SpecError(
                f"{what}: {_short(text)!r}: {operator} is not in {_FRAGMENT}; a task is G[a,b] psi, F[a,b] psi or"
                " F[a,b] G[c,d] psi, psi a conjunction of predicates and negated predicates"
            ) from None
        raise _syntax_error(text, err, what, start) from None
    except LarkError as err:  # pragma: no cover - defensive: any other lark failure is still a spec error
        raise SpecError(f"{what}: cannot parse {_short(text)!r}: {err}") from None


def _source(text: str, node) -> str:
    if isinstance(node, Token):
        return str(node)
    meta = node.meta
    if getattr(meta, "empty", True):
        return ""
    return text[meta.start_pos : meta.end_pos]


def _number_token(tok: Token, what: str) -> float:
    value = float(tok)
    if not math.isfinite(value):
        raise SpecError(f"{what}: number {str(tok)!r} is too large")
    return value


def _guard_depth(fn):
    """Deeply nested text (thousands of parentheses) is a spec error, not a crash."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        # a text within the limits of stlgen.limits (length, nesting) may still be a long flat chain, a + b + ...
        # or 700 conjuncts, whose left-leaning tree is as deep as it is long: allow that depth
        previous = sys.getrecursionlimit()
        sys.setrecursionlimit(max(previous, 2 * MAX_TEXT_CHARS + 1000))
        try:
            return fn(*args, **kwargs)
        except RecursionError:
            raise SpecError("expression is nested too deeply") from None
        finally:
            sys.setrecursionlimit(previous)

    return wrapper


# ----------------------------------------------------------------------------------------------------------
# Scalar expressions (dynamics, disturbances)
# ----------------------------------------------------------------------------------------------------------
@_guard_depth
def parse_expression(text: str, symbols: Mapping[str, ca.SX], *, what: str = "expression") -> ca.SX:
    """The CasADi expression of ``text`` over the scalar ``symbols`` (name -> SX scalar), plus the constant ``pi``.

    Allowed: numbers (``1e-3``), names, ``+ - * / ^ **`` (power right-associative), unary minus, parentheses and
    the functions of :data:`SCALAR_FUNCTIONS`. ``what`` names the expression in error messages.
    """
    tree = _parse(text, "expression_text", what)
    return _ScalarEvaluator(text, dict(symbols), what).eval(tree)


class _ScalarEvaluator:
    def __init__(self, text: str, symbols: dict[str, ca.SX], what: str):
        self.text = text
        self.symbols = symbols
        self.what = what

    def fail(self, message: str) -> SpecError:
        return SpecError(f"{self.what} {_short(self.text)!r}: {message}")

    def allowed_names(self) -> str:
        return ", ".join(list(self.symbols) + [c for c in CONSTANTS if c not in self.symbols])

    def eval(self, node) -> ca.SX:
        if isinstance(node, Token):  # pragma: no cover - every token sits under a named rule
            raise self.fail(f"unexpected {node!r}")
        kind = node.data
        ch = node.children
        if kind == "number":
            return ca.SX(_number_token(ch[0], self.what))
        if kind == "name":
            name = str(ch[0])
            if name in self.symbols:
                return self.symbols[name]
            if name in CONSTANTS:
                return ca.SX(CONSTANTS[name])
            hint = ""
            if name == "t":
                hint = " (time t is allowed only in disturbance expressions)"
            elif name in SCALAR_FUNCTIONS:
                hint = f" ({name} is a function: write {name}(...))"
            raise self.fail(f"unknown name {name!r}{hint}; allowed names: {self.allowed_names()}")
        if kind in ("add", "sub", "mul", "div", "pow"):
            a, b = self.eval(ch[0]), self.eval(ch[1])
            return _BINARY[kind](a, b)
        if kind == "neg":
            return -self.eval(ch[0])
        if kind == "pos":
            return self.eval(ch[0])
        if kind == "call":
            name = str(ch[0])
            args = [self.eval(a) for a in ch[1].children]
            if name not in SCALAR_FUNCTIONS:
                extra = " (norm and dot are for STL formulas)" if name in VECTOR_FUNCTIONS else ""
                raise self.fail(
                    f"unknown function {name!r}{extra}; functions: {', '.join(SCALAR_FUNCTIONS)}"
                )
            arity, fn = SCALAR_FUNCTIONS[name]
            if len(args) != arity:
                raise self.fail(f"{name} takes {arity} argument{'s' if arity > 1 else ''}, got {len(args)}")
            return fn(*args)
        if kind in ("index", "component", "vector", "string"):
            raise self.fail(
                f"{_source(self.text, node)!r}: vectors, indexing and agent states are allowed only in STL formulas"
            )
        raise self.fail(f"{kind} is not allowed in an expression")  # pragma: no cover - grammar has no other rule


_BINARY = {
    "add": lambda a, b: a + b,
    "sub": lambda a, b: a - b,
    "mul": lambda a, b: a * b,
    "div": lambda a, b: a / b,
    "pow": lambda a, b: a**b,
}


# ----------------------------------------------------------------------------------------------------------
# STL formulas
# ----------------------------------------------------------------------------------------------------------
@_guard_depth
def parse_formula(
    text: str, agents: Mapping[str, Agent], owner: str, lipschitz: float | None = None
) -> stl.Formula:
    """The STL task ``text`` of agent ``owner`` as a formula of the paper's fragment.

    ``agents`` maps agent id -> :class:`~stlgen.model.Agent` (for state sizes and component names); ``lipschitz``
    is attached to every :class:`~stlgen.stl.General` predicate (Assumption 5). Raises :class:`SpecError` for
    syntax errors, unknown agents or names, dimension mismatches and anything outside the fragment.
    """
    owner = str(owner)
    what = f"task of agent {owner}"
    tree = _parse(text, "formula_text", what)
    return _FormulaBuilder(_TaskScope(text, agents, owner, lipschitz, what)).formula(tree)


def parse_predicate(
    text: str, agents: Mapping[str, Agent], owner: str = "", lipschitz: float | None = None
) -> stl.Literal:
    """One literal (a predicate or a negated predicate) written on its own, e.g. ``norm(x[1] - x[2])^2 <= 4``."""
    what = f"predicate of agent {owner}" if owner else "predicate"
    tree = _parse(text, "formula_text", what)
    literals = _FormulaBuilder(_TaskScope(text, agents, str(owner), lipschitz, what)).literals(tree)
    if len(literals) != 1:
        raise SpecError(f"{what} {_short(text)!r}: expected one predicate, found {len(literals)}")
    return literals[0]


def _temporal_name(node: Tree) -> str:
    return "G" if node.data == "always" else "F"


class _TaskScope:
    """What the readers of one task share: its text, the agents it may name, and one CasADi symbol per agent state."""

    def __init__(self, text: str, agents: Mapping[str, Agent], owner: str, lipschitz: float | None, what: str):
        self.text = text
        # the loader passes a dict keyed by id text: use it as is (copying it per task would be O(N^2))
        string_keyed = isinstance(agents, dict) and isinstance(next(iter(agents), ""), str)
        self.agents = agents if string_keyed else {str(k): v for k, v in agents.items()}
        self.owner = owner
        self.lipschitz = lipschitz
        self.what = what
        self.symbols: dict[str, ca.SX] = {}
        self.count = 0  # predicates read so far (names the General predicates' CasADi functions)

    def fail(self, message: str) -> SpecError:
        return SpecError(f"{self.what}: {message}")

    def state(self, agent: str) -> ca.SX:
        if agent not in self.symbols:
            self.symbols[agent] = ca.SX.sym(f"x_{_c_name(agent)}", self.agents[agent].n)
        return self.symbols[agent]


class _FormulaBuilder:
    """The temporal structure of one task (eq. (temporal formula)) and its conjunction of literals
    (eq. (non-temporal formula)); each predicate's form comes from :class:`_PredicateReader`."""

    def __init__(self, scope: _TaskScope):
        self.scope = scope
        self.text = scope.text
        self.what = scope.what
        self.fail = scope.fail
        self.predicates = _PredicateReader(scope)

    def interval(self, node: Tree, op: str) -> tuple[float, float]:
        values = []
        for b in node.children:
            tok = b.children[0]
            assert isinstance(tok, Token), "the grammar makes each bound of an interval one NUMBER token"
            v = _number_token(tok, self.what)
            values.append(-v if b.data == "negative_bound" else v)
        a, b = values
        if a < 0:
            raise self.fail(f"interval [{a:g}, {b:g}] of {op} starts before 0 (a, b >= 0 in eq. (temporal formula))")
        if a > b:
            raise self.fail(f"interval [{a:g}, {b:g}] of {op} has a > b (eq. (temporal formula) needs a <= b)")
        return a, b

    def formula(self, tree: Tree) -> stl.Formula:
        if not (isinstance(tree, Tree) and tree.data in _TEMPORAL_RULES):
            raise self.fail(
                f"{_short(self.text)!r} has no temporal operator in front; a task is G[a,b] psi, F[a,b] psi or"
                f" F[a,b] G[c,d] psi (eq. (temporal formula))"
            )
        op = _temporal_name(tree)
        a, b = self.interval(tree.children[0], op)
        inner = tree.children[1]
        if op == "F" and isinstance(inner, Tree) and inner.data == "always":
            c, d = self.interval(inner.children[0], "G")
            body = self.conjunction(inner.children[1], outer=f"F[{a:g},{b:g}] G[{c:g},{d:g}]")
            return stl.EventuallyAlways(a, b, c, d, body)
        if isinstance(inner, Tree) and inner.data in _TEMPORAL_RULES:
            raise self.fail(
                f"{op}\u2218{_temporal_name(inner)} ({_temporal_name(inner)}[...] directly inside {op}[{a:g},{b:g}])"
                f" is not in {_FRAGMENT}: the only nesting of temporal operators is F[a,b] G[c,d]"
            )
        body = self.conjunction(inner, outer=f"{op}[{a:g},{b:g}]")
        return stl.Always(a, b, body) if op == "G" else stl.Eventually(a, b, body)

    def conjunction(self, node, outer: str) -> stl.Conjunction:
        return stl.conjunction(*self._collect_all(node, outer))

    def literals(self, node, outer: str = "") -> list[stl.Literal]:
        found = self._collect_all(node, outer)
        if any(isinstance(lit, stl.Top) for lit in found):
            raise self.fail("the literal true is not a predicate (it may only be a conjunct of a task)")
        return found

    def _collect_all(self, node, outer: str) -> list:
        out: list = []
        self._collect(node, False, out, outer)
        return out

    def _collect(self, node, negated: bool, out: list, outer: str) -> None:
        kind = node.data
        if kind == "conjunction":
            if negated:
                raise self.fail(
                    f"negation of the conjunction {_short(_source(self.text, node))!r} is not in {_FRAGMENT}: only a"
                    " predicate may be negated"
                )
            for child in node.children:
                self._collect(child, False, out, outer)
        elif kind == "negation":
            self._collect(node.children[0], not negated, out, outer)
        elif kind == "top":  # the literal true (eq. (definition of non temporal formula)): robustness +inf
            if negated:
                raise self.fail(f"negation of true in {_short(self.text)!r}: only a predicate may be negated "
                                f"({_FRAGMENT})")
            out.append(stl.TRUE)
        elif kind == "disjunction":
            raise self.fail(f"disjunction (in {_short(_source(self.text, node))!r}) is not in {_FRAGMENT}")
        elif kind in _TEMPORAL_RULES:
            where = f" inside {outer}" if outer else ""
            raise self.fail(
                f"temporal operator {_temporal_name(node)}[...]{where} is not in {_FRAGMENT}: temporal operators may"
                " only stand at the front of the task, as G[a,b] psi, F[a,b] psi or F[a,b] G[c,d] psi"
            )
        elif kind == "comparison":
            form, flip = self.predicates.form(node)
            pred = stl.Predicate(form)
            out.append(stl.Negation(pred) if negated != flip else pred)
        else:
            raise self.fail(
                f"{_short(_source(self.text, node))!r} is not a predicate; write a comparison such as"
                " norm(x[1] - [0, 2]) <= 7"
            )


class _PredicateReader:
    """The form of one predicate ``lhs OP rhs`` (Section 2.1): a norm pattern (:class:`_NormPattern`), else
    :class:`~stlgen.stl.Linear` if affine in the states, else :class:`~stlgen.stl.General`."""

    def __init__(self, scope: _TaskScope):
        self.scope = scope

    def form(self, node: Tree) -> tuple[stl.PredicateForm, bool]:
        """The form of ``lhs OP rhs`` and whether it is negated (``norm(...) >= c`` is ``not norm(...) < c``)."""
        scope = self.scope
        left, op, right = node.children
        ptext = " ".join(_source(scope.text, node).split())
        ev = _VectorEvaluator(scope, ptext)
        lhs, rhs = ev.eval(left), ev.eval(right)  # in written order: agents are listed as they first appear
        if str(op) in (">=", ">"):
            left, right, lhs, rhs = right, left, rhs, lhs
        # now the predicate reads  left <= right
        for side, value in ((left, lhs), (right, rhs)):
            if value.shape != (1, 1):
                raise ev.fail(
                    f"{_source(scope.text, side).strip()!r} has {value.shape[0]} components;"
                    " a predicate compares scalars"
                )
        scope.count += 1
        norms = _NormPattern(scope, ev)
        if _is_constant(rhs):
            form = norms.match(left, _constant_number(rhs, ev, "bound"))
            if form is not None:
                return form, False
        if _is_constant(lhs):
            form = norms.match(right, _constant_number(lhs, ev, "bound"))
            if form is not None:
                return form, True
        return self.linear_or_general(rhs - lhs, ev, ptext), False

    def linear_or_general(self, p: ca.SX, ev: "_VectorEvaluator", ptext: str) -> stl.PredicateForm:
        """``P = p(x) >= 0`` as Linear (``b - sum_j a_j . x_j``) if its Jacobian is constant, else General."""
        scope = self.scope
        involved = [a for a in ev.referenced if ca.depends_on(p, scope.symbols[a])]
        if not involved:
            raise ev.fail("involves no agent state; a predicate must depend on x[...]")
        stacked = ca.vertcat(*[scope.symbols[a] for a in involved])
        jac = ca.jacobian(p, stacked)
        if not ca.depends_on(jac, stacked):
            grad = ca.evalf(jac).full().ravel()
            b = float(ca.evalf(ca.substitute(p, stacked, ca.DM.zeros(stacked.shape[0]))))
            coefs = []
            k = 0
            for a in involved:
                n = scope.symbols[a].shape[0]
                coefs.append((a, tuple(float(-g) + 0.0 for g in grad[k : k + n])))
                k += n
            values = [b] + [v for _, c in coefs for v in c]
            if not all(math.isfinite(v) for v in values):
                raise ev.fail("coefficients are not finite numbers")
            return stl.Linear(tuple(coefs), b)
        name = f"task_{_c_name(scope.owner)}_predicate{scope.count}"
        fn = ca.Function(name, [scope.symbols[a] for a in involved], [p])
        return stl.General(tuple(involved), fn, ptext, lipschitz=scope.lipschitz)


class _NormPattern:
    """Recognises the ball and relative-position predicates: ``norm(d)``, ``norm(d)^2`` or ``dot(d, d)`` bounded by
    a constant, with d = +-x[i] (-+ x[j]) + constant (:class:`~stlgen.stl.Ball`, :class:`~stlgen.stl.Relative`)."""

    def __init__(self, scope: _TaskScope, ev: "_VectorEvaluator"):
        self.agents = scope.agents
        self.ev = ev

    def match(self, node, bound: float) -> stl.PredicateForm | None:
        """Ball / Relative if ``node`` is norm(d), norm(d)^2 or dot(d, d) with d = +-x[i] (-+ x[j]) + constant."""
        ev = self.ev
        node = _strip_pos(node)
        squared = False  # set with arg below; unused when arg stays None
        arg = None
        if _is_call(node, "norm", 1):
            squared, arg = False, node.children[1].children[0]
        elif isinstance(node, Tree) and node.data == "pow" and _is_call(_strip_pos(node.children[0]), "norm", 1):
            exponent = ev.eval(node.children[1])
            if not _is_constant(exponent) or exponent.shape != (1, 1):
                return None
            e = float(ca.evalf(exponent))
            if e not in (1.0, 2.0):
                return None
            squared, arg = e == 2.0, _strip_pos(node.children[0]).children[1].children[0]
        elif _is_call(node, "dot", 2):
            first, second = node.children[1].children
            d1, d2 = self.difference(first), self.difference(second)
            if d1 is None or d2 is None or d1[0] != d2[0] or not _same_vector(d1[1], d2[1]):
                return None
            return self._form_of_difference(d1, bound, True)
        if arg is None:
            return None
        d = self.difference(arg)
        if d is None:
            return None
        return self._form_of_difference(d, bound, squared)

    def difference(self, node):
        """``node`` as (((sign, agent), ...), constant vector) if it is a signed sum of whole states and constants."""
        ev = self.ev
        terms: list[tuple[int, str]] = []
        constants: list[ca.SX] = []

        def walk(n, sign: int) -> bool:
            if n.data == "add":
                return walk(n.children[0], sign) and walk(n.children[1], sign)
            if n.data == "sub":
                return walk(n.children[0], sign) and walk(n.children[1], -sign)
            if n.data == "neg":
                return walk(n.children[0], -sign)
            if n.data == "pos":
                return walk(n.children[0], sign)
            agent = ev.agent_reference(n)
            if agent is not None:
                terms.append((sign, agent))
                return True
            value = ev.eval(n)
            if not _is_constant(value):
                return False
            constants.append(sign * value)
            return True

        if not walk(node, 1):
            return None
        single = len(terms) == 1
        pair = len(terms) == 2 and terms[0][0] == -terms[1][0] and terms[0][1] != terms[1][1]
        if not (single or pair):
            return None
        total = None
        for c in constants:
            total = c if total is None else total + c
        return tuple(terms), total

    def _form_of_difference(self, d, bound: float, squared: bool) -> stl.PredicateForm:
        ev = self.ev
        terms, constant = d
        sign, agent = terms[0]
        n = self.agents[agent].n
        if constant is None:
            vector = (0.0,) * n
        else:
            # sign * (x_i [- x_j]) + constant  has the norm of  x_i [- x_j] + sign * constant
            vector = tuple(-sign * v + 0.0 for v in _constant_vector(constant, ev, "centre"))
        if len(vector) != n:
            raise ev.fail(f"the constant vector has {len(vector)} components, x[{agent}] has {n}")
        if len(terms) == 1:
            return stl.Ball(agent, vector, bound, squared)
        other = terms[1][1]
        if self.agents[other].n != n:  # pragma: no cover - the evaluation already failed on the subtraction
            raise ev.fail(f"x[{agent}] has dimension {n}, x[{other}] has {self.agents[other].n}")
        return stl.Relative(agent, other, vector, bound, squared)


def _c_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_") or "agent"


def _strip_pos(node):
    while isinstance(node, Tree) and node.data == "pos":
        node = node.children[0]
    return node


def _is_call(node, name: str, arity: int) -> bool:
    return (
        isinstance(node, Tree)
        and node.data == "call"
        and str(node.children[0]) == name
        and len(node.children[1].children) == arity
    )


def _is_constant(value: ca.SX) -> bool:
    return not ca.symvar(value)


def _constant_vector(value: ca.SX, ev: "_VectorEvaluator", what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in ca.evalf(value).full().ravel())
    if not all(math.isfinite(v) for v in out):
        raise ev.fail(f"the {what} is not a finite number")
    return out


def _constant_number(value: ca.SX, ev: "_VectorEvaluator", what: str) -> float:
    return _constant_vector(value, ev, what)[0]


def _same_vector(a: ca.SX | None, b: ca.SX | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if a.shape != b.shape:
        return False
    return bool((ca.evalf(a) == ca.evalf(b)).full().all())


class _VectorEvaluator:
    """Evaluates the expressions of one predicate to CasADi column vectors (a scalar is 1 x 1)."""

    def __init__(self, scope: _TaskScope, ptext: str):
        self.b = scope
        self.ptext = ptext
        self.referenced: list[str] = []

    def fail(self, message: str) -> SpecError:
        return SpecError(f"{self.b.what}: predicate {_short(self.ptext)!r}: {message}")

    def src(self, node) -> str:
        return " ".join(_source(self.b.text, node).split())

    def agent_reference(self, node) -> str | None:
        """The agent id of ``x[ID]``, or None if ``node`` is not of that shape."""
        if not (isinstance(node, Tree) and node.data == "index"):
            return None
        base, idx = node.children
        if not (isinstance(base, Tree) and base.data == "name" and str(base.children[0]) == "x"):
            return None
        if not (isinstance(idx, Tree) and idx.data in ("number", "name", "string")):
            raise self.fail(f"{self.src(node)!r}: x[...] takes an agent id (an integer or a name), not an expression")
        raw = str(idx.children[0])
        if idx.data == "string":
            raw = raw[1:-1]
        agent = raw
        if idx.data == "number" and raw not in self.b.agents:
            if not re.fullmatch(r"\d+", raw):
                raise self.fail(f"{self.src(node)!r}: agent id {raw!r} is not an integer")
            agent = str(int(raw))
        if agent not in self.b.agents:
            known = ", ".join(self.b.agents) or "none"
            raise self.fail(f"unknown agent {agent!r} in {self.src(node)!r}; agents: {known}")
        if agent not in self.referenced:
            self.referenced.append(agent)
        return agent

    def eval(self, node) -> ca.SX:
        kind = node.data
        ch = node.children
        if kind == "number":
            return ca.SX(_number_token(ch[0], self.b.what))
        if kind == "name":
            name = str(ch[0])
            if name in CONSTANTS:
                return ca.SX(CONSTANTS[name])
            if name == "x":
                raise self.fail("x must be indexed by an agent id: x[1], x[1][0] or x[1].name")
            raise self.fail(
                f"unknown name {name!r}; a formula may use x[ID], x[ID][k], x[ID].name, numbers, vectors [a, b],"
                f" the constant pi and the functions {', '.join(VECTOR_FUNCTIONS + tuple(SCALAR_FUNCTIONS))}"
            )
        if kind == "string":
            raise self.fail(f"{self.src(node)!r}: a quoted text is allowed only as an agent id in x[...]")
        if kind == "index":
            agent = self.agent_reference(node)
            if agent is not None:
                return self.b.state(agent)
            base = self.eval(ch[0])
            k = self.integer(ch[1], base.shape[0], node)
            return base[k]
        if kind == "component":
            agent = self.agent_reference(ch[0])
            if agent is None:
                raise self.fail(f"{self.src(node)!r}: .name picks a named component of an agent state x[ID]")
            names = self.b.agents[agent].state_names
            name = str(ch[1])
            if name not in names:
                raise self.fail(f"agent {agent} has no state component {name!r}; its components are {', '.join(names)}")
            return self.b.state(agent)[names.index(name)]
        if kind == "vector":
            items = [self.eval(a) for a in ch[0].children]
            for item, a in zip(items, ch[0].children, strict=True):
                if item.shape != (1, 1):
                    raise self.fail(f"vector entry {self.src(a)!r} is not a scalar")
            return ca.vertcat(*items)
        if kind in ("add", "sub"):
            a, b = self.eval(ch[0]), self.eval(ch[1])
            if a.shape != b.shape:
                raise self.fail(
                    f"{self.src(ch[0])!r} has {a.shape[0]} components, {self.src(ch[1])!r} has {b.shape[0]}"
                )
            return a + b if kind == "add" else a - b
        if kind in ("mul", "div"):
            a, b = self.eval(ch[0]), self.eval(ch[1])
            if kind == "div" and b.shape != (1, 1):
                raise self.fail(f"{self.src(node)!r}: can only divide by a scalar")
            if a.shape != (1, 1) and b.shape != (1, 1):
                raise self.fail(f"{self.src(node)!r}: a product of two vectors; use dot(a, b)")
            return a * b if kind == "mul" else a / b
        if kind == "pow":
            a, b = self.eval(ch[0]), self.eval(ch[1])
            if a.shape != (1, 1) or b.shape != (1, 1):
                raise self.fail(f"{self.src(node)!r}: ^ applies to scalars; write norm(v)^2 or dot(v, v) for vectors")
            return a**b
        if kind == "neg":
            return -self.eval(ch[0])
        if kind == "pos":
            return self.eval(ch[0])
        if kind == "call":
            return _vector_call(self, node)
        raise self.fail(f"{self.src(node)!r} is not an expression")  # pragma: no cover

    def integer(self, node, size: int, whole) -> int:
        value = self.eval(node)
        if not _is_constant(value) or value.shape != (1, 1):
            raise self.fail(f"{self.src(whole)!r}: the component index must be a constant integer")
        k = float(ca.evalf(value))
        if not (math.isfinite(k) and k == int(k)):
            raise self.fail(f"{self.src(whole)!r}: component index {k:g} is not an integer")
        if not 0 <= k < size:
            raise self.fail(f"{self.src(whole)!r}: component index {int(k)} is out of range (0..{size - 1}, 0-based)")
        return int(k)


def _vector_call(ev: _VectorEvaluator, node) -> ca.SX:
    """A function call in a predicate: norm and dot of vectors, or a scalar function (applied entrywise)."""
    name = str(node.children[0])
    arg_nodes = node.children[1].children
    args = [ev.eval(a) for a in arg_nodes]
    if name == "norm":
        if len(args) != 1:
            raise ev.fail(f"norm takes 1 argument, got {len(args)}")
        return stl.guarded_norm(args[0])
    if name == "dot":
        if len(args) != 2:
            raise ev.fail(f"dot takes 2 arguments, got {len(args)}")
        if args[0].shape != args[1].shape:
            raise ev.fail(
                f"dot of {ev.src(arg_nodes[0])!r} ({args[0].shape[0]} components) and"
                f" {ev.src(arg_nodes[1])!r} ({args[1].shape[0]} components)"
            )
        return ca.dot(args[0], args[1])
    if name not in SCALAR_FUNCTIONS:
        raise ev.fail(
            f"unknown function {name!r}; functions: {', '.join(VECTOR_FUNCTIONS + tuple(SCALAR_FUNCTIONS))}"
        )
    arity, fn = SCALAR_FUNCTIONS[name]
    if len(args) != arity:
        raise ev.fail(f"{name} takes {arity} argument{'s' if arity > 1 else ''}, got {len(args)}")
    if arity == 2 and args[0].shape != args[1].shape and (1, 1) not in (args[0].shape, args[1].shape):
        raise ev.fail(f"{ev.src(node)!r}: arguments of different sizes")
    return fn(*args)

