"""Every numeric tolerance in tests/ has a reason written next to it (issue 20: tolerances with a reason).

A tolerance is either *derived* (from an error bound: unit roundoff times an operation count, an integrator's
order, a solver's stated tolerance, a grid spacing times a Lipschitz constant) or *generous* (chosen far from
both the rounding noise and the error it guards against, with a comment saying what it guards against). A figure
measured on one machine plus a margin is neither.

What counts as a tolerance site (found with the ``ast`` module, so strings and comments never count):

- a keyword argument ``rel``, ``abs``, ``rtol``, ``atol``, ``rel_tol``, ``abs_tol``, ``tol`` or ``xtol`` of any call
  (``pytest.approx``, ``np.allclose``, ``np.testing.assert_allclose``, ``math.isclose``, a solver) whose value is an
  arithmetic expression with a non-zero float literal of magnitude below 1 (``rel_tol=0`` is exact equality);
- a comparison ``<``, ``<=``, ``>``, ``>=`` with an operand of that kind: any such number inside an ``assert``, and
  outside an assert only numbers of magnitude at most 1e-3 (there a larger number is a probability or a time,
  ``rng.random() < 0.7``, not a tolerance);
- a module-level constant holding a float (``RTOL = 1e-10``, ``PARITY_FACTOR = 16.0``) that such a comparison or
  keyword uses: the constant's definition is the site, not each use.

The library defaults of ``pytest.approx(x)`` (rel 1e-6) and of numpy's ``allclose`` (rtol 1e-5, atol 1e-8) name
no number in the tests and are not sites.

A site has a reason when a comment on the lines of its statement (an ``if`` or ``for``: its header), or in the
block of comment lines directly above that statement, contains one of the words of ``VOCABULARY``: "derived" or
"generous" (the two kinds), "ulp" or "roundoff" (a bound stated in units of rounding), or "not a tolerance" (a
comparison the scan takes for one that is a definition or a threshold of the scenario, e.g. a period that must lie
above a bound).
"""
from __future__ import annotations

import ast
import io
import operator
import re
import tokenize
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
VOCABULARY = ("derived", "generous", "ulp", "roundoff", "not a tolerance")
REASON = re.compile(r"\b(" + "|".join(VOCABULARY) + r")", re.IGNORECASE)
KEYWORDS = {"rel", "abs", "rtol", "atol", "rel_tol", "abs_tol", "tol", "xtol"}
COMPARE = (ast.Lt, ast.LtE, ast.Gt, ast.GtE)


def _value(node: ast.AST) -> float | int | None:
    """The value of an expression of number literals and + - * / ** (``2**-53``), None for anything else."""
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _value(node.operand)
        return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
    ops = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.Pow: operator.pow}
    if isinstance(node, ast.BinOp) and type(node.op) in ops:
        a, b = _value(node.left), _value(node.right)
        try:
            return None if a is None or b is None else ops[type(node.op)](a, b)
        except (ArithmeticError, ValueError):
            return None
    return None


def _floats(node: ast.AST) -> list[float] | None:
    """The non-integer numbers of magnitude in (0, 1) in an arithmetic expression: its float literals and the values
    of its literal-only parts (``1.0 + 1e-9`` gives 1e-9, ``0.05 * 2**-23`` both 0.05 and 6e-9); None when the
    expression holds no literal at all (a name, a call)."""
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return [node.value] if type(node.value) is float and 0 < abs(node.value) < 1 else []
    if isinstance(node, ast.UnaryOp):
        return _floats(node.operand)
    if isinstance(node, ast.BinOp):
        a, b = _floats(node.left), _floats(node.right)
        if a is None and b is None:
            return None
        v = _value(node)
        return (a or []) + (b or []) + ([v] if type(v) is float and 0 < abs(v) < 1 else [])
    return None


def _float_constant(st: ast.stmt) -> bool:
    """``NAME = 1e-10``, ``NAME = 16.0`` or ``NAME = 64 * 2**-53``: a module-level name bound to a float."""
    return (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)
            and (type(_value(st.value)) is float or bool(_floats(st.value))))


