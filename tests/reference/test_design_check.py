"""The independent design check (stlgen.reference.design_check): every produced design obeys the paper's rules, and the
check itself fails on designs that break them (so it is no tautology)."""
from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest
from support.operator_problems import body_a, operator_problem, with_formula
from support.problems import case_study

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.design.assembly import design
from stlgen.errors import AssumptionError
from stlgen.problem.options import ConjunctFunnel, ObserverOptions, TaskDesign
from stlgen.reference.design_check import DesignCheckError, assert_design_sound, check_design
from stlgen.spec.scenarios import scenario_problem


@pytest.fixture(scope="module")
def paper_design():
    p = case_study()
    return design(p, analyse(p))


def _failed(report, rule, task=None, conjunct=None):
    return [c for c in report.failures if c.rule == rule and (task is None or c.task == task)
            and (conjunct is None or c.conjunct == conjunct)]


def test_case_study_obeys_every_rule(paper_design):
    report = assert_design_sound(paper_design)
    counts = Counter(c.rule for c in report.checks)
    assert counts["observer initialisation"] == 5            # estimators 1, 2 of agent 4; 1, 2, 3 of agent 5
    assert counts["error bound delta_r"] == 2
    assert counts["tightening sound"] == 3 + 3 + 1 + 1 + 1   # one per conjunct
    assert counts["chain on T_wdw"] == 9 and counts["task initialisation"] == 5
    kinds = [c.detail.split("design ")[1].split(",")[0] for c in report.of("tightening kind", "2")]
    assert kinds == ["'none'", "'radius_squared'", "'radius_squared'"]
    # the tightened conjuncts of agent 2 are exactly sound where delta < R (margin at rounding level)
    tight = report.of("tightening sound", "2")
    # generous: the margin is at rounding level (exactly sound where delta < R); 1e-6 says "no room", a loose tightening
    # leaves order delta
    assert all(0 <= c.margin < 1e-6 for c in tight)
    # rho_opt of the three-conjunct tasks by the second method agrees with the design's
    opt = report.of("rho_opt not overstated", "1")[0]
    assert "multistart" in opt.detail


def _tamper_task(d, agent, **changes):
    td = dataclasses.replace(d.tasks[agent], **changes)
    return dataclasses.replace(d, tasks={**d.tasks, agent: td})


def _tamper_conjunct(d, agent, j, **changes):
    td = d.tasks[agent]
    conj = list(td.conjuncts)
    conj[j] = dataclasses.replace(conj[j], **changes)
    return _tamper_task(d, agent, conjuncts=tuple(conj))


def test_unsound_tightening_is_caught(paper_design):
    c = paper_design.tasks["2"].conjuncts[1]
    # d instead of 2 R d - d^2: too small for a squared ball
    bad = _tamper_conjunct(paper_design, "2", 1, tightening=dataclasses.replace(c.tightening, kind="lipschitz"))
    report = check_design(bad)
    assert _failed(report, "tightening sound", "2", 2) and _failed(report, "tightening kind", "2", 2)
    assert not _failed(report, "tightening sound", "2", 3)
    with pytest.raises(DesignCheckError, match="tightening sound \\(Assumption 5\\); task 2, conjunct 2"):
        assert_design_sound(bad)


def test_optimistic_error_bound_is_caught(paper_design):
    b = paper_design.error_bounds["5"]
    bad = dataclasses.replace(paper_design, error_bounds={**paper_design.error_bounds,
                                                          "5": dataclasses.replace(b, scale=0.5 * b.scale)})
    report = check_design(bad)
    assert [c.detail.split(":")[0] for c in _failed(report, "error bound delta_r")] == ["agent 5"]
    assert _failed(report, "tightening sound", "2", 3)


def test_wrong_window_rho_max_and_rho_opt_are_caught(paper_design):
    td = paper_design.tasks["1"]
    report = check_design(_tamper_task(paper_design, "1", window=(1.5, 2.0)))
    assert _failed(report, "T_wdw", "1")
    report = check_design(_tamper_task(paper_design, "1", t_star=1.2))
    assert _failed(report, "t*", "1")
    report = check_design(_tamper_task(paper_design, "3", rho_max=7.5))
    assert _failed(report, "0 < rho_max < rho_opt", "3")
    report = check_design(_tamper_task(paper_design, "1", rho_opt=2 * td.rho_opt))
    assert _failed(report, "rho_opt not overstated", "1") and not _failed(report, "rho_opt not overstated", "2")


