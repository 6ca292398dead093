"""Worst-case soundness (Assumption 5, Example 1; the smooth min of Section 2.1; Assumption 6).

For every tightening form the estimation error is put at the WORST point of the ball ||x_tilde|| <= delta (closed
form where the geometry gives it, a search otherwise), and rho_hat - rho^t > 0 => rho > 0 is asserted there. The
number of non-vacuous cases (rho_hat - rho^t > 0) is counted and bounded from below, and so is the number of cases
where the worst point brings rho close to 0 (the tightening is tight, not just large).
"""
from __future__ import annotations

from collections import Counter

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, minimize, minimize_scalar
from support.operator_problems import operator_problem
from support.problems import case_study

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.design.assembly import ErrorBound, design
from stlgen.design.tightening import tightening_for as _tightening_for
from stlgen.reference.bounds import literal_value
from stlgen.stl.robustness import smooth_min_sx
from stlgen.stl.semantics import smooth_min

SETTINGS = settings(max_examples=300, deadline=None, database=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))
coordinate = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coordinate, coordinate).map(np.array)


def _unit(v, fallback=(1.0, 0.0)):
    n = float(np.linalg.norm(v))
    # generous: only guards the division (the fallback direction is as good)
    return v / n if n > 1e-12 else np.array(fallback)


def _production_tightening(literal, estimated: dict[str, float]):
    """rho^t of the production design for constant bounds delta_r (an ErrorBound with only a constant term)."""
    tg = _tightening_for(literal, "a", set(estimated), None)
    bounds = {r: ErrorBound(r, 1.0, 0.0, 0.0, d * d, 0.0) for r, d in estimated.items()}
    return float(tg.value(np.array([0.0]), bounds)[0])


def _worst_by_search(literal, states, estimated: dict[str, float]):
    """min of the true rho over x_r = x_hat_r - x_tilde_r, ||x_tilde_r|| <= delta_r: polar grid, then a polish."""
    agents = sorted(estimated)

    def rho(par):
        s = dict(states)
        for k, r in enumerate(agents):
            radius = estimated[r] * min(1.0, abs(par[2 * k]))
            s[r] = states[r] - radius * np.array([np.cos(par[2 * k + 1]), np.sin(par[2 * k + 1])])
        return literal_value(literal, s)

    grid = [np.array(v) for v in np.stack(np.meshgrid(*[np.linspace(0, 1, 9), np.linspace(0, 2 * np.pi, 33)]
                                                      * len(agents)), -1).reshape(-1, 2 * len(agents))]
    best = min(grid, key=rho)
    return min(rho(best), minimize(rho, best, method="Nelder-Mead").fun)


def _tally(counts, rho_hat, rho_t, rho_worst, scale, key="non-vacuous"):
    if rho_hat - rho_t > 0:
        counts[key] += 1
        # generous roundoff allowance: at the tightened boundary the worst true robustness is 0 exactly and its
        # evaluation rounds at ~1e-15 scale (the search can only overestimate the min); an unsound tightening gives a
        # negative value of order delta
        assert rho_worst > -1e-9 * scale, (rho_hat, rho_t, rho_worst)
        if key == "boundary":
            # generous: a count of cases where the bound is nearly attained (within 1e-3 of 0), not a verdict
            counts["tight"] += rho_worst < 1e-3 * scale


def _on_the_boundary(rho_hat_at, rho_t, direction):
    """lambda with rho_hat(x_hat + lambda w) - rho^t just above 0 (the hardest non-vacuous estimate), or None."""
    def g(lam):
        return rho_hat_at(lam * direction) - rho_t
    lams = np.linspace(0.0, 30.0, 301)
    vals = np.array([g(lam) for lam in lams])
    change = np.nonzero((vals[:-1] > 0) & (vals[1:] <= 0))[0]
    if not len(change):
        return None
    # derived: brentq's xtol 1e-14 is ~50 ulp of lambda <= 30; the loop below steps to the side where g > 0 anyway
    lam = brentq(g, lams[change[0]], lams[change[0] + 1], xtol=1e-14)
    while g(lam) <= 0 and lam > 0:
        lam -= 1e-12 * max(1.0, lam)
    return lam * direction


