"""Formulas: a task string becomes G[a,b] psi, F[a,b] psi or F[a,b] G[c,d] psi (Section 2 of the paper), psi a
conjunction of predicates and negated predicates; anything outside that fragment is a SpecError naming it."""
from __future__ import annotations

from typing import Mapping

from lark import Token, Tree

from stlgen import stl
from stlgen.errors import SpecError
from stlgen.names import shortened
from stlgen.problem.agent import Agent
from stlgen.spec.predicate_forms import _PredicateReader
from stlgen.spec.text import _FRAGMENT, _TEMPORAL_RULES, _guard_depth, _number_token, _parse, _source
from stlgen.spec.vectors import _TaskScope


# ----------------------------------------------------------------------------------------------------------
# STL formulas
# ----------------------------------------------------------------------------------------------------------
@_guard_depth
def parse_formula(
    text: str, agents: Mapping[str, Agent], owner: str, lipschitz: float | None = None
) -> stl.Formula:
    """The STL task ``text`` of agent ``owner`` as a formula of the paper's fragment.

    ``agents`` maps agent id -> :class:`~stlgen.problem.problem.Agent` (for state sizes and component names);
    ``lipschitz``
    is attached to every :class:`~stlgen.stl.syntax.General` predicate (Assumption 5). Raises :class:`SpecError` for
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
        raise SpecError(f"{what} {shortened(text, 120)!r}: expected one predicate, found {len(literals)}")
    return literals[0]


def _temporal_name(node: Tree) -> str:
    return "G" if node.data == "always" else "F"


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
                f"{shortened(self.text, 120)!r} has no temporal operator in front; a task is G[a,b] psi, F[a,b] psi or"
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
                    f"negation of the conjunction {shortened(_source(self.text, node), 120)!r} is not in "
                    f"{_FRAGMENT}: only a"
                    " predicate may be negated"
                )
            for child in node.children:
                self._collect(child, False, out, outer)
        elif kind == "negation":
            self._collect(node.children[0], not negated, out, outer)
        elif kind == "top":  # the literal true (eq. (definition of non temporal formula)): robustness +inf
            if negated:
                raise self.fail(f"negation of true in {shortened(self.text, 120)!r}: only a predicate may be negated "
                                f"({_FRAGMENT})")
            out.append(stl.TRUE)
        elif kind == "disjunction":
            raise self.fail(f"disjunction (in {shortened(_source(self.text, node), 120)!r}) is not in {_FRAGMENT}")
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
                f"{shortened(_source(self.text, node), 120)!r} is not a predicate; write a comparison such as"
                " norm(x[1] - [0, 2]) <= 7"
            )