def test_funnels_that_do_not_cover_the_start_are_caught(paper_design):
    key = ("2", "5")
    f = paper_design.observer_funnels[key]
    bad = dataclasses.replace(paper_design, observer_funnels={**paper_design.observer_funnels,
                                                              key: dataclasses.replace(f, rho0=0.5 * f.rho0)})
    failed = _failed(check_design(bad), "observer initialisation")
    assert [c.detail.split(":")[0] for c in failed] == ["estimator 2 of 5"]
    # a control funnel that starts too narrow: e(0) outside (-1, 0) and Gamma_j < 0 early on
    c = paper_design.tasks["4"].conjuncts[0]
    narrow = dataclasses.replace(c.funnel, gamma0=c.funnel.gamma_inf)
    report = check_design(_tamper_conjunct(paper_design, "4", 0, funnel=narrow))
    assert _failed(report, "task initialisation", "4")


@pytest.mark.parametrize("kind,agents", [("chain", 6), ("ring", 6), ("grid", 6)])
def test_scenarios_obey_every_rule(kind, agents):
    p = scenario_problem(kind, agents)
    report = assert_design_sound(design(p, analyse(p)), samples=801)
    assert report.of("tightening sound") and report.of("observer initialisation")
    assert any(c.margin > 0 for c in report.of("tightening sound"))


def test_heterogeneous_scenario_obeys_every_rule():
    p = scenario_problem("chain", 5, heterogeneous=True)
    assert_design_sound(design(p, analyse(p)), samples=801)


@pytest.mark.parametrize("operator", ["G", "F", "FG"])
@pytest.mark.parametrize("scope", ["task", "all"])
def test_every_operator_obeys_every_rule(operator, scope):
    d = design(*(lambda p: (p, analyse(p)))(operator_problem(operator, scope=scope)))
    report = assert_design_sound(d)
    (tw,) = report.of("T_wdw", "a")
    assert {"G": "[1, 2]", "F": "[2, 2]", "FG": "[1, 2]"}[operator] in tw.detail
    assert len(report.of("observer initialisation")) == (1 if scope == "task" else 2)


def test_eventually_always_enforced_at_one_instant_is_caught():
    d = design(*(lambda p: (p, analyse(p)))(operator_problem("FG")))
    td = d.tasks["a"]
    report = check_design(_tamper_task(d, "a", window=(td.window[0], td.window[0])))
    (bad,) = _failed(report, "T_wdw", "a")
    assert "rule [1, 2]" in bad.detail


def test_negated_ball_is_reported_not_concave():
    """Assumption 7 (i): the robustness of !(||x - c|| <= R) is convex, never concave."""
    p = with_formula(operator_problem("G"), "a", stl.always(1, 2, stl.ball("a", [3, 3], 1.0, squared=True),
                                                            stl.negate(stl.ball("a", [0, 3], 0.25, squared=True))))
    d = design(p, analyse(p), strict=False)
    verdicts = [c.holds for c in d.assumptions if "concave" in c.title and "agent a" in c.title]
    assert verdicts == [False]
    with pytest.raises(AssumptionError, match="concave"):
        design(p, analyse(p))


# ---------------------------------------------------------------------------------------------------------
# Generated problems: agent a's second conjunct in every form, with or without estimation, every operator
# ---------------------------------------------------------------------------------------------------------
def _second_literal(form, other, bound, centre, negated):
    if form == "relative squared":
        lit = stl.near("a", other, bound * bound, squared=True, dimension=2)
    elif form == "relative":
        lit = stl.near("a", other, bound, squared=False, dimension=2)
    elif form == "linear":
        lit = stl.linear({"a": [0.0, -1.0], other: [0.3, 0.5]}, centre)
    elif form == "ball":
        lit = stl.ball(other, [6.0, 0.5], bound, squared=False)
    else:
        import casadi as ca
        xa, xo = ca.SX.sym("xa", 2), ca.SX.sym("xo", 2)
        lit = stl.predicate(bound - ca.sumsqr(xa - xo) / 10.0, {"a": xa, other: xo}, "general", lipschitz=3.0)
    return stl.negate(lit) if negated else lit


def generated_problem_params() -> list[dict]:
    """Every operator x second-literal form x other agent (b heard, c estimated) x negation, each with a bound, a
    centre and an eta drawn from a fixed seed: 60 problems, the same ones on every run and in every test order
    (hypothesis' example sequence changed with what else the session had collected, and the count of designed
    problems with it)."""
    rng = np.random.default_rng(20261223)
    out = []
    for operator in ("G", "F", "FG"):
        for form in ("relative squared", "relative", "linear", "ball", "general"):
            for other in ("b", "c"):
                for negated in (False, True):
                    out.append({"operator": operator, "form": form, "other": other, "negated": negated,
                                "bound": float(rng.uniform(5.0, 9.0)), "centre": float(rng.uniform(-1.0, 4.0)),
                                "eta": float(rng.choice([1.0, 2.0, 5.0]))})
    return out