def _run(property_fn, examples=300):
    counts = Counter()
    settings(max_examples=examples, deadline=None, database=None, derandomize=True,
             suppress_health_check=list(HealthCheck))(given(st.data())(lambda data: property_fn(data, counts)))()
    return counts


@pytest.mark.parametrize("negated", [False, True])
@pytest.mark.parametrize("squared", [False, True])
def test_ball_around_an_estimated_agent(negated, squared):
    def prop(data, counts):
        c, xhat = data.draw(point), data.draw(point)
        radius = data.draw(st.floats(0.5, 6.0))
        delta = data.draw(st.floats(0.01, 2.0))
        lit = stl.ball("c", c, radius**2 if squared else radius, squared=squared)
        lit = stl.negate(lit) if negated else lit
        rho_t = _production_tightening(lit, {"c": delta})
        # worst error: x = x_hat - x_tilde moved away from the centre (inside the ball) or towards it (outside)
        u = _unit(xhat - c)
        dist = float(np.linalg.norm(xhat - c))
        worst = xhat + delta * u if not negated else (c if dist <= delta else xhat - delta * u)
        rho_hat, rho_worst = literal_value(lit, {"c": xhat}), literal_value(lit, {"c": worst})
        # roundoff allowance (generous): the closed-form worst point is the minimum over the error ball, up to rounding
        assert rho_worst <= literal_value(lit, {"c": xhat - delta * _unit(np.array([1.0, 2.0]))}) + 1e-9
        _tally(counts, rho_hat, rho_t, rho_worst, max(1.0, radius**2))
        # the hardest estimate: on the tightened boundary, moved along the line through the centre
        step = _on_the_boundary(lambda v: literal_value(lit, {"c": xhat + v}), rho_t, u if not negated else -u)
        if step is not None:
            x = xhat + step
            ux = _unit(x - c)
            d = float(np.linalg.norm(x - c))
            worst = x + delta * ux if not negated else (c if d <= delta else x - delta * ux)
            _tally(counts, literal_value(lit, {"c": x}), rho_t, literal_value(lit, {"c": worst}),
                   max(1.0, radius**2), "boundary")

    counts = _run(prop)
    assert counts["non-vacuous"] >= 60 and counts["boundary"] >= 60 and counts["tight"] >= 30, counts


def _both_cases(counts, lit, states, moved, rho_t, worst_of, direction, scale):
    """The drawn estimate, then the one on the tightened boundary along ``direction`` (agent ``moved``)."""
    _tally(counts, literal_value(lit, states), rho_t, literal_value(lit, worst_of(states)), scale)
    step = _on_the_boundary(lambda v: literal_value(lit, {**states, moved: states[moved] + v}), rho_t, direction)
    if step is not None:
        at = {**states, moved: states[moved] + step}
        _tally(counts, literal_value(lit, at), rho_t, literal_value(lit, worst_of(at)), scale, "boundary")


@pytest.mark.parametrize("negated", [False, True])
@pytest.mark.parametrize("squared", [False, True])
@pytest.mark.parametrize("both_estimated", [False, True])
def test_relative_ball(negated, squared, both_estimated):
    """||x_i - x_j - d||^q <= bound, with j (and i) estimated: the worst errors push z = x_i - x_j - d outwards
    (inwards, down to z = 0, when negated)."""
    def prop(data, counts):
        xi, xj, off = data.draw(point), data.draw(point), data.draw(point)
        radius = data.draw(st.floats(0.5, 8.0))
        d_i, d_j = data.draw(st.floats(0.01, 1.5)), data.draw(st.floats(0.01, 1.5))
        i = "b" if both_estimated else "a"
        lit = stl.near(i, "c", radius**2 if squared else radius, squared=squared, offset=off)
        lit = stl.negate(lit) if negated else lit
        est = {"c": d_j, **({"b": d_i} if both_estimated else {})}
        rho_t = _production_tightening(lit, est)
        shift = d_j + (d_i if both_estimated else 0.0)

        def worst_of(states):
            z = states[i] - states["c"] - off
            u = _unit(z)
            if not negated:
                return {i: states[i] + (d_i * u if both_estimated else 0.0), "c": states["c"] - d_j * u}
            s = min(shift, float(np.linalg.norm(z)))
            return {i: states[i] - (s * d_i / shift * u if both_estimated else 0.0),
                    "c": states["c"] + s * (d_j / shift if both_estimated else 1.0) * u}

        u = _unit(xi - xj - off)
        _both_cases(counts, lit, {i: xi, "c": xj}, "c", rho_t, worst_of, -u if not negated else u,
                    max(1.0, radius**2))

    counts = _run(prop)
    assert counts["non-vacuous"] >= 60 and counts["boundary"] >= 60 and counts["tight"] >= 30, counts


