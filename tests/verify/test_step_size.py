"""Numerics that do not pretend: the a-priori step-size guard (stlgen.verify.step_size), the certified step
(stlgen.verify.certify), the step-size / design classification of a violation (stlgen.verify.diagnose), ``--dt
auto``."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest
from support.problems import EXAMPLE, ROOT

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.laws.kernels import build_laws
from stlgen.pipeline import Compiled, compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec, load_spec_text
from stlgen.verify.certify import certify_step_size, compare_runs, comparison_module
from stlgen.verify.diagnose import classify_violation
from stlgen.verify.step_size import TASK_CENTRE_SLOPE, guard_step_size, nice_floor
from stlgen.verify.verdict import verify

# Three single integrators x' = u with two conjuncts each at smoothness 2 (see the file's comments): Gamma_psi
# narrows to ~0.012, the stiffness grows to ~1e5 1/s. Its funnels are explicit, so this does not hang on tuning.
STIFF_SPEC = ROOT / "examples" / "stiff_funnels.yaml"
STIFF = STIFF_SPEC.read_text()


def _replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


# Agent 2 pulls agent 1 (a relative conjunct it sends agent 1 a term for) towards a point agent 1's own narrow
# funnel does not allow: the runs leave agent 1's (or 2's) funnel at t ~ 0.67 whatever the step.
CONFLICT = _replace_once(_replace_once(STIFF, "norm(x[2] - [0, 3]) <= 2 & norm(x[2] - [1.8, 3]) <= 2",
                                       "norm(x[2] - x[1]) <= 2 & norm(x[2] - [0.9, 3.6]) <= 2"),
    "2: {rho_max: 0.3767, t_star: 1, margin: 0.0075, conjuncts: [{gamma0: 0.4969, gamma_inf: 0.3579, decay: 2.7605}, "
    "{gamma0: 0.4969, gamma_inf: 0.3579, decay: 2.7605}]}",
    "2: {rho_max: 0.8267, t_star: 1, margin: 0.12, conjuncts: [{gamma0: 2.1188, gamma_inf: 0.5266, decay: 2.3976}, "
    "{gamma0: 2.1188, gamma_inf: 0.5266, decay: 2.3976}]}")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def stiff(cache):
    return compile_problem(load_spec(STIFF_SPEC), cache_dir=cache)


@pytest.fixture(scope="module")
def case_study(cache):
    problem = load_spec(EXAMPLE)
    short = dataclasses.replace(problem, simulation=dataclasses.replace(problem.simulation, t_end=2.05))
    return compile_problem(short, cache_dir=cache)


def holds(comp, result) -> bool:
    return result.ok and verify(comp.design, result).satisfied


def test_nice_floor_rounds_down_to_1_2_5():
    assert [nice_floor(v) for v in (2.33e-5, 1.69e-4, 1e-4, 9.99e-3, 5.0)] == [2e-5, 1e-4, 1e-4, 5e-3, 5.0]



def test_guard_warns_on_the_narrowest_control_funnel(stiff):
    guard = guard_step_size(stiff.laws, 1e-4)
    assert not guard.ok and guard.limit < 5e-5  # derived: stiffness ~1e5 1/s, RK4's interval 2.785: ~2.8e-5
    worst = guard.binding
    assert worst.kind == "task" and worst.agent == "3"
    # the bound is the formula of the module docstring: (J eps)' at the centre x gain / Gamma_psi^2 at its minimum
    td = stiff.design.tasks["3"]
    gamma = td.tightened_funnel([0.0, 0.75, 1.5], stiff.design.error_bounds)
    # generous: both take Gamma_psi at its narrowest, the horizon's end t = 1.5, which both grids contain; 1e-3 catches
    # another funnel or time
    assert worst.width == pytest.approx(min(gamma), rel=1e-3) and worst.time == pytest.approx(1.5)
    # generous: the same product and quotient, a few roundings (~1e-16 each) apart
    assert worst.stiffness == pytest.approx(TASK_CENTRE_SLOPE * worst.gain / worst.width**2, rel=1e-9)
    # derived: unit-gradient norms, g = I, weights summing to 1; generous below, roundoff above
    assert 0.5 < worst.gain <= 1.0 + 1e-6  # unit-gradient norms, g = I
    assert guard.suggested_dt == nice_floor(guard.limit) < 1e-4  # not a tolerance: below the spec's dt
    # what the guard warns about is real: the spec's own dt leaves a funnel
    assert run_compiled(stiff.design, stiff.built, dt=1e-4).status == "funnel_violation"
    assert guard_step_size(stiff.laws, guard.suggested_dt).ok


def test_the_recommended_dt_of_a_stiff_funnel_passes(stiff, cache):
    cert = certify_step_size(stiff, cache_dir=cache)
    assert cert.recommended_dt is not None and cert.recommended_dt <= cert.guard.limit
    last = cert.attempts[-1]
    assert last.holds and last.pair_status == ("ok", "ok")
    assert last.error_estimate <= min(cert.tolerance, cert.room_share * last.room)
    assert "held over" in cert.comparison  # the spec's per-step draws were replaced by held ones for the pair
    # along the accepted run the local stability limit (slopes at the errors reached) stays above the step
    # not a tolerance: the spec's dt 1e-4 lies above the local limit
    assert last.local_limit.kind == "task_run" and cert.recommended_dt < last.local_limit.limit < 1e-4
    result = run_compiled(stiff.design, stiff.built, dt=cert.recommended_dt)
    assert holds(stiff, result)
    data = json.loads(json.dumps(cert.as_dict()))
    assert data["recommended_dt"] == cert.recommended_dt and data["attempts"][-1]["holds"] is True


def test_the_case_study_recommended_dt_passes_and_agrees_with_half_of_it(case_study, cache):
    cert = certify_step_size(case_study, cache_dir=cache)
    assert cert.recommended_dt is not None and cert.recommended_dt <= case_study.problem.simulation.dt
    assert holds(case_study, run_compiled(case_study.design, case_study.built, dt=cert.recommended_dt))
    # dt/2 agreement, recomputed here from the comparison build: same disturbance signal at dt and dt/2
    design, built, _ = comparison_module(case_study, cert.recommended_dt, cache_dir=cache)
    coarse = run_compiled(design, built, dt=cert.recommended_dt, save_every=10)
    fine = run_compiled(design, built, dt=cert.recommended_dt / 2, save_every=20)
    assert holds(case_study, coarse) and holds(case_study, fine)
    estimate, room, dx = compare_runs(coarse, fine)
    # generous: the same strict runs (the same bits), compared by the same function; 1e-9 only allows for another
    # summation order
    assert estimate == pytest.approx(cert.attempts[-1].error_estimate, rel=1e-9)
    # generous (dx): RK4's global error is fourth order in dt, the dt/2 pair agrees far better than 1e-2 (states of
    # order 1); a step-size failure differs at order 1
    assert 0 < estimate <= cert.room_share * room and dx < 1e-2
    # and twice the step does not agree: the observers' error estimate exceeds what the funnels leave
    coarser = run_compiled(design, built, dt=2 * cert.recommended_dt, save_every=5)
    assert compare_runs(coarser, coarse)[0] > estimate * 8


def test_a_too_large_dt_on_the_case_study_is_a_step_size_failure(case_study):
    design, built = case_study.design, case_study.built
    result = run_compiled(design, built, dt=1e-3)
    assert result.status == "funnel_violation"
    guard = guard_step_size(case_study.laws, 1e-3)
    verdict = classify_violation(design, result, lambda h: run_compiled(design, built, dt=h),
                                 guard_dt=guard.suggested_dt)
    # not a tolerance: the halving sequence 1e-3, 5e-4, 2.5e-4 (asserted below)
    assert verdict.kind == "step_size" and verdict.holds_at is not None and verdict.holds_at <= 2.5e-4
    assert [r.dt for r in verdict.runs][:3] == [1e-3, 5e-4, 2.5e-4]
    assert verdict.runs[-1].holds and not any(r.holds for r in verdict.runs[:-1])
    t = result.violation["t"]
    assert verdict.message.startswith(f"step-size failure: funnel left at t = {t:.4g} with dt = 0.001")
    assert f"holds at dt = {verdict.holds_at:g}" in verdict.message


def test_a_failure_that_does_not_move_with_the_step_is_a_design_failure(cache):
    problem = load_spec_text(CONFLICT, "conflict.yaml")
    an = analyse(problem)
    d = design(problem, an, strict=False)  # whatever the checks say: the classification is what is tested here
    laws = build_laws(d)
    code = generate(laws, embedded=False)
    comp = Compiled(problem, an, d, laws, code, build(code, cache_dir=cache))
    guard = guard_step_size(laws, 1e-4)
    result = run_compiled(d, comp.built, dt=guard.suggested_dt)
    assert result.status == "funnel_violation"
    verdict = classify_violation(d, result, lambda h: run_compiled(d, comp.built, dt=h), guard_dt=guard.suggested_dt)
    assert verdict.kind == "design" and verdict.holds_at is None
    assert verdict.message.startswith(f"design failure: fails at dt = {guard.suggested_dt:g} and dt = "
                                      f"{guard.suggested_dt / 2:g} in the same way (task funnel of agent")
    first, second = verdict.runs[:2]
    # derived: same_way's own rule (stlgen.verify.diagnose)
    assert abs(first.violation["t"] - second.violation["t"]) < 0.02 * first.violation["t"]
    # the search for a certified step stops on the same evidence instead of halving to its floor
    cert = certify_step_size(comp, cache_dir=cache)
    assert cert.recommended_dt is None and cert.stopped.startswith("design failure") and len(cert.attempts) == 2


def run_cli(*args, cache):
    env = {**os.environ, "STLGEN_CACHE": str(cache), "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "stlgen", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=env)


def test_cli_dt_auto_runs_at_the_certified_step_and_design_reports_it(tmp_path, cache):
    spec = STIFF_SPEC
    proc = run_cli("design", spec, "--json", cache=cache)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    recommended = data["recommended_dt"]
    assert recommended is not None and recommended < 1e-4  # not a tolerance: below the spec's dt
    assert data["step_size"]["guard"]["ok"] is False and data["step_size"]["attempts"][-1]["dt"] == recommended
    assert data["step_size"]["attempts"][-1]["error_estimate"] is not None
    text = run_cli("design", spec, cache=cache)
    assert f"step size: recommended dt = {recommended:g}" in text.stdout
    proc = run_cli("simulate", spec, "--out", tmp_path / "auto", "--dt", "auto", cache=cache)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((tmp_path / "auto" / "report.json").read_text())
    assert rep["dt"] == recommended and rep["status"] == "ok" and rep["satisfied"] is True
    assert rep["step_size"]["recommended_dt"] == recommended and rep["classification"] is None
    proc = run_cli("simulate", spec, "--out", tmp_path / "fixed", cache=cache)  # the spec's dt 1e-4
    assert proc.returncode == 1
    first = proc.stdout.splitlines()[0]
    assert first.startswith("c: funnel_violation") and "step-size failure" in first and "--dt auto" in first
    rep = json.loads((tmp_path / "fixed" / "report.json").read_text())
    # not a tolerance: below the spec's dt
    assert rep["classification"]["kind"] == "step_size" and rep["classification"]["holds_at"] < 1e-4
    bad = run_cli("simulate", spec, "--out", tmp_path / "bad", "--dt", "fast", cache=cache)
    assert bad.returncode == 2 and "neither a number of seconds nor 'auto'" in bad.stderr


@pytest.mark.parametrize("gain", ["derivative", "printed"])
def test_the_slopes_are_the_derivatives_of_J_eps(gain):
    import numpy as np

    from stlgen.verify.run_guard import observer_slope, task_slope
    from stlgen.verify.step_size import OBSERVER_CENTRE_SLOPE

    h = 1e-6
    e = np.array([-0.95, -0.7, -0.5, -0.3, -0.05])
    def task(e):  # J eps of the control funnel
        return -1 / (e * (1 + e)) * np.log(-(1 + e) / e)
    # derived: the central difference errs by h^2 |f'''| / 6 + 2 u |f| / h <= 5e-10 relative for h = 1e-6 at these e
    # (mpmath)
    assert task_slope(e) == pytest.approx((task(e + h) - task(e - h)) / (2 * h), rel=1e-6)
    assert task_slope(-0.5) == pytest.approx(TASK_CENTRE_SLOPE)
    J = (lambda e: 2 / (1 - e * e)) if gain == "derivative" else (lambda e: np.log(2 / (1 - e * e)))
    def obs(e):
        return J(e) * np.log((1 + e) / (1 - e))
    e = np.array([-0.9, -0.4, 0.0, 0.3, 0.8])
    # derived: as above (<= 1.4e-10 relative at these e)
    assert observer_slope(e, gain) == pytest.approx((obs(e + h) - obs(e - h)) / (2 * h), rel=1e-6, abs=1e-6)
    assert observer_slope(0.0, gain) == pytest.approx(OBSERVER_CENTRE_SLOPE[gain])


def test_same_way_needs_the_same_funnel_resolved_in_time():
    from stlgen.verify.diagnose import RunAt, same_way

    def failed(dt, t, agent="1", kind="task", estimated=None):
        return RunAt(dt, "funnel_violation", False, {"t": t, "agent": agent, "kind": kind, "estimated": estimated}, "")

    assert same_way(failed(1e-4, 0.660), failed(5e-5, 0.6656))
    assert not same_way(failed(1e-4, 0.94), failed(5e-5, 1.09))              # moves with the step
    assert not same_way(failed(1e-4, 0.66), failed(5e-5, 0.66, agent="2"))   # another agent, no design given
    assert not same_way(failed(1e-4, 0.66, "1", "observer", "4"), failed(5e-5, 0.66, "1", "observer", "5"))
    assert not same_way(failed(1e-2, 0.02, "3", "observer", "5"), failed(5e-3, 0.0175, "3", "observer", "5"))
    assert not same_way(failed(1e-4, 0.66), RunAt(5e-5, "ok", True, None, "holds"))
