"""Vector expressions inside a task: x[i], constant vectors, norms and dot products, evaluated to CasADi SX with the
symbols of the agents the task names."""
from __future__ import annotations

import math
import re
from typing import Mapping

import casadi as ca
from lark import Tree

from stlgen import stl
from stlgen.errors import SpecError
from stlgen.names import shortened, symbol_fragment
from stlgen.problem.agent import Agent
from stlgen.spec.expressions import CONSTANTS, SCALAR_FUNCTIONS, VECTOR_FUNCTIONS
from stlgen.spec.text import _number_token, _source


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
            self.symbols[agent] = ca.SX.sym(f"x_{symbol_fragment(agent)}", self.agents[agent].n)
        return self.symbols[agent]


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
        return SpecError(f"{self.b.what}: predicate {shortened(self.ptext, 120)!r}: {message}")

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
        """One node of the vector grammar to a CasADi column vector: one reader per lark rule (:attr:`RULES`)."""
        reader = self.RULES.get(node.data)
        if reader is None:
            raise self.fail(f"{self.src(node)!r} is not an expression")  # pragma: no cover
        return reader(self, node)

    def _number(self, node) -> ca.SX:
        return ca.SX(_number_token(node.children[0], self.b.what))

    def _name(self, node) -> ca.SX:
        name = str(node.children[0])
        if name in CONSTANTS:
            return ca.SX(CONSTANTS[name])
        if name == "x":
            raise self.fail("x must be indexed by an agent id: x[1], x[1][0] or x[1].name")
        raise self.fail(
            f"unknown name {name!r}; a formula may use x[ID], x[ID][k], x[ID].name, numbers, vectors [a, b],"
            f" the constant pi and the functions {', '.join(VECTOR_FUNCTIONS + tuple(SCALAR_FUNCTIONS))}"
        )

    def _string(self, node) -> ca.SX:
        raise self.fail(f"{self.src(node)!r}: a quoted text is allowed only as an agent id in x[...]")

    def _index(self, node) -> ca.SX:
        ch = node.children
        agent = self.agent_reference(node)
        if agent is not None:
            return self.b.state(agent)
        base = self.eval(ch[0])
        k = self.integer(ch[1], base.shape[0], node)
        return base[k]

    def _component(self, node) -> ca.SX:
        ch = node.children
        agent = self.agent_reference(ch[0])
        if agent is None:
            raise self.fail(f"{self.src(node)!r}: .name picks a named component of an agent state x[ID]")
        names = self.b.agents[agent].state_names
        name = str(ch[1])
        if name not in names:
            raise self.fail(f"agent {agent} has no state component {name!r}; its components are {', '.join(names)}")
        return self.b.state(agent)[names.index(name)]

    def _vector(self, node) -> ca.SX:
        ch = node.children
        items = [self.eval(a) for a in ch[0].children]
        for item, a in zip(items, ch[0].children, strict=True):
            if item.shape != (1, 1):
                raise self.fail(f"vector entry {self.src(a)!r} is not a scalar")
        return ca.vertcat(*items)

    def _sum(self, node) -> ca.SX:
        ch = node.children
        a, b = self.eval(ch[0]), self.eval(ch[1])
        if a.shape != b.shape:
            raise self.fail(
                f"{self.src(ch[0])!r} has {a.shape[0]} components, {self.src(ch[1])!r} has {b.shape[0]}"
            )
        return a + b if node.data == "add" else a - b

    def _product(self, node) -> ca.SX:
        ch = node.children
        a, b = self.eval(ch[0]), self.eval(ch[1])
        if node.data == "div" and b.shape != (1, 1):
            raise self.fail(f"{self.src(node)!r}: can only divide by a scalar")
        if a.shape != (1, 1) and b.shape != (1, 1):
            raise self.fail(f"{self.src(node)!r}: a product of two vectors; use dot(a, b)")
        return a * b if node.data == "mul" else a / b

    def _power(self, node) -> ca.SX:
        ch = node.children
        a, b = self.eval(ch[0]), self.eval(ch[1])
        if a.shape != (1, 1) or b.shape != (1, 1):
            raise self.fail(f"{self.src(node)!r}: ^ applies to scalars; write norm(v)^2 or dot(v, v) for vectors")
        return a**b

    def _negation(self, node) -> ca.SX:
        return -self.eval(node.children[0])

    def _unary_plus(self, node) -> ca.SX:
        return self.eval(node.children[0])

    def _call(self, node) -> ca.SX:
        return _vector_call(self, node)

    #: the reader of each node of the vector grammar, keyed by the lark rule name
    RULES = {
        "number": _number, "name": _name, "string": _string, "index": _index, "component": _component,
        "vector": _vector, "add": _sum, "sub": _sum, "mul": _product, "div": _product, "pow": _power,
        "neg": _negation, "pos": _unary_plus, "call": _call,
    }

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