@pytest.mark.parametrize("negated", [False, True])
def test_half_space(negated):
    """a_a . x_a + a_c . x_c <= b: the worst error moves x_c along +a_c (or -a_c when negated)."""
    def prop(data, counts):
        xa, xc, aa, ac = data.draw(point), data.draw(point), data.draw(point), data.draw(point)
        b = data.draw(st.floats(-10.0, 10.0))
        delta = data.draw(st.floats(0.01, 2.0))
        lit = stl.linear({"a": aa, "c": ac}, b)
        lit = stl.negate(lit) if negated else lit
        rho_t = _production_tightening(lit, {"c": delta})
        sign = 1.0 if not negated else -1.0

        def worst_of(states):
            return {"a": states["a"], "c": states["c"] + sign * delta * _unit(ac)}

        _both_cases(counts, lit, {"a": xa, "c": xc}, "c", rho_t, worst_of, sign * _unit(ac),
                    max(1.0, float(np.linalg.norm(ac))))

    counts = _run(prop)
    assert counts["non-vacuous"] >= 60 and counts["boundary"] >= 50 and counts["tight"] >= 40, counts


@pytest.mark.parametrize("negated", [False, True])
def test_general_predicate_with_lipschitz_constant(negated):
    """P = b - L sin(x_a . x_c / ||x_a||) style: a nonlinear P with ||dP/dx_c|| <= L; the worst error is searched."""
    xa_s, xc_s = ca.SX.sym("xa", 2), ca.SX.sym("xc", 2)

    def prop(data, counts):
        xa, xc = data.draw(point), data.draw(point)
        lip, b = data.draw(st.floats(0.5, 3.0)), data.draw(st.floats(-2.0, 4.0))
        delta = data.draw(st.floats(0.01, 1.0))
        expr = b - lip * (ca.sin(xc_s[0] - 0.3 * xa_s[1]) * 0.6 + ca.cos(xc_s[1] + xa_s[0]) * 0.8)
        lit = stl.predicate(expr, {"a": xa_s, "c": xc_s}, "general", lipschitz=lip)
        lit = stl.negate(lit) if negated else lit
        rho_t = _production_tightening(lit, {"c": delta})
        direction = _unit(data.draw(point))

        rho_hat = literal_value(lit, {"a": xa, "c": xc})
        _tally(counts, rho_hat, rho_t, _worst_by_search(lit, {"a": xa, "c": xc}, {"c": delta}), lip)
        step = _on_the_boundary(lambda v: literal_value(lit, {"a": xa, "c": xc + v}), rho_t, direction)
        if step is not None:
            at = {"a": xa, "c": xc + step}
            _tally(counts, literal_value(lit, at), rho_t, _worst_by_search(lit, at, {"c": delta}), lip, "boundary")

    counts = _run(prop, examples=120)
    assert counts["non-vacuous"] >= 30 and counts["boundary"] >= 20, counts


def test_search_finds_the_closed_form_worst_point():
    """The searched worst point agrees with the closed form (ball seen from inside), so the search is trusted."""
    lit = stl.ball("c", [1.0, -2.0], 9.0, squared=True)
    xhat = np.array([2.0, 0.5])
    worst = xhat + 0.7 * _unit(xhat - np.array([1.0, -2.0]))
    # generous: the search (grid, then Nelder-Mead, whose stopping rule is no bound) must find the closed-form worst
    # point; 1e-6 is far below what a wrong search misses by (order delta = 0.7)
    assert _worst_by_search(lit, {"c": xhat}, {"c": 0.7}) == pytest.approx(literal_value(lit, {"c": worst}), abs=1e-6)