def test_generated_problems_obey_every_rule():
    seen = Counter()
    for par in generated_problem_params():
        base = operator_problem(par["operator"])
        op = {"G": stl.always, "F": stl.eventually}.get(par["operator"])
        lits = (body_a()[0], _second_literal(par["form"], par["other"], par["bound"], par["centre"], par["negated"]))
        formula = op(1.0, 2.0, *lits) if op else stl.eventually_always(0.5, 1.0, 0.0, 1.0, *lits)
        p = with_formula(base, "a", formula)
        p = dataclasses.replace(p, design=dataclasses.replace(p.design, smoothness=par["eta"]))
        d = design(p, analyse(p), strict=False)
        report = check_design(d, samples=801)
        seen["problems"] += 1
        # the rules that hold for any design stlgen returns, even one whose assumptions it reports failing
        for rule in ("tightening sound", "tightening kind", "error bound delta_r", "t*", "T_wdw",
                     "rho_opt not overstated", "observer initialisation"):
            assert not [c for c in report.failures if c.rule == rule], (rule, par, report.failures)
        if d.ok:
            seen["designed"] += 1
            seen["estimated"] += par["other"] == "c"
            assert report.ok, (par, report.failures)
        else:
            seen["rejected"] += 1
        if any(c.assumption in (6, 8, 9) for c in report.failures):   # then the design's report fails too
            assert not d.ok, (par, report.failures)
    # not vacuous: both branches are taken, and designs with an estimated agent are among the checked ones
    assert seen["problems"] == 60 and seen["designed"] >= 15 and seen["rejected"] >= 1 and seen["estimated"] >= 3, seen


def test_bounded_conjunction_of_half_spaces_gets_a_finite_rho_opt():
    """A box of half-spaces is bounded above (no direction raises every conjunct, stlgen.design.optimum's LP): rho_opt
    is
    the smooth sup, not a placeholder (it used to be 1e6, and the run left its funnel at t = 0.59)."""
    box = [stl.linear({"a": v}, 4.0) for v in ([1, 0], [-1, 0], [0, 1], [0, -1])]
    p = with_formula(operator_problem("G"), "a", stl.always(1, 2, *box))
    d = design(p, analyse(p), strict=False)
    report = check_design(d, samples=801)
    assert np.isfinite(d.tasks["a"].rho_opt) and d.tasks["a"].rho_opt < 4.0
    assert report.ok, report.failures


def _paper_number(d, check) -> int:
    """The paper's number of one of the design's checks (the code numbered them one lower before the renumbering:
    calibrated on the check of the tightening, the paper's Assumption 5)."""
    (tight,) = {c.number for c in d.assumptions if "tightening" in c.title and "exists" in c.title}
    return check.number + (5 - tight)


VERDICT_CASES = {
    # name: (design options, the paper's assumption that fails, a word of the design's check that must fail)
    "observer start (9)": (dict(observer=ObserverOptions(decay=5.0, floor=0.02, rho0=0.1)), 9, "xi(0)"),
    "window tightening (8)": (dict(observer=ObserverOptions(decay=5.0, floor=0.3)), 8, "T_wdw"),
    "Gamma positive (6)": (dict(tasks={"a": TaskDesign(conjuncts=(ConjunctFunnel(), ConjunctFunnel(gamma_inf=0.05)))}),
                           6, "Gamma_psi(t)"),
    "task start (9)": (dict(tasks={"a": TaskDesign(conjuncts=(ConjunctFunnel(gamma0=2.0, gamma_inf=1.0),) * 2)}), 9,
                       "Gamma_psi(0)"),
}


@pytest.mark.parametrize("case", sorted(VERDICT_CASES))
def test_design_verdicts_agree_with_the_independent_check(case):
    options, number, word = VERDICT_CASES[case]
    base = operator_problem("G")
    p = dataclasses.replace(base, design=dataclasses.replace(base.design, **options))
    d = design(p, analyse(p), strict=False)
    report = check_design(d, samples=801)
    assert number in {c.assumption for c in report.failures}
    failing = [c for c in d.assumptions if c.holds is False]
    assert not d.ok and any(_paper_number(d, c) == number and word in c.title for c in failing), failing
    with pytest.raises(AssumptionError):
        design(p, analyse(p))
