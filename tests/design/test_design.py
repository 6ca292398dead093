"""Design stage (Sections 2.5, 3, 4): error bounds, tightening, funnel tuning, Assumptions 4-8."""
from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.problems import case_study, slow_observer

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.design.assembly import ErrorBound, Tightening, design
from stlgen.design.tightening import tightening_for as _tightening_for
from stlgen.errors import AssumptionError
from stlgen.laws.kernels import build_laws
from stlgen.problem.options import TaskDesign
from stlgen.stl.semantics import literal_values, smooth_min


@pytest.fixture(scope="module")
def paper_design():
    p = case_study()
    return design(p, analyse(p))


def test_case_study_passes_every_assumption(paper_design):
    numbers = {c.number for c in paper_design.assumptions}
    assert numbers == {1, 2, 3, 4, 5, 6, 7, 8, 9}
    assert all(c.holds is not False for c in paper_design.assumptions)
    assert [c.number for c in paper_design.assumptions if c.holds is None] == [1]  # held draws: not continuous


def test_only_agent_2_towards_4_and_5_is_tightened(paper_design):
    td = paper_design.tasks["2"]
    flags = [(c.text, c.estimated, c.worst_tightening) for c in td.conjuncts]
    assert [f[1] for f in flags] == [False, True, True]
    assert td.conjuncts[1].estimated_agents == ("4",) and td.conjuncts[2].estimated_agents == ("5",)
    assert td.conjuncts[1].worst_tightening > 0 and td.conjuncts[2].worst_tightening > 0
    assert td.conjuncts[0].worst_tightening == 0
    for a in "1345":
        assert all(c.worst_tightening == 0 and not c.estimated for c in paper_design.tasks[a].conjuncts)


def test_error_bound_formula(paper_design):
    # delta_r(t) = sqrt(n) ||rho_r(t)|| / lambda_min(M_r)
    an = paper_design.analysis
    for r, b in paper_design.error_bounds.items():
        for t in (0.0, 0.1, 1.0, 3.0):
            rho = np.array([paper_design.observer_funnels[(i, r)].value(t) for i in an.observers[r].estimators])
            expected = math.sqrt(2) * np.linalg.norm(rho) / an.observers[r].lambda_min
            # generous: both evaluate sqrt(n) ||rho|| / lambda_min from the same funnel values, a few roundings (~1e-15
            # relative) apart
            assert float(b.value(t)) == pytest.approx(expected, rel=1e-12)


def test_funnels_meet_the_tuning_rules(paper_design):
    bounds = paper_design.error_bounds
    for td in paper_design.tasks.values():
        p = len(td.conjuncts)
        assert max(0.0, td.initial_robustness) < td.rho_max < td.rho_opt
        t = np.linspace(0, 10, 5001)
        gam = td.tightened_funnels(t, bounds)
        assert np.all(smooth_min(gam, td.smoothness) > 0)          # Assumption 5
        for c in td.conjuncts:
            # rho_max - gamma(t*) >= r > 0: satisfaction from t* on (gamma non-increasing)
            # roundoff allowance (generous): an equality by the tuning rule
            assert td.rho_max - c.funnel.value(td.t_star) >= td.margin - 1e-9 > 0
            assert c.funnel.gamma0 >= c.funnel.gamma_inf > 0
        # start inside: -Gamma_psi(0) < rho(0) - rho_max < 0 (Assumption 8)
        g0 = td.tightened_funnel(np.array([0.0]), bounds)[0]
        assert -g0 < td.initial_robustness - td.rho_max < 0
        assert p >= 1


