"""Verification of the simulated case study, held against RTAMT on the same trajectory (tests guard: semantics on
real trajectories, the demo's claims)."""
from __future__ import annotations

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.stl.semantics import literal_values
from stlgen.verify.verdict import verify


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path_factory.mktemp("cache"))
    result = run_compiled(comp.design, comp.built, save_every=10)
    return comp, result, verify(comp.design, result)


def test_case_study_is_satisfied_with_margin(run):
    comp, result, ver = run
    assert result.ok and ver.satisfied and ver.observer_ok
    assert ver.observer_max_ratio < 1
    for tv in ver.tasks:
        assert tv.window == (1.0, 2.0)
        assert all(c.min_robustness > 0 for c in tv.conjuncts), tv
    est = {tv.agent: [c.estimated for c in tv.conjuncts] for tv in ver.tasks}
    assert est["2"] == [False, True, True]


def test_monitor_matches_rtamt_on_the_simulated_trajectory(run):
    rtamt = pytest.importorskip("rtamt")
    comp, result, ver = run
    dt_s = float(result.t[1] - result.t[0])
    for task, tv in zip(comp.problem.tasks, ver.tasks, strict=True):
        lits = task.formula.body.literals
        spec = rtamt.StlDiscreteTimeSpecification()
        data = {"time": list(range(result.t.size))}
        names = []
        for k, lit in enumerate(lits):
            name = f"p{k}"
            spec.declare_var(name, "float")
            data[name] = [float(v) for v in literal_values(lit, result.x)]
            names.append(f"({name} >= 0)")
        a, b = (int(round(v / dt_s)) for v in (task.formula.a, task.formula.b))
        spec.spec = f"always[{a}:{b}]({' and '.join(names)})"
        spec.parse()
        value = spec.evaluate(data)[0][1]
        assert value == pytest.approx(tv.min_robustness, abs=1e-9)  # generous: rtamt's min over the same values


def test_verify_reports_an_unsatisfied_task(run):
    comp, result, _ = run
    import dataclasses

    # move agent 3 far away from its target for the whole trajectory: its task must fail, named
    x = dict(result.x)
    x["3"] = x["3"] + np.array([10.0, 0.0])
    ver = verify(comp.design, dataclasses.replace(result, x=x))
    bad = {tv.agent: tv for tv in ver.tasks if not tv.satisfied}
    assert "3" in bad and bad["3"].min_robustness < 0 and not ver.satisfied


def test_a_task_never_reached_points_to_the_violation(run):
    comp, _, _ = run
    result = run_compiled(comp.design, comp.built, dt=0.1)  # too coarse: an observer funnel is left at once
    assert not result.ok and result.violation["t"] < 1.0
    ver = verify(comp.design, result)
    assert not ver.satisfied and not ver.run_ok
    for tv in ver.tasks:
        assert not tv.reached and not tv.satisfied and tv.min_robustness is None
        assert tv.stopped_by == result.violation
        assert tv.reason.startswith("not reached: the run stopped before the window [1, 2] began")
        assert result.violation["message"] in tv.reason  # time, agent, kind and value of the violation
    # a run that ends normally before the window is over is no violation: the window is just not covered
    short = run_compiled(comp.design, comp.built, t_end=1.5, save_every=100)
    assert short.ok
    for tv in verify(comp.design, short).tasks:
        assert tv.reached and "runs past the end of the trajectory" in tv.reason


def test_a_batch_verifies_its_runs_from_its_own_conjunct_values_as_a_single_run_does(run):
    """run_compiled_batch computes every run's conjunct values at once (SimulationResult.conjuncts_true); the
    verdict from them is the verdict from the trajectory alone, and so is the true robustness it stores."""
    import dataclasses

    from stlgen.sim.compiled import run_compiled_batch
    from stlgen.verify.verdict import verify_runs

    comp, _, _ = run
    seeds = [5, 6, 7]
    batch = run_compiled_batch(comp.design, comp.built, seeds, save_every=10)
    assert verify_runs(comp.design, batch) == [verify(comp.design, r) for r in batch]   # all runs at once
    for r in batch:
        assert set(r.conjuncts_true) == {t.agent for t in comp.problem.tasks}
        alone = dataclasses.replace(r, conjuncts_true={})
        assert verify(comp.design, r) == verify(comp.design, alone)
        assert all(tv.min_robustness is not None for tv in verify(comp.design, r).tasks)   # every window decided
        plain = run_compiled(comp.design, comp.built, save_every=10, seed=r.seed)
        for a, rho in r.robustness_true.items():
            np.testing.assert_array_equal(rho, plain.robustness_true[a])
