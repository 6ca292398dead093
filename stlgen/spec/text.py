"""The strings inside a spec, parsed: one lark grammar (``stlgen/spec/grammar.lark``, LALR(1)) for arithmetic
expressions (dynamics, disturbances: :mod:`stlgen.spec.expressions`) and STL tasks (:mod:`stlgen.spec.formulas`);
nothing is ever ``eval``-ed. This module holds the parser, the depth guard and the syntax-error messages, which name
the operator outside the paper's fragment (Section 2.1) when that is the real cause.
"""
from __future__ import annotations

import functools
import importlib.resources
import math
import re
import sys

from lark import Lark, Token, Tree
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from stlgen.errors import SpecError
from stlgen.limits import MAX_TEXT_CHARS, check_text
from stlgen.names import shortened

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
    grammar = importlib.resources.files("stlgen.spec").joinpath("grammar.lark").read_text(encoding="utf-8")
    return Lark(grammar, parser="lalr", start=["expression_text", "formula_text"], propagate_positions=True)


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
            f"{what}: {shortened(text, 120)!r}: {inside.group(2)}[...] after {inside.group(1)!r} "
            f"(column {inside.start(2) + 1})"
            f" is not in {_FRAGMENT}: a temporal operator may only stand at the front of the task, as G[a,b] psi,"
            " F[a,b] psi or F[a,b] G[c,d] psi"
        )
    where = f" at column {column}" if isinstance(column, int) and column > 0 else ""
    msg = f"{what}: cannot parse {shortened(text, 120)!r}: unexpected {found}{where}"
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
                f"{what}: {shortened(text, 120)!r}: {operator} is not in {_FRAGMENT}; a task is G[a,b] psi, "
                "F[a,b] psi or"
                " F[a,b] G[c,d] psi, psi a conjunction of predicates and negated predicates"
            ) from None
        raise _syntax_error(text, err, what, start) from None
    except LarkError as err:  # pragma: no cover - defensive: any other lark failure is still a spec error
        raise SpecError(f"{what}: cannot parse {shortened(text, 120)!r}: {err}") from None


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