def test_observer_alone_keeps_errors_inside_delta(paper_design):
    """Observer only (eq. (observer dynamics)), true states from a known trajectory: |x~| < delta for t in [0, 1]."""
    d = paper_design
    an, lay_pairs = d.analysis, d.analysis.estimator_pairs
    laws = build_laws(d)
    problem = d.problem
    offs, off = {}, 0
    for pair in lay_pairs:
        offs[pair] = off
        off += 2
    t = ca.SX.sym("t")
    zh = ca.SX.sym("zh", off)
    x0 = {a.id: np.array(a.initial_state) for a in problem.agents}

    def truth(r, tt):
        c = x0[r]
        return ca.vertcat(c[0] + 2 * ca.sin(3 * tt), c[1] + 1.5 * ca.cos(2 * tt) - 1.5)

    dots = []
    for al in laws.agents:
        i = al.agent
        if al.observer is None:
            continue
        own, peers, relays = [], [], []
        for r in an.estimates[i]:
            own.append(zh[offs[(i, r)]:offs[(i, r)] + 2])
            inp = an.estimator_inputs[(i, r)]
            peers += [zh[offs[(peer, r)]:offs[(peer, r)] + 2] for peer in inp.peers]
            relays += [truth(r, t) for _ in inp.relays]
        out = al.observer.function(t, ca.vertcat(*own), ca.vertcat(*peers) if peers else ca.SX(0, 1),
                                   ca.vertcat(*relays) if relays else ca.SX(0, 1), al.observer_params)
        dots.append(out[0])
    f = ca.Function("observers", [t, zh], [ca.vertcat(*dots)])
    z = np.concatenate([np.array(problem.initial_estimate(i, r)) for (i, r) in lay_pairs])
    dt, worst = 1e-4, 0.0
    truth_f = {r: ca.Function(f"x{r}", [t], [truth(r, t)]) for r in an.observers}
    for k in range(10001):
        tk = k * dt
        for (i, r) in lay_pairs:
            err = np.linalg.norm(z[offs[(i, r)]:offs[(i, r)] + 2] - np.array(truth_f[r](tk)).ravel())
            worst = max(worst, err / float(d.error_bounds[r].value(tk)))
        k1 = np.array(f(tk, z)).ravel()
        k2 = np.array(f(tk + dt / 2, z + dt / 2 * k1)).ravel()
        k3 = np.array(f(tk + dt / 2, z + dt / 2 * k2)).ravel()
        k4 = np.array(f(tk + dt, z + dt * k3)).ravel()
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert worst < 1.0
    assert worst > 1e-3  # generous: the bound is not vacuous, the errors do come near it (far above 1e-3)


def test_slow_observer_fails_assumption_6_or_8():
    p = slow_observer(case_study(), decay=0.5)
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number in (6, 8)
    assert "agent 2" in str(err.value)
    report = design(p, analyse(p), strict=False)
    failed = [c for c in report.assumptions if c.holds is False]
    assert failed and all(c.margin is not None and c.margin < 0 for c in failed if c.number in (6, 8))


def test_explicit_rho_max_outside_rule_is_rejected():
    p = case_study()
    bad = dataclasses.replace(p.design, tasks={"3": TaskDesign(rho_max=9.0)})  # rho_opt of agent 3 is 7
    p = dataclasses.replace(p, design=bad)
    with pytest.raises(AssumptionError, match="rho_max 9"):
        design(p, analyse(p))


def test_general_predicate_without_lipschitz_on_estimates_is_assumption_4():
    x4 = ca.SX.sym("a", 2)
    x2 = ca.SX.sym("b", 2)
    general = stl.Predicate(stl.General(("2", "4"), ca.Function("g", [x2, x4], [10 - ca.sumsqr(x2 - x4) ** 2]),
                                        "10 - norm(x2 - x4)^4"))
    lit = general
    with pytest.raises(AssumptionError) as err:
        _tightening_for(lit, "2", {"4"}, None)
    assert err.value.number == 5 and "10 - norm(x2 - x4)^4" in str(err.value)
    tg = _tightening_for(stl.Predicate(dataclasses.replace(general.form, lipschitz=3.0)), "2", {"4"}, None)
    assert tg.kind == "lipschitz" and tg.weights == (("4", 3.0),)


# ---------------------------------------------------------------------------------------------------------
# Property: with |x~| < delta, rho_hat - rho^t > 0 implies rho > 0, for every tightening form (Assumption 4)
# ---------------------------------------------------------------------------------------------------------
vec = st.lists(st.floats(-5, 5, allow_nan=False), min_size=2, max_size=2)


def _unit(v):
    v = np.array(v, dtype=float)
    n = np.linalg.norm(v)
    # generous: only guards the division (a vector this short has no direction; the fallback is as good)
    return v / n if n > 1e-9 else np.array([1.0, 0.0])


@settings(max_examples=400, deadline=None)
@given(kind=st.sampled_from(["ball", "ball_sq", "rel", "rel_sq", "not_ball", "not_rel_sq", "linear", "not_linear"]),
       x_own=vec, x_est=vec, direction=vec, frac=st.floats(0, 0.999), delta=st.floats(0.01, 6.0),
       bound=st.floats(0.5, 40.0), center=vec)
