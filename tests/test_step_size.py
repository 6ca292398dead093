"""Numerics that do not pretend: the a-priori step-size guard (stlgen.step_size), the certified step
(stlgen.certify), the step-size / design classification of a violation (stlgen.diagnose), ``--dt auto``."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest

from helpers import EXAMPLE, ROOT
from stlgen.analysis import analyse
from stlgen.build import build
from stlgen.certify import certify_step_size, compare_runs, comparison_module
from stlgen.codegen import generate
from stlgen.design import design
from stlgen.diagnose import classify_violation
from stlgen.laws import build_laws
from stlgen.pipeline import Compiled, compile_problem
from stlgen.simulate import run_compiled
from stlgen.spec import load_spec, load_spec_text
from stlgen.step_size import TASK_CENTRE_SLOPE, guard_step_size, nice_floor
from stlgen.verify import verify

# Three single integrators x' = u, each with two conjuncts whose smooth sup (smoothness 2) leaves little above
# ln(2)/2: Gamma_psi narrows to ~0.012 by t = 1.5, the stiffness grows to ~1e5 1/s. The funnels are given
# explicitly so that the property does not hang on the tuning defaults.
_FUNNELS = {1: (0.8991, 4.2557), 2: (0.4969, 2.7605), 3: (3.727, 6.2671)}
STIFF = """
name: stiff_funnels
models:
  single: {state: [p1, p2], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: 1, model: single, initial_state: [0.0, 0.5],
     task: "F[0,1]( norm(x[1] - [0, 0]) <= 2 & norm(x[1] - [1.8, 0]) <= 2 )"}
  - {id: 2, model: single, initial_state: [1.0, 2.0],
     task: "F[0,1]( norm(x[2] - [0, 3]) <= 2 & norm(x[2] - [1.8, 3]) <= 2 )"}
  - {id: 3, model: single, initial_state: [3.0, 0.5],
     task: "F[0,1]( norm(x[3] - [3, 2]) <= 2 & norm(x[3] - [3, 3.8]) <= 2 )"}
communication: [[1, 2], [2, 3]]
disturbance: {kind: uniform, bound: 0.5, seed: 1, hold: null}
simulation: {t_end: 1.5, dt: 1.0e-4, save_every: 10}
design:
  smoothness: 2
  tasks:
""" + "".join(f"    {a}: {{rho_max: 0.3767, t_star: 1, margin: 0.0075, conjuncts: "
              f"[{{gamma0: {g0}, gamma_inf: 0.3579, decay: {k}}}, {{gamma0: {g0}, gamma_inf: 0.3579, decay: {k}}}]}}\n"
              for a, (g0, k) in _FUNNELS.items())


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def stiff(cache):
    return compile_problem(load_spec_text(STIFF, "stiff.yaml"), cache_dir=cache)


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
    assert not guard.ok and guard.limit < 5e-5
    worst = guard.binding
    assert worst.kind == "task" and worst.agent == "3"
    # the bound is the formula of the module docstring: (J eps)' at the centre x gain / Gamma_psi^2 at its minimum
    td = stiff.design.tasks["3"]
    gamma = td.tightened_funnel([0.0, 0.75, 1.5], stiff.design.error_bounds)
    assert worst.width == pytest.approx(min(gamma), rel=1e-3) and worst.time == pytest.approx(1.5)
    assert worst.stiffness == pytest.approx(TASK_CENTRE_SLOPE * worst.gain / worst.width**2, rel=1e-9)
    assert 0.5 < worst.gain <= 1.0 + 1e-6  # unit-gradient norms, g = I
    assert guard.suggested_dt == nice_floor(guard.limit) < 1e-4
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
    assert estimate == pytest.approx(cert.attempts[-1].error_estimate, rel=1e-9)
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
    assert verdict.kind == "step_size" and verdict.holds_at is not None and verdict.holds_at <= 2.5e-4
    assert [r.dt for r in verdict.runs][:3] == [1e-3, 5e-4, 2.5e-4]
    assert verdict.runs[-1].holds and not any(r.holds for r in verdict.runs[:-1])
    assert verdict.message.startswith(f"step-size failure: funnel left at t = {result.violation['t']:.4g} with dt = 0.001")
    assert f"holds at dt = {verdict.holds_at:g}" in verdict.message
