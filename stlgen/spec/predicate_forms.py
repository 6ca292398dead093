"""Predicates recognised by form: a ball, a relative ball (formation), a half-space (affine) or a general predicate
with a Lipschitz bound for the tightening (Example 1 of the paper and its variants).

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

import math

import casadi as ca
from lark import Tree

from stlgen import stl
from stlgen.names import symbol_fragment
from stlgen.spec.text import _source
from stlgen.spec.vectors import (
    _constant_number,
    _constant_vector,
    _is_call,
    _is_constant,
    _same_vector,
    _strip_pos,
    _TaskScope,
    _VectorEvaluator,
)


class _PredicateReader:
    """The form of one predicate ``lhs OP rhs`` (Section 2.1): a norm pattern (:class:`_NormPattern`), else
    :class:`~stlgen.stl.syntax.Linear` if affine in the states, else :class:`~stlgen.stl.syntax.General`."""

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
        name = f"task_{symbol_fragment(scope.owner)}_predicate{scope.count}"
        fn = ca.Function(name, [scope.symbols[a] for a in involved], [p])
        return stl.General(tuple(involved), fn, ptext, lipschitz=scope.lipschitz)


class _NormPattern:
    """Recognises the ball and relative-position predicates: ``norm(d)``, ``norm(d)^2`` or ``dot(d, d)`` bounded by
    a constant, with d = +-x[i] (-+ x[j]) + constant (:class:`~stlgen.stl.syntax.Ball`,
    :class:`~stlgen.stl.syntax.Relative`)."""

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