def tolerance_sites(source: str, small: float = 1e-3) -> dict[int, tuple[ast.stmt, str, ast.AST]]:
    """line -> (its statement, a short description, the node) for every tolerance site of ``source``."""
    tree = ast.parse(source)
    parent = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    constants = {st.targets[0].id: st for st in tree.body if _float_constant(st)}
    asserted = {id(n) for a in ast.walk(tree) if isinstance(a, ast.Assert) for n in ast.walk(a)}
    found: dict[int, tuple[ast.AST, str]] = {}

    def statement(node: ast.AST) -> ast.stmt:
        while not isinstance(node, ast.stmt):
            node = parent[node]
        return node

    def add(node: ast.AST, what: str, small_only: bool) -> None:
        for n in ast.walk(node):
            if isinstance(n, ast.Name) and n.id in constants:
                d = constants[n.id]
                found.setdefault(d.lineno, (d, f"{n.id} = {ast.unparse(d.value)}"))
        values = _floats(node)
        if values and (not small_only or min(abs(v) for v in values) <= small):
            found.setdefault(node.lineno, (node, what + ast.unparse(node)))

    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            for kw in node.keywords:
                if kw.arg in KEYWORDS:
                    add(kw.value, f"{kw.arg}=", small_only=False)
        elif isinstance(node, ast.Compare) and any(isinstance(op, COMPARE) for op in node.ops):
            for side in (node.left, *node.comparators):
                add(side, "compared with ", small_only=id(node) not in asserted)
    return {line: (node if isinstance(node, ast.stmt) else statement(node), what, node)
            for line, (node, what) in found.items()}


def unreasoned(source: str) -> list[tuple[int, str]]:
    """(line, description) of the tolerance sites of ``source`` without a reason."""
    comments: dict[int, str] = {}
    code_lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = comments.get(tok.start[0], "") + tok.string
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER):
            code_lines.update(range(tok.start[0], tok.end[0] + 1))
    bad = []
    for line, (stmt, what, node) in sorted(tolerance_sites(source).items()):
        compound = isinstance(stmt, (ast.If, ast.For, ast.While, ast.With, ast.FunctionDef, ast.Try))
        last = max(node.end_lineno, stmt.lineno) if compound else stmt.end_lineno
        lines = list(range(stmt.lineno, last + 1))
        above = stmt.lineno - 1
        while above in comments and above not in code_lines:
            lines.append(above)
            above -= 1
        if not any(REASON.search(comments.get(k, "")) for k in lines):
            bad.append((line, what))
    return bad


def test_every_tolerance_in_the_tests_has_a_reason():
    missing = [f"{path.relative_to(TESTS.parent)}:{line}: {what}"
               for path in sorted(TESTS.rglob("*.py")) for line, what in unreasoned(path.read_text(encoding="utf-8"))]
    words = "/".join(VOCABULARY)
    assert not missing, f"tolerances without a reason ({words} in a comment):\n" + "\n".join(missing)


def test_a_bare_tolerance_is_caught():
    bare = ("import numpy as np\nimport pytest\n\nTOL = 1e-9\nULPS = 64 * 2**-53\n\n\ndef test_x(a, b):\n"
            "    assert abs(a - b) < 1e-12\n    assert a == pytest.approx(b, rel=2e-6)\n"
            "    np.testing.assert_allclose(a, b,\n                               atol=3e-9)\n    assert a <= TOL\n"
            "    if a - b > 1e-9:\n        pass\n    assert a < ULPS and b < 2**-40\n")
    assert [line for line, _ in unreasoned(bare)] == [4, 5, 9, 10, 12, 14, 16]


def test_a_reasoned_tolerance_passes():
    reasoned = ("import pytest\n\nTOL = 1e-9  # generous: the error is 1e-3 when the law is wrong\n\n\n"
                "def test_x(a, b):\n    assert abs(a - b) < 4 * 2**-53  # derived: two roundings of a sum\n"
                "    # derived: ten operations, each at most 1 ulp\n    # (second comment line)\n"
                "    assert a == pytest.approx(b, rel=2e-15)\n    assert a <= TOL\n"
                "    assert a == pytest.approx(b, rel=1e-12,\n"
                "                              abs=1e-12)  # roundoff only\n"
                "    if rng.random() < 0.7:  # a probability, not a tolerance\n        pass\n")
    assert unreasoned(reasoned) == []