def test_tightening_implies_true_satisfaction(kind, x_own, x_est, direction, frac, delta, bound, center):
    """r = estimated agent "e"; "o" is the agent itself (true state)."""
    if kind.startswith("ball") or kind == "not_ball":
        pred = stl.ball("e", center, bound, squared=kind.endswith("sq"))
    elif "rel" in kind:
        pred = stl.near("o", "e", bound, squared=kind.endswith("sq"), offset=center)
    else:
        pred = stl.linear({"o": center, "e": direction}, bound)
    lit = stl.negate(pred) if kind.startswith("not") else pred
    tg = _tightening_for(lit, "o", {"e"}, None)
    bound_r = ErrorBound("e", scale=1.0, quadratic=0.0, linear=0.0, constant=delta**2, decay=0.0)  # delta(t) = delta
    rho_t = float(tg.value(np.array([0.0]), {"e": bound_r})[0])
    x_true = np.array(x_est) - frac * delta * _unit(direction)          # |x~| = frac * delta < delta
    est = {"o": np.array([x_own]), "e": np.array([x_est])}
    true = {"o": np.array([x_own]), "e": np.array([x_true])}
    rho_hat = float(literal_values(lit, est)[0])
    rho = float(literal_values(lit, true)[0])
    # generous: skip estimates within roundoff of the tightened boundary, where rounding decides the premise
    if rho_hat - rho_t > 1e-9:
        assert rho > 0, (kind, rho_hat, rho_t, rho)


def test_tightening_saturates_beyond_the_radius():
    tg = Tightening("radius_squared", 2.0, (("e", 1.0),))
    b = {"e": ErrorBound("e", 1.0, 0.0, 0.0, 9.0, 0.0)}  # delta = 3 > R = 2
    assert float(tg.value(np.array([0.0]), b)[0]) == pytest.approx(4.0)  # R^2: nothing can be certified
    b = {"e": ErrorBound("e", 1.0, 0.0, 0.0, 0.25, 0.0)}  # delta = 0.5
    assert float(tg.value(np.array([0.0]), b)[0]) == pytest.approx(2 * 2 * 0.5 - 0.25)


def test_initial_state_near_the_target_keeps_e0_away_from_the_upper_edge():
    """A task that starts close to rho_max must not start at e(0) ~ 0 (huge first input): gamma_inf is capped."""
    from support.problems import integrator_agent

    from stlgen.problem.problem import Problem, Task

    a = integrator_agent("a", (0.4, 0.3))
    b = integrator_agent("b", (0.9, 0.2))
    tasks = (Task("a", stl.always(1, 2, stl.ball("a", [0, 0], 4.0, squared=True),
                                  stl.near("a", "b", 9.0, dimension=2))),)
    p = Problem("near_start", (a, b), (("a", "b"),), tasks)
    d = design(p, analyse(p))
    td = d.tasks["a"]
    g0 = float(td.tightened_funnel(np.array([0.0]), d.error_bounds)[0])
    e0 = (td.initial_robustness - td.rho_max) / g0
    # generous: the tuning rule puts e(0) at -1 / (1 + initial_slack) = -0.5 (funnel_tuning), widening gamma0 moves it
    # toward 0; -0.3 catches e(0) ~ 0 (a huge first input) with room
    assert -1 < e0 < -0.3, e0


def test_general_predicate_from_a_casadi_expression():
    """The Python API's general predicate: any CasADi expression of agents' states (here a box corner)."""
    x1, x2 = ca.SX.sym("x1", 2), ca.SX.sym("x2", 2)
    pred = stl.predicate(4 - x1[0] ** 2 - x1[1] ** 2 - 0.1 * ca.sumsqr(x1 - x2), {"1": x1, "2": x2},
                         text="4 - |x1|^2 - 0.1|x1 - x2|^2", lipschitz=5.0)
    assert pred.agents == ("1", "2")
    values = literal_values(pred, {"1": np.array([[1.0, 0.0]]), "2": np.array([[1.0, 2.0]])})
    assert values[0] == pytest.approx(4 - 1 - 0.4)
    with pytest.raises(Exception, match="no agent's state"):
        stl.predicate(ca.SX.sym("q") + x1[0], {"1": x1})
