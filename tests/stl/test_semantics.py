"""Semantics: the smooth conjunction, predicates on samples, and the exact robust semantics of Section 2.1.

The exact robustness is checked against an independent monitor, RTAMT 0.4.10 (discrete time, offline).

How RTAMT is driven (``rtamt.StlDiscreteTimeSpecification()``, see ``rtamt/semantics/discrete_time_interpreter.py``
and ``rtamt/semantics/stl/discrete_time/offline/ast_visitor.py`` in the installed package):

* it works on sample *indices*: the operator bounds are divided by the sampling period (default 1 s, unit ``s``)
  and must be integer multiples of it, and the ``time`` column is only echoed back. So we hand it
  ``time = 0, 1, 2, ...`` and the windows in samples (``always[3:7]``), while stlgen gets the physical times
  ``k * dt`` and the windows ``k * dt`` (rounded to decimals, so that ``0.1 * 3 != 0.3`` exercises the
  window tolerance);
* one ``float`` variable per conjunct, whose samples are ``predicate_values`` of the conjunct's predicate;
  the conjunct is ``(p0 >= 0)`` (robustness ``p0 - 0``) or ``not(p0 >= 0)`` for a negated predicate, the
  conjunction is ``and`` (min);
* ``spec.evaluate(dataset)`` returns ``[[time, rho], ...]``; ``rho`` at ``time = 0`` is rho^phi(x, 0);
* RTAMT pads windows that run past the end of the data with +-inf instead of failing, so every compared
  trajectory covers the formula's window (and stlgen's own error on short trajectories is tested apart).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import rtamt
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from stlgen import stl
from stlgen.stl.semantics import (
    ConjunctEvaluation,
    TaskEvaluation,
    evaluate,
    literal_values,
    predicate_values,
    robustness,
    signal,
    smooth_min,
    smooth_signal,
)

# ----------------------------------------------------------------------------------------------------------
# smooth_min
# ----------------------------------------------------------------------------------------------------------
etas = st.floats(min_value=0.1, max_value=100.0)
big_arrays = hnp.arrays(
    np.float64,
    st.integers(1, 8),
    elements=st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False),
)


@settings(max_examples=60, deadline=None)
@given(value=st.floats(min_value=-1e4, max_value=1e4), p=st.integers(1, 10), eta=etas)
def test_smooth_min_of_equal_values_is_min_minus_log_p_over_eta(value, p, eta):
    got = smooth_min(np.full(p, value), eta)
    # derived: p terms exp(0) = 1 sum exactly, so the result is value - ln(p)/eta up to a few roundings (1e-12 relative
    # is ~4500 u; abs for results near 0)
    assert got == pytest.approx(value - math.log(p) / eta, rel=1e-12, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(values=big_arrays, eta=etas)
def test_smooth_min_is_a_finite_lower_bound_within_log_p_over_eta(values, eta):
    got = smooth_min(values, eta)
    assert np.isfinite(got)
    m = values.min()
    assert got <= m + 1e-12 * max(1.0, abs(m))  # generous roundoff allowance: m - ln(sum)/eta with sum >= 1 is <= m
    assert got >= m - math.log(values.size) / eta - 1e-9 * max(1.0, abs(m))  # generous roundoff allowance


def test_smooth_min_large_arguments_do_not_overflow():
    # naive exp(-eta v) overflows for v = -1e4 and underflows to log(0) for v = +1e4
    with np.errstate(all="raise"):
        # derived: the other term underflows to 0 (or vanishes beside 1), so these are m, or m - ln(2)/eta to a rounding
        # or two; abs 1e-12 is below ulp(1e4) = 1.8e-12, it asks for the exact double
        assert smooth_min(np.array([-1e4, 1e4]), 2.0) == pytest.approx(-1e4, abs=1e-12)
        assert smooth_min(np.array([1e4, 1e4 + 1.0]), 50.0) == pytest.approx(1e4, abs=1e-12)  # derived: as above
        # derived: as above
        assert smooth_min(np.array([-86.0, -86.0]), 2.0) == pytest.approx(-86.0 - math.log(2) / 2, abs=1e-12)
        assert smooth_min(np.array([-1e4, -1e4, -1e4]), 100.0) == pytest.approx(-1e4 - math.log(3) / 100)


def test_smooth_min_matches_the_formula_where_the_naive_one_is_safe():
    rng = np.random.default_rng(1)
    for _ in range(50):
        v = rng.uniform(-5, 5, size=rng.integers(1, 6))
        eta = rng.uniform(0.2, 5)
        naive = -np.log(np.sum(np.exp(-eta * v))) / eta
        # derived: both are log-sum-exp of <= 5 terms with |eta v| <= 25; the sum's relative rounding (<= 5 u) gives <=
        # 5 u / eta = 2.8e-15 absolute, plus exp's and log's ulp; 1e-12 leaves a factor > 100
        assert smooth_min(v, eta) == pytest.approx(naive, rel=1e-12, abs=1e-12)


def test_smooth_min_tends_to_min_as_eta_grows():
    v = np.array([0.3, -0.2, 1.0, -0.19])
    gaps = [v.min() - smooth_min(v, eta) for eta in (1.0, 10.0, 1e3, 1e6)]
    assert all(g >= 0 for g in gaps)
    assert gaps == sorted(gaps, reverse=True)
    assert gaps[0] > 0.5  # derived: ln(sum exp(-(v - min))) = ln 2.90 = 1.06 at eta = 1
    assert gaps[-1] < 1e-6  # derived: at eta = 1e6 the gap is ln(1 + e^-1e4 + ...)/1e6, 0 up to roundoff


def test_smooth_min_of_one_value_and_along_an_axis():
    assert smooth_min(np.array([3.7]), 5.0) == 3.7
    assert smooth_min(-2.5, 5.0) == -2.5
    rng = np.random.default_rng(2)
    m = rng.normal(size=(3, 40))
    along0 = smooth_min(m, 4.0, axis=0)
    along1 = smooth_min(m, 4.0, axis=1)
    assert along0.shape == (40,) and along1.shape == (3,)
    # generous: the same formula, a vectorised reduction against a 1-d one (another summation order, a few ulp of values
    # of order 1)
    np.testing.assert_allclose(along0, [smooth_min(m[:, k], 4.0) for k in range(40)], rtol=1e-13)
    # generous: as the line above
    np.testing.assert_allclose(along1, [smooth_min(m[i], 4.0) for i in range(3)], rtol=1e-13)
    with pytest.raises(ValueError):
        smooth_min(m, 0.0)


# ----------------------------------------------------------------------------------------------------------
# predicates on samples
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture
def random_states():
    rng = np.random.default_rng(7)
    T = 50
    return {a: rng.normal(scale=2.0, size=(T, 2)) for a in ("1", "2", "3")}


def test_ball_predicate_values(random_states):
    x = random_states["1"]
    c = np.array([0.5, -1.0])
    p = stl.ball("1", c, 2.0)
    # derived: einsum and numpy's norm square and sum the same two components (<= 2 roundings apart, the same sqrt), so
    # P differs by <= 2 u ||x - c||; rtol 1e-14 holds while |P| >= ||x - c|| / 45, true of these seeded samples (a wrong
    # form is off at order 1)
    np.testing.assert_allclose(predicate_values(p.form, random_states), 2.0 - np.linalg.norm(x - c, axis=1), rtol=1e-14)
    q = stl.ball("1", c, 4.0, squared=True)
    np.testing.assert_allclose(
        # derived: as above, for the squared norm (rtol 1e-13 holds while |P| >= ||x - c||^2 / 450)
        predicate_values(q.form, random_states), 4.0 - np.linalg.norm(x - c, axis=1) ** 2, rtol=1e-13
    )


def test_norm_is_exact_without_guard():
    # at the centre the exact norm is 0: P = bound exactly (the guarded symbolic norm would give bound - 1e-9)
    states = {"1": np.array([[1.0, 2.0], [1.0, 2.0 + 1e-12]])}
    values = predicate_values(stl.ball("1", [1.0, 2.0], 0.5).form, states)
    assert values[0] == 0.5
    # derived: 2 + 1e-12 is stored within 2.2e-16, 0.5 - norm adds 5.6e-17: < 3e-16 < 1e-15
    assert values[1] == pytest.approx(0.5 - 1e-12, abs=1e-15)


def test_relative_predicate_values(random_states):
    x, y = random_states["2"], random_states["3"]
    d = np.array([1.0, 0.25])
    p = stl.near("2", "3", 3.0, squared=False, offset=d)
    np.testing.assert_allclose(
        # derived: as in test_ball_predicate_values (<= 2 u ||x - y - d|| apart; holds for these seeded samples)
        predicate_values(p.form, random_states), 3.0 - np.linalg.norm(x - y - d, axis=1), rtol=1e-14
    )
    q = stl.near("2", "3", 3.0, squared=True, dimension=2)
    np.testing.assert_allclose(
        # derived: as in test_ball_predicate_values, squared norm
        predicate_values(q.form, random_states), 3.0 - np.sum((x - y) ** 2, axis=1), rtol=1e-13
    )


def test_linear_predicate_values(random_states):
    x, y = random_states["1"], random_states["3"]
    p = stl.linear({"1": [1.0, -2.0], "3": [0.5, 0.0]}, 1.5)
    expected = 1.5 - (x[:, 0] - 2.0 * x[:, 1] + 0.5 * y[:, 0])
    # derived: @ and the written sum: <= 3 roundings of terms of order 10 (~7e-15), rtol + atol 1e-13 covers it
    np.testing.assert_allclose(predicate_values(p.form, random_states), expected, rtol=1e-13, atol=1e-13)


def test_general_predicate_values(random_states):
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y", 2)
    f = ca.Function("P", [x, y], [ca.sin(x[0]) * y[1] - 0.1 * ca.sumsqr(x - y)])
    p = stl.Predicate(stl.General(("1", "2"), f, "sin(x1_0) x2_1 - 0.1 |x1 - x2|^2 >= 0"))
    a, b = random_states["1"], random_states["2"]
    expected = np.sin(a[:, 0]) * b[:, 1] - 0.1 * np.sum((a - b) ** 2, axis=1)
    # generous: CasADi's sin (glibc) against numpy's (a few ulp) and a few roundings of order-10 values, ~1e-14 at most
    np.testing.assert_allclose(predicate_values(p.form, random_states), expected, rtol=1e-13, atol=1e-14)


def test_literal_values_negation_and_signals(random_states):
    p1 = stl.ball("1", [0.0, 0.0], 2.0)
    p2 = stl.linear({"2": [1.0, 1.0]}, 0.0)
    P1, P2 = predicate_values(p1.form, random_states), predicate_values(p2.form, random_states)
    np.testing.assert_array_equal(literal_values(p1, random_states), P1)
    np.testing.assert_array_equal(literal_values(stl.negate(p2), random_states), -P2)
    body = stl.Conjunction((p1, stl.negate(p2)))
    exact = signal(body, random_states)
    np.testing.assert_array_equal(exact, np.minimum(P1, -P2))
    smooth = smooth_signal(body, random_states, 3.0)
    assert np.all(smooth <= exact)
    assert np.all(smooth >= exact - math.log(2) / 3.0 - 1e-12)  # generous roundoff allowance
    assert np.any(smooth < exact - 1e-3)  # generous: the gap reaches ln(2)/3 = 0.23 where the conjuncts meet


def test_dimension_mismatch_and_missing_agent_are_errors(random_states):
    with pytest.raises(ValueError, match="dimension"):
        predicate_values(stl.ball("1", [0.0, 0.0, 0.0], 1.0).form, random_states)
    with pytest.raises(ValueError, match="agent '9'"):
        predicate_values(stl.ball("9", [0.0, 0.0], 1.0).form, random_states)


# ----------------------------------------------------------------------------------------------------------
# exact robustness against RTAMT
# ----------------------------------------------------------------------------------------------------------
AGENTS = ("1", "2", "3")


def _random_literal(rng):
    kind = rng.integers(0, 4)
    a, b = rng.choice(AGENTS, size=2, replace=False)
    if kind == 0:
        pred = stl.ball(a, rng.uniform(-2, 2, 2), rng.uniform(0.5, 3.0), squared=bool(rng.integers(0, 2)))
    elif kind == 1:
        pred = stl.near(a, b, rng.uniform(0.5, 4.0), squared=bool(rng.integers(0, 2)), offset=rng.uniform(-1, 1, 2))
    elif kind == 2:
        pred = stl.linear({a: rng.uniform(-1, 1, 2)}, rng.uniform(-1, 1))
    else:
        pred = stl.linear({a: rng.uniform(-1, 1, 2), b: rng.uniform(-1, 1, 2)}, rng.uniform(-1, 1))
    return stl.negate(pred) if rng.uniform() < 0.35 else pred


def _random_case(rng, operator):
    """(formula, times, states, rtamt operator text with windows in samples, number of samples)."""
    dt = float(rng.choice([1.0, 0.1, 0.05, 0.01]))
    literals = [_random_literal(rng) for _ in range(rng.integers(1, 4))]
    ka = int(rng.integers(0, 12))
    kb = ka + int(rng.integers(0, 15))

    def sec(k):  # decimal window bounds; the sample times k * dt are not all exact
        return round(k * dt, 10)

    if operator == "G":
        formula, text, end = stl.always(sec(ka), sec(kb), *literals), f"always[{ka}:{kb}]", kb
    elif operator == "F":
        formula, text, end = stl.eventually(sec(ka), sec(kb), *literals), f"eventually[{ka}:{kb}]", kb
    else:
        kc = int(rng.integers(0, 8))
        kd = kc + int(rng.integers(0, 10))
        formula = stl.eventually_always(sec(ka), sec(kb), sec(kc), sec(kd), *literals)
        text, end = f"eventually[{ka}:{kb}](always[{kc}:{kd}]", kb + kd
    T = end + 1 + int(rng.integers(0, 6))
    times = np.arange(T) * dt
    states = {a: rng.normal(scale=0.4, size=(T, 2)).cumsum(axis=0) + rng.uniform(-1, 1, 2) for a in AGENTS}
    return formula, times, states, text, T


def _rtamt_robustness(formula, operator_text, states, T):
    spec = rtamt.StlDiscreteTimeSpecification()
    data = {"time": list(range(T))}
    terms = []
    for i, lit in enumerate(formula.body.literals):
        name = f"p{i}"
        spec.declare_var(name, "float")
        pred = lit.predicate if isinstance(lit, stl.Negation) else lit
        data[name] = [float(v) for v in predicate_values(pred.form, states)]
        terms.append(f"not({name} >= 0)" if isinstance(lit, stl.Negation) else f"({name} >= 0)")
    spec.declare_var("out", "float")
    body = " and ".join(terms)
    closing = ")" * (operator_text.count("(") + 1)
    spec.spec = f"out = {operator_text}({body}{closing}"
    spec.parse()
    out = spec.evaluate(data)
    assert out[0][0] == 0
    return out[0][1]


@pytest.mark.parametrize("operator", ["G", "F", "FG"])
def test_robustness_agrees_with_rtamt(operator):
    rng = np.random.default_rng({"G": 11, "F": 12, "FG": 13}[operator])
    negated = 0
    for case in range(50):
        formula, times, states, text, T = _random_case(rng, operator)
        negated += any(isinstance(lit, stl.Negation) for lit in formula.body.literals)
        expected = _rtamt_robustness(formula, text, states, T)
        got = robustness(formula, times, states)
        assert math.isfinite(expected)
        # generous: rtamt's min/max over the same samples of predicate values computed by its own arithmetic (a few ulp
        # of values of order 10); a wrong window or operator is off by far more
        assert got == pytest.approx(expected, abs=1e-9), f"case {case}: {formula.text}, dt = {times[1] - times[0]}"
        assert evaluate(formula, times, states).robustness == got
    assert negated >= 10  # the negated predicates were exercised


def test_window_tolerance_includes_a_sample_off_by_rounding():
    # times[3] = 3 * 0.1 = 0.30000000000000004 > 0.3: it still belongs to G[0, 0.3]
    times = np.arange(6) * 0.1
    assert times[3] > 0.3  # derived: exact, not a tolerance (above)
    x = np.zeros((6, 1))
    x[3, 0] = 5.0  # P = 1 - x: only sample 3 violates
    phi = stl.always(0.0, 0.3, stl.linear({"1": [1.0]}, 1.0))
    assert robustness(phi, times, {"1": x}) == -4.0
    # ... but a sample a micro-second beyond the end of the window does not
    late = np.array([0.0, 0.1, 0.2, 0.3 + 1e-6, 0.4])
    assert robustness(phi, late, {"1": np.array([0.0, 0.0, 0.0, 5.0, 0.0])}) == 1.0


def _brute_force(formula, times, rho):
    """Literal reading of Section 2.1 on samples, loops and exact comparisons (windows away from samples)."""

    def inside(lo, hi):
        return [k for k in range(len(times)) if lo <= times[k] <= hi]

    if isinstance(formula, stl.Always):
        return min(rho[k] for k in inside(formula.a, formula.b))
    if isinstance(formula, stl.Eventually):
        return max(rho[k] for k in inside(formula.a, formula.b))
    return max(
        min(rho[k] for k in inside(times[j] + formula.c, times[j] + formula.d)) for j in inside(formula.a, formula.b)
    )


def test_robustness_on_non_uniform_samples_matches_the_definition():
    rng = np.random.default_rng(21)
    for case in range(60):
        T = 120
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.15, T - 1))])
        rho = rng.normal(size=T)
        states = {"1": rho[:, None]}
        lit = stl.linear({"1": [-1.0]}, 0.0)  # P = x
        a = rng.uniform(0.0, 3.0)
        b = a + rng.uniform(0.2, 3.0)
        kind = case % 3
        if kind == 0:
            phi = stl.always(a, b, lit)
        elif kind == 1:
            phi = stl.eventually(a, b, lit)
        else:
            c = rng.uniform(0.0, 2.0)
            phi = stl.eventually_always(a, b, c, c + rng.uniform(0.2, 2.0), lit)
        assert robustness(phi, times, states) == _brute_force(phi, times, rho), phi.text


@pytest.mark.parametrize(
    "phi",
    [
        stl.always(2.0, 10.5, stl.ball("1", [0.0, 0.0], 1.0)),
        stl.eventually(0.0, 11.0, stl.ball("1", [0.0, 0.0], 1.0)),
        # the outer window [0, 4] is covered, the inner one of its last point [4 + 3, 4 + 7] is not
        stl.eventually_always(0.0, 4.0, 3.0, 7.0, stl.ball("1", [0.0, 0.0], 1.0)),
    ],
    ids=["G", "F", "FG"],
)
def test_trajectory_too_short_is_an_error_naming_formula_and_window(phi):
    times = np.arange(11) * 1.0  # last sample t = 10
    states = {"1": np.zeros((11, 2))}
    lo, hi = stl.window(phi)
    with pytest.raises(ValueError) as err:
        robustness(phi, times, states)
    assert phi.text in str(err.value)
    assert f"[{lo:g}, {hi:g}]" in str(err.value)
    if isinstance(phi, stl.Always):
        with pytest.raises(ValueError):
            evaluate(phi, times, states)
    else:  # F, F G: a covered witness (rho = 1 > 0 at every sample) decides it, and the verdict says so
        ev = evaluate(phi, times, states)
        assert ev.satisfied and ev.robustness == 1.0 and "witness" in ev.note
        with pytest.raises(ValueError):  # no positive witness: undecided, still an error
            evaluate(phi, times, {"1": np.full((11, 2), 5.0)})
    # one more sample covers the window (the closed window end belongs to the trajectory)
    longer = np.arange(math.ceil(hi) + 1) * 1.0
    assert math.isfinite(robustness(phi, longer, {"1": np.zeros((longer.size, 2))}))


def test_point_window_between_samples_and_bad_times_are_errors():
    states = {"1": np.zeros((5, 1))}
    lit = stl.linear({"1": [1.0]}, 1.0)
    with pytest.raises(ValueError, match="no sample"):
        robustness(stl.always(0.55, 0.55, lit), np.arange(5) * 1.0 / 4, states)
    with pytest.raises(ValueError, match="increasing"):
        robustness(stl.always(0.0, 1.0, lit), np.array([0.0, 0.5, 0.5, 1.0, 1.5]), states)
    with pytest.raises(ValueError, match="samples"):
        robustness(stl.always(0.0, 1.0, lit), np.arange(4) * 0.5, states)


# ----------------------------------------------------------------------------------------------------------
# evaluate(): decisive time and per-conjunct minima on a hand-made trajectory
# ----------------------------------------------------------------------------------------------------------
# agent 1 moves along x at unit speed, x(t) = (t, 0), t = 0, 1, ..., 10; the conjuncts are
#   ball:   P = 2 - |t - 4.4|     (values on [1, 7]: -1.4, -0.4, 0.6, 1.6, 1.4, 0.4, -0.6)
#   linear: P = 8 - t             (values on [1, 7]:  7, ..., 1)
# so rho^psi(t) = min of the two = the ball's value on [1, 7].
HAND_TIMES = np.arange(11) * 1.0
HAND_STATES = {"1": np.column_stack([HAND_TIMES, np.zeros(11)])}
BALL = stl.ball("1", [4.4, 0.0], 2.0)
LINE = stl.linear({"1": [1.0, 0.0]}, 8.0)


def test_evaluate_always():
    ev = evaluate(stl.always(1.0, 7.0, BALL, LINE), HAND_TIMES, HAND_STATES)
    assert isinstance(ev, TaskEvaluation)
    assert ev.robustness == pytest.approx(-1.4)
    assert ev.t_min == 1.0
    assert ev.window == (1.0, 7.0)
    assert ev.satisfied is False
    assert ev.conjuncts[0].predicate == BALL.text
    assert ev.conjuncts[0].min_robustness == pytest.approx(-1.4) and ev.conjuncts[0].t_min == 1.0
    assert ev.conjuncts[1] == ConjunctEvaluation(LINE.text, 1.0, 7.0)


def test_evaluate_eventually():
    ev = evaluate(stl.eventually(1.0, 7.0, BALL, LINE), HAND_TIMES, HAND_STATES)
    assert ev.robustness == pytest.approx(1.6)
    assert ev.t_min == 4.0  # the argmax for F
    assert ev.satisfied is True
    assert [c.t_min for c in ev.conjuncts] == [1.0, 7.0]


def test_evaluate_eventually_always():
    # inner minima of G[1,3] from t1 = 0..4: -1.4 (t=1), -0.4 (t=2), 0.6 (t=3), 0.4 (t=6), -0.6 (t=7)
    phi = stl.eventually_always(0.0, 4.0, 1.0, 3.0, BALL, stl.negate(stl.linear({"1": [1.0, 0.0]}, -1.0)))
    ev = evaluate(phi, HAND_TIMES, HAND_STATES)
    assert ev.robustness == pytest.approx(0.6)
    assert ev.t_min == 3.0  # argmin inside the best inner window [3, 5]
    assert ev.window == (1.0, 7.0)
    assert ev.satisfied is True
    # !(x <= -1): rho = x + 1, smallest on T_wdw = [1, 7] at t = 1
    assert ev.conjuncts[1].min_robustness == pytest.approx(2.0) and ev.conjuncts[1].t_min == 1.0
    assert ev.conjuncts[0].min_robustness == pytest.approx(-1.4)
    assert robustness(phi, HAND_TIMES, HAND_STATES) == ev.robustness
