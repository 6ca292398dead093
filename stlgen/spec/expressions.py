"""Expressions: the dynamics f, g and disturbance strings of a spec, parsed by the lark grammar (never eval-ed) into
CasADi SX over the model's state symbols; the scalar and vector function tables."""
from __future__ import annotations

import math
from typing import Callable, Mapping

import casadi as ca
from lark import Token

from stlgen.errors import SpecError
from stlgen.names import shortened
from stlgen.spec.text import _guard_depth, _number_token, _parse, _source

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
        return SpecError(f"{self.what} {shortened(self.text, 120)!r}: {message}")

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
