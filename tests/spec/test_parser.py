"""Guards the string parsers: expressions evaluate to the right numbers, every predicate gets the right form with
the right numbers, and everything outside the paper's fragment is a SpecError."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from stlgen import stl
from stlgen.errors import SpecError
from stlgen.problem.agent import make_agent
from stlgen.spec.expressions import parse_expression
from stlgen.spec.formulas import parse_formula, parse_predicate


def _agent(aid, n=2, names=None):
    x = ca.SX.sym("x", n)
    return make_agent(aid, [x[k] for k in range(n)], ca.SX.eye(n), x, [0.0] * n, names or [f"q{k}" for k in range(n)])


@pytest.fixture(scope="module")
def agents():
    out = {str(i): _agent(i, 2, ["p1", "p2"]) for i in range(1, 6)}
    out["leader"] = _agent("leader", 2, ["px", "py"])
    out["7"] = _agent(7, 3)
    out["s"] = _agent("s", 1)
    return out


def form(text, agents, owner="1", **kw):
    lit = parse_predicate(text, agents, owner, **kw)
    if isinstance(lit, stl.Negation):
        return "not", lit.predicate.form
    return "is", lit.form


def value(literal, states):
    """P (or -P) of a literal at numeric states {agent: list}."""
    sym = {a: ca.SX.sym(f"s{a}", len(v)) for a, v in states.items()}
    expr = stl.literal_expression(literal, sym)
    fn = ca.Function("f", list(sym.values()), [expr])
    return float(fn(*[ca.DM(v) for v in states.values()]))


# ----------------------------------------------------------------------------------------------------------
# expressions
# ----------------------------------------------------------------------------------------------------------
def _eval(text, **values):
    syms = {k: ca.SX.sym(k) for k in values}
    expr = parse_expression(text, syms)
    fn = ca.Function("e", list(syms.values()), [expr])
    return float(fn(*values.values())) if syms else float(ca.evalf(expr))


@pytest.mark.parametrize(
    "text, expected",
    [
        ("p1 + 2*p2 + 0.6*atan(p1) + 0.3*tanh(0.8*p2)",
         0.7 + 2 * -1.3 + 0.6 * np.arctan(0.7) + 0.3 * np.tanh(0.8 * -1.3)),
        (
            "3*p1 + 4*p2 + 0.5*sin(0.7*p1 + 0.2*p2) + 0.4*atan(0.5*p2)",
            3 * 0.7 + 4 * -1.3 + 0.5 * np.sin(0.7 * 0.7 + 0.2 * -1.3) + 0.4 * np.arctan(0.5 * -1.3),
        ),
        ("-sin(0.5*p2)", -np.sin(0.5 * -1.3)),
        ("2^3^2", 2.0**9),  # right-associative
        ("2**3**2", 2.0**9),
        ("-p1^2", -(0.7**2)),  # power binds tighter than unary minus
        ("p1^-2", 0.7**-2),
        ("1e-3*p1 + .5 - 2.5E+1", 1e-3 * 0.7 + 0.5 - 25.0),
        ("(p1 - p2) / (p1 + p2) * 2", (0.7 + 1.3) / (0.7 - 1.3) * 2),
        ("atan2(p2, p1) + min(p1, p2) + max(p1, p2)", np.arctan2(-1.3, 0.7) + -1.3 + 0.7),
        ("exp(p1) + log(p1) + sqrt(p1) + abs(p2)", np.exp(0.7) + np.log(0.7) + np.sqrt(0.7) + 1.3),
        ("cos(pi) + tan(p1) + sinh(p2) + cosh(p2)", -1.0 + np.tan(0.7) + np.sinh(-1.3) + np.cosh(-1.3)),
        ("asin(p1) + acos(p1)", np.pi / 2),
        ("- - p1 + +p2", 0.7 - 1.3),
    ],
)
def test_expression_values(text, expected):
    # generous: CasADi (glibc) against numpy: a few libm calls and roundings of values <= 25, a few ulp; a misparse is
    # off at order 1
    assert _eval(text, p1=0.7, p2=-1.3) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_expression_of_numbers_only():
    assert _eval("2*pi") == pytest.approx(2 * math.pi)
    assert _eval("7") == 7.0


def test_expression_time_symbol():
    t = ca.SX.sym("t")
    expr = parse_expression("0.1*sin(t)", {"t": t})
    assert float(ca.Function("w", [t], [expr])(1.2)) == pytest.approx(0.1 * math.sin(1.2))


@pytest.mark.parametrize(
    "text, needle",
    [
        ("p1 + q", "'q'"),
        ("t*p1", "'t'"),
        ("sin(p1, p2)", "sin takes 1 argument"),
        ("atan2(p1)", "atan2 takes 2 arguments"),
        ("foo(p1)", "'foo'"),
        ("norm(p1)", "'norm'"),
        ("p1[0]", "only in STL formulas"),
        ("[p1, p2]", "only in STL formulas"),
        ("p1 +", "cannot parse"),
        ("p1 ** * 2", "cannot parse"),
        ("", "empty"),
        ("1e400*p1", "too large"),
        ("sin", "is a function"),
        ("p1 <= 2", "cannot parse"),
    ],
)
def test_expression_errors(text, needle):
    x = ca.SX.sym("x", 2)
    with pytest.raises(SpecError) as err:
        parse_expression(text, {"p1": x[0], "p2": x[1]})
    assert needle in str(err.value)


def test_unknown_name_lists_allowed_names():
    x = ca.SX.sym("x", 2)
    with pytest.raises(SpecError, match=r"unknown name 'q'.*allowed names: p1, p2, pi"):
        parse_expression("q", {"p1": x[0], "p2": x[1]})


def test_keywords_are_names_in_expressions():
    # F, G, and, not are keywords only where a formula could use them
    syms = {k: ca.SX.sym(k) for k in ("F", "G", "android")}
    expr = parse_expression("F + 2*G - android", syms)
    assert float(ca.Function("e", list(syms.values()), [expr])(1, 2, 3)) == 2.0


# ----------------------------------------------------------------------------------------------------------
# predicate forms
# ----------------------------------------------------------------------------------------------------------
def test_ball_not_squared(agents):
    assert form("norm(x[1] - [0, 2]) <= 7", agents) == ("is", stl.Ball("1", (0.0, 2.0), 7.0, False))


def test_ball_squared_power_and_star_star(agents):
    expected = ("is", stl.Ball("3", (-1.175, -1.618), 7.0, True))
    assert form("norm(x[3] - [-1.175, -1.618])^2 <= 7", agents, "3") == expected
    assert form("norm(x[3] - [-1.175, -1.618])**2 < 7", agents, "3") == expected


def test_ball_as_dot_product(agents):
    assert form("dot(x[1] - [1, -2], x[1] - [1, -2]) <= 4", agents) == ("is", stl.Ball("1", (1.0, -2.0), 4.0, True))


def test_ball_dot_of_different_vectors_is_not_a_ball(agents):
    kind, f = form("dot(x[1] - [1, 2], x[1] - [1, 3]) <= 4", agents)
    assert isinstance(f, stl.General)


def test_ball_centred_at_origin(agents):
    assert form("norm(x[1]) <= 3", agents) == ("is", stl.Ball("1", (0.0, 0.0), 3.0, False))


def test_ball_flipped_comparison_and_reversed_difference(agents):
    # 7 >= norm([1,2] - x) is norm(x - [1,2]) <= 7
    assert form("7 >= norm([1, 2] - x[1])", agents) == ("is", stl.Ball("1", (1.0, 2.0), 7.0, False))
    assert form("3 > norm(-x[1] + [1, 2])^2", agents) == ("is", stl.Ball("1", (1.0, 2.0), 3.0, True))


def test_ball_centre_is_any_constant_expression(agents):
    kind, f = form("norm(x[1] - 2*[1, pi] + [0.5, 0]) <= 2^2", agents)
    assert kind == "is" and isinstance(f, stl.Ball)
    assert f.center == pytest.approx((1.5, 2 * math.pi))
    assert f.bound == 4.0 and not f.squared


def test_ball_with_named_and_quoted_agent(agents):
    assert form("norm(x[leader] - [1, 1]) <= 2", agents, "leader") == ("is", stl.Ball("leader", (1.0, 1.0), 2.0, False))
    assert form("norm(x['leader'] - [1, 1]) <= 2", agents, "leader")[1].agent == "leader"


def test_norm_lower_bound_is_negated_ball(agents):
    # norm(...) >= c  <=>  not (norm(...) < c): robustness norm - c
    assert form("norm(x[1] - [0, 2]) >= 1.5", agents) == ("not", stl.Ball("1", (0.0, 2.0), 1.5, False))
    assert form("2 <= norm(x[1] - x[2])^2", agents) == ("not", stl.Relative("1", "2", (0.0, 0.0), 2.0, True))


def test_negated_predicates(agents):
    assert form("!(norm(x[1]) <= 1)", agents) == ("not", stl.Ball("1", (0.0, 0.0), 1.0, False))
    assert form("not norm(x[1]) <= 1", agents) == ("not", stl.Ball("1", (0.0, 0.0), 1.0, False))
    assert form("~(norm(x[1]) >= 1)", agents) == ("is", stl.Ball("1", (0.0, 0.0), 1.0, False))  # double negation
    assert form("!!(norm(x[1]) <= 1)", agents) == ("is", stl.Ball("1", (0.0, 0.0), 1.0, False))


def test_relative_forms(agents):
    assert form("norm(x[1] - x[2])^2 <= 26.75", agents) == ("is", stl.Relative("1", "2", (0.0, 0.0), 26.75, True))
    assert form("norm(x[1] - x[3]) <= 5", agents) == ("is", stl.Relative("1", "3", (0.0, 0.0), 5.0, False))
    # x1 - x2 - V: offset V;  x1 - x2 + V: offset -V
    assert form("norm(x[1] - x[2] - [1, 2])^2 <= 4", agents)[1].offset == (1.0, 2.0)
    assert form("norm(x[1] - x[2] + [1, 2])^2 <= 4", agents)[1].offset == (-1.0, -2.0)
    # written order decides which agent is `agent`; a leading minus flips the difference
    assert form("norm(x[2] - x[1]) <= 1", agents) == ("is", stl.Relative("2", "1", (0.0, 0.0), 1.0, False))
    assert form("norm(-x[1] + x[2] + [1, 0]) <= 1", agents) == ("is", stl.Relative("1", "2", (1.0, 0.0), 1.0, False))
    assert form("dot(x[1] - x[2], x[1] - x[2]) <= 9", agents) == ("is", stl.Relative("1", "2", (0.0, 0.0), 9.0, True))


def test_relative_values_match_the_text(agents):
    lit = parse_predicate("norm(x[1] - x[2] + [1, 2])^2 <= 4", agents, "1")
    # x1 = (1, 1), x2 = (0, 3): x1 - x2 + [1,2] = (2, 0) -> 4 - 4 = 0
    assert value(lit, {"1": [1.0, 1.0], "2": [0.0, 3.0]}) == pytest.approx(0.0)
    assert value(lit, {"1": [0.0, 0.0], "2": [0.0, 0.0]}) == pytest.approx(4 - 5)


def test_linear_forms(agents):
    kind, f = form("2*x[1][0] - x[2].p2 + 3 >= 1", agents)
    # 1 <= 2 x1_0 - x2_1 + 3   ->   -2 x1_0 + x2_1 <= 2
    assert kind == "is" and f == stl.Linear((("1", (-2.0, 0.0)), ("2", (0.0, 1.0))), 2.0)
    assert form("x[1].p1 <= 4", agents) == ("is", stl.Linear((("1", (1.0, 0.0)),), 4.0))
    assert form("dot([1, 2], x[1]) < 3", agents) == ("is", stl.Linear((("1", (1.0, 2.0)),), 3.0))
    assert form("x[1][1] >= x[2][0] + 1", agents) == ("is", stl.Linear((("1", (0.0, -1.0)), ("2", (1.0, 0.0))), -1.0))
    kind, f = form("!(x[s] <= 0.5)", agents, "s")
    assert kind == "not" and f == stl.Linear((("s", (1.0,)),), 0.5)


def test_linear_value_matches_the_text(agents):
    lit = parse_predicate("3*x[1][0] - x[1][1]/2 + x[2][1] <= 5 - x[2][0]", agents, "1")
    x1, x2 = [0.4, -1.0], [2.0, 0.3]
    assert value(lit, {"1": x1, "2": x2}) == pytest.approx((5 - x2[0]) - (3 * x1[0] - x1[1] / 2 + x2[1]))


def test_general_form(agents):
    lit = parse_predicate("sin(x[1][0]) * x[2][1] + norm(x[1])^2 <= 1", agents, "1", lipschitz=4.0)
    f = lit.form
    assert isinstance(f, stl.General)
    assert f.agents == ("1", "2") and f.lipschitz == 4.0
    assert "sin(x[1][0])" in f.text
    x1, x2 = np.array([0.3, -0.8]), np.array([1.5, 2.0])
    expected = 1 - (np.sin(x1[0]) * x2[1] + x1 @ x1)
    # generous: the guarded norm is at most 1e-9 above the exact one (stlgen.stl.robustness.NORM_GUARD; squared: 1e-18
    # here), plus roundoff
    assert float(f.function(x1, x2)) == pytest.approx(expected, abs=1e-8)


def test_general_flipped_orientation(agents):
    # a >= b  gives  P = a - b
    f = parse_predicate("x[1][0]^2 >= x[1][1]", agents, "1").form
    assert isinstance(f, stl.General)
    assert float(f.function(np.array([3.0, 2.0]))) == pytest.approx(9.0 - 2.0)


def test_scaled_norm_is_general(agents):
    f = parse_predicate("2*norm(x[1] - [1, 0]) <= 3", agents, "1").form
    assert isinstance(f, stl.General)
    # derived: 2 * the guarded norm, at most 2e-9 above the exact (NORM_GUARD; at ||v|| = 5 only 1e-19), plus roundoff:
    # 1e-8 is generous
    assert float(f.function(np.array([4.0, 4.0]))) == pytest.approx(3 - 2 * 5.0, abs=1e-8)


def test_three_dimensional_agent(agents):
    assert form("norm(x[7] - [1, 2, 3])^2 <= 2", agents, "7") == ("is", stl.Ball("7", (1.0, 2.0, 3.0), 2.0, True))
    assert form("x[7].q2 <= 1", agents, "7") == ("is", stl.Linear((("7", (0.0, 0.0, 1.0)),), 1.0))


# ----------------------------------------------------------------------------------------------------------
# temporal structure
# ----------------------------------------------------------------------------------------------------------
def test_paper_task_phi_1(agents):
    f = parse_formula(
        "G[1,2]( norm(x[1] - [0, 2]) <= 7 & norm(x[1] - x[2])^2 <= 26.75 & norm(x[1] - x[3])^2 <= 70.05 )",
        agents,
        "1",
    )
    assert isinstance(f, stl.Always) and (f.a, f.b) == (1.0, 2.0)
    assert [stl.form_of(lit) for lit in f.body.literals] == [
        stl.Ball("1", (0.0, 2.0), 7.0, False),
        stl.Relative("1", "2", (0.0, 0.0), 26.75, True),
        stl.Relative("1", "3", (0.0, 0.0), 70.05, True),
    ]


def test_temporal_operators_and_synonyms(agents):
    f = parse_formula("F[0.5, 3] norm(x[1]) <= 1", agents, "1")
    assert isinstance(f, stl.Eventually) and (f.a, f.b) == (0.5, 3.0)
    g = parse_formula("always [0,1] norm(x[1]) <= 1", agents, "1")
    assert isinstance(g, stl.Always)
    h = parse_formula("eventually[1,2] G[0, 4](norm(x[1]) <= 1)", agents, "1")
    assert isinstance(h, stl.EventuallyAlways) and (h.a, h.b, h.c, h.d) == (1.0, 2.0, 0.0, 4.0)
    k = parse_formula("F[1,2] (G[0,4] (norm(x[1]) <= 1 and x[1][0] <= 0))", agents, "1")
    assert isinstance(k, stl.EventuallyAlways) and len(k.body.literals) == 2


def test_temporal_scope_runs_over_the_whole_conjunction(agents):
    f = parse_formula("G[0,1] norm(x[1]) <= 1 & x[1][0] <= 0 && x[1][1] >= -1", agents, "1")
    assert len(f.body.literals) == 3


def test_nested_conjunctions_flatten(agents):
    f = parse_formula("G[0,1] ((norm(x[1]) <= 1 & (x[1][0] <= 0)) & ((x[1][1] <= 2 & x[2][0] <= 1)))", agents, "1")
    assert len(f.body.literals) == 4
    assert all(isinstance(lit, stl.Predicate) for lit in f.body.literals)


def test_negated_literals_in_conjunction(agents):
    f = parse_formula("G[0,1] !(norm(x[1]) <= 1) & x[1][0] <= 0", agents, "1")
    assert isinstance(f.body.literals[0], stl.Negation) and isinstance(f.body.literals[1], stl.Predicate)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("G[0,1] !(norm(x[1]) <= 1 & x[1][0] <= 0)", "negation of the conjunction"),
        ("G[0,1] not (x[1][0] <= 0 and x[1][1] <= 0)", "negation of the conjunction"),
        ("G[0,1] norm(x[1]) <= 1 | x[1][0] <= 0", "disjunction"),
        ("G[0,1] norm(x[1]) <= 1 or x[1][0] <= 0", "disjunction"),
        ("G[0,1] G[1,2] norm(x[1]) <= 1", "directly inside G"),
        ("F[0,1] F[1,2] norm(x[1]) <= 1", "directly inside F"),
        ("G[0,1] F[1,2] norm(x[1]) <= 1", "directly inside G"),
        ("F[0,1] G[1,2] F[0,1] norm(x[1]) <= 1", "inside F[0,1] G[1,2]"),
        ("G[0,1] x[1][0] <= 0 & (F[0,1] x[1][1] <= 0)", "inside G[0,1]"),
        ("G[0,1] x[1][0] <= 0 & F[0,1] x[1][1] <= 0", "temporal operator may only stand at the front"),
        ("G[0,1] !(F[0,1] x[1][1] <= 0)", "temporal operator"),
        ("norm(x[1]) <= 1", "no temporal operator"),
        ("G[0,1] (x[1][0] <= 0) | F[0,1] x[1][0] <= 1", "temporal operator may only stand at the front"),
    ],
)
def test_fragment_violations(agents, text, needle):
    with pytest.raises(SpecError) as err:
        parse_formula(text, agents, "1")
    msg = str(err.value)
    assert needle in msg
    if needle not in ("no temporal operator",):
        assert "fragment" in msg


@pytest.mark.parametrize(
    "text, needle",
    [
        ("G[2,1] norm(x[1]) <= 1", "a > b"),
        ("F[0,1] G[3,2] norm(x[1]) <= 1", "a > b"),
        ("G[-1,1] norm(x[1]) <= 1", "starts before 0"),
        ("G[0,1] norm(x[9]) <= 1", "unknown agent '9'"),
        ("G[0,1] norm(x[ghost] - x[1]) <= 1", "unknown agent 'ghost'"),
        ("G[0,1] norm(x[1] - [0, 2, 3]) <= 1", "has 3"),
        ("G[0,1] norm(x[1] - x[7]) <= 1", "has 3"),
        ("G[0,1] x[1][2] <= 1", "out of range"),
        ("G[0,1] x[1][0.5] <= 1", "not an integer"),
        ("G[0,1] x[1][x[1][0]] <= 1", "constant integer"),
        ("G[0,1] x[1].zz <= 1", "no state component 'zz'"),
        ("G[0,1] x[1] <= 1", "compares scalars"),
        ("G[0,1] 1 <= 2", "involves no agent state"),
        ("G[0,1] x[1][0] - x[1][0] <= 2", "involves no agent state"),
        ("G[0,1] y <= 2", "unknown name 'y'"),
        ("G[0,1] x <= 2", "must be indexed"),
        ("G[0,1] x[1+1][0] <= 2", "agent id"),
        ("G[0,1] x[1] * x[2] <= 2", "use dot"),
        ("G[0,1] x[1]^2 <= 2", "^ applies to scalars"),
        ("G[0,1] norm(x[1], x[2]) <= 2", "norm takes 1 argument"),
        ("G[0,1] foo(x[1][0]) <= 2", "unknown function 'foo'"),
        ("G[0,1] [x[1], 1][0] <= 2", "not a scalar"),
        ("G[0,1] norm(x[1]) <= 1e999", "too large"),
        ("G[0,1] norm(x[1]) <= ", "cannot parse"),
        ("G[0 1] norm(x[1]) <= 1", "cannot parse"),
        ("G[0,1] norm(x[1]) <= 1 <= 2", "cannot parse"),
        ("", "empty"),
    ],
)
def test_formula_errors(agents, text, needle):
    with pytest.raises(SpecError) as err:
        parse_formula(text, agents, "1")
    assert needle in str(err.value)
    assert "agent 1" in str(err.value)


def test_errors_name_the_predicate(agents):
    with pytest.raises(SpecError) as err:
        parse_formula("G[0,1] norm(x[1]) <= 1 & norm(x[1] - x[42])^2 <= 3", agents, "1")
    assert "norm(x[1] - x[42])^2 <= 3" in str(err.value)


def test_deeply_nested_text(agents):
    """Up to the documented limits (stlgen.limits: 1000 levels of parentheses, 20,000 characters) text parses;
    beyond them it is a LimitError before lark sees it."""
    from stlgen.errors import LimitError
    from stlgen.limits import MAX_NESTING, MAX_TEXT_CHARS

    deep = MAX_NESTING - 1  # x[1] is one more level
    f = parse_formula("G[0,1] " + "(" * deep + "x[1][0] <= 1" + ")" * deep, agents, "1")
    assert f.body.literals[0].form == stl.Linear((("1", (1.0, 0.0)),), 1.0)
    with pytest.raises(LimitError, match=f"nested {MAX_NESTING + 1} deep"):
        parse_formula("G[0,1] " + "(" * MAX_NESTING + "x[1][0] <= 1" + ")" * MAX_NESTING, agents, "1")
    with pytest.raises(LimitError, match="characters, more than the limit"):
        parse_formula("G[0,1] " + "-" * MAX_TEXT_CHARS + "x[1][0] <= 1", agents, "1")
    assert float(ca.evalf(parse_expression("-" * 19_001 + "2", {}))) == -2.0  # a long flat chain is not "deep"


def test_not_a_string(agents):
    with pytest.raises(SpecError, match="expected a string"):
        parse_formula(42, agents, "1")  # type: ignore[arg-type]  # the wrong type is the test


@pytest.mark.parametrize(
    "text, operator",
    [
        ("G[0,1] (norm(x[1]) <= 1 U[0,1] x[1][0] <= 0)", "until"),
        ("norm(x[1]) <= 1 U x[1][0] <= 0", "until"),
        ("G[0,1] x[1][0] <= 1 until[0,2] x[1][1] <= 0", "until"),
        ("G[0,1] (x[1][0] <= 1 R[0,2] x[1][1] <= 0)", "release"),
        ("G[0,1] x[1][0] <= 1 S[0,2] x[1][1] <= 0", "since"),
        ("G[0,1] x[1][0] <= 1 -> x[1][1] <= 0", "implication"),
        ("G[0,1] (x[1][0] <= 1 => x[1][1] <= 0)", "implication"),
        ("G[0,1] x[1][0] <= 1 implies x[1][1] <= 0", "implication"),
        ("G[0,1] (x[1][0] <= 1 <-> x[1][1] <= 0)", "equivalence"),
        ("X[0,1] x[1][0] <= 1", "next"),
        ("G[0,1] next x[1][0] <= 1", "next"),
        ("H[0,1] x[1][0] <= 1", "historically"),
        ("G[0,1] once[0,1] x[1][0] <= 1", "once"),
        ("U[1,2](norm(x[1]) <= 3)", "until (a binary operator, here in front)"),
        ("X (norm(x[1]) <= 3)", "next"),
        ("H[0,1](norm(x[1]) <= 3)", "historically"),
    ],
)
def test_operators_outside_the_fragment_are_named(agents, text, operator):
    with pytest.raises(SpecError) as err:
        parse_formula(text, agents, "1")
    msg = str(err.value)
    assert f"{operator} is not in the supported fragment (G, F, F\u2218G over conjunctions)" in msg
    assert "expected" not in msg and "cannot parse" not in msg  # no token list


@pytest.mark.parametrize(
    "text, needle",
    [
        ("G[0,1] x[1][0] <= 0 & F[0,1] x[1][1] <= 0", "F[...] after '&' (column 23) is not in the supported fragment"),
        ("G[0,1] F[1,2] x[1][0] <= 1", "G\u2218F (F[...] directly inside G[0,1]) is not in the supported fragment"),
        ("G[0,1] x[1][0] <= 1 | x[1][1] <= 0", "disjunction (in 'x[1][0] <= 1 | x[1][1] <= 0') is not in the"),
    ],
)
def test_nesting_and_disjunction_name_the_fragment(agents, text, needle):
    with pytest.raises(SpecError) as err:
        parse_formula(text, agents, "1")
    assert needle in str(err.value) and "expected" not in str(err.value)


def test_plain_syntax_errors_keep_the_token_list(agents):
    with pytest.raises(SpecError, match=r"cannot parse .* unexpected end of text .* \(expected .*a number"):
        parse_formula("G[0,1] x[1][0] <=", agents, "1")