# ---------------------------------------------------------------------------------------------------------
# Smooth min: a lower bound of the minimum (Section 2.1), at most ln(p)/eta below it; tight for equal values
# ---------------------------------------------------------------------------------------------------------
@SETTINGS
@given(st.lists(st.floats(-50, 50), min_size=1, max_size=6), st.floats(0.1, 20.0))
def test_smooth_min_is_a_tight_lower_bound(values, eta):
    v = np.array(values)
    numeric = float(smooth_min(v, eta))
    x = ca.SX.sym("v", len(values))
    symbolic = float(ca.Function("s", [x], [smooth_min_sx(x, eta)])(v))
    for s in (numeric, symbolic):
        assert s <= v.min() + 1e-12  # derived: roundoff, 1e-12 = 140 ulp of |v| <= 50
        assert s >= v.min() - np.log(len(v)) / eta - 1e-9  # generous: roundoff of ln(p)/eta <= 18 and of v
        if s > 0:
            assert v.min() > 0
    # the worst case of the bound: all values equal, the gap is exactly ln(p)/eta
    equal = np.full(len(v), v.min())
    # generous: roundoff of values <= 50 and ln(p)/eta <= 18 is ~1e-14
    assert float(smooth_min(equal, eta)) == pytest.approx(v.min() - np.log(len(v)) / eta, abs=1e-9)


def test_smooth_min_positive_implies_all_positive_counted():
    counts = Counter()

    @settings(max_examples=300, deadline=None, database=None, derandomize=True)
    @given(st.lists(st.floats(-1, 3), min_size=2, max_size=5), st.floats(0.5, 10.0))
    def prop(values, eta):
        if float(smooth_min(np.array(values), eta)) > 0:
            counts["non-vacuous"] += 1
            assert min(values) > 0

    prop()
    assert counts["non-vacuous"] >= 30, counts


# ---------------------------------------------------------------------------------------------------------
# Gamma_psi(t) > 0 (Assumption 6) at its worst time, found by a search, for designs that claim it
# ---------------------------------------------------------------------------------------------------------
def _worst_gamma(td, bounds, t_end):
    grid = np.concatenate([np.linspace(0.0, 10 * t_end + 10, 8001), [1e6]])
    g = td.tightened_funnel(grid, bounds)
    k = int(np.argmin(g))
    if k == len(grid) - 1:
        return float(g[k]), grid[k]
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 2)]
    res = minimize_scalar(lambda t: float(td.tightened_funnel(np.array([t]), bounds)[0]), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-12})
    return min(float(g[k]), float(res.fun)), res.x


def test_gamma_positive_at_its_worst_time_on_the_case_study():
    d = design(case_study(), analyse(case_study()))
    for td in d.tasks.values():
        worst, _t = _worst_gamma(td, d.error_bounds, d.problem.simulation.t_end)
        assert worst > 0


def test_gamma_positive_at_its_worst_time_for_generated_designs():
    import dataclasses

    from stlgen.problem.options import ObserverOptions

    counts = Counter()

    @settings(max_examples=25, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(["G", "F", "FG"]), st.floats(3.0, 10.0), st.floats(0.002, 0.02), st.sampled_from([1, 2, 5]))
    def prop(operator, decay, floor, eta):
        p = operator_problem(operator)
        p = dataclasses.replace(p, design=dataclasses.replace(
            p.design, smoothness=float(eta), observer=ObserverOptions(decay=decay, floor=floor)))
        d = design(p, analyse(p), strict=False)
        if not d.ok:
            return
        counts["designed"] += 1
        for td in d.tasks.values():
            worst, t = _worst_gamma(td, d.error_bounds, p.simulation.t_end)
            assert worst > 0, (operator, decay, floor, eta, td.agent, t, worst)

    prop()
    assert counts["designed"] >= 10, counts
