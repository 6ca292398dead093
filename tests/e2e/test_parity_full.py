"""Parity at full length (README, "Performance"): the case study's 25,000 RK4 steps of dt = 1e-4, compiled C
against the sympy/numpy reference, within a tolerance derived on the problem itself (docs/numerics.md, "Parity
with the reference"), so that it holds on any x86-64 whatever its C library and numpy pick for exp, log, sin:

The two backends evaluate the same closed loop with different elementary functions (stlgen's own, within 1 ulp,
against numpy's, within a few ulp) and different association of some sums, i.e. per evaluation perturbations of a
few ulp of each transcendental result. How far such perturbations carry over 25,000 steps is measured by the
*sensitivity run*: the same C build with every transcendental result of every evaluation moved one ulp away from
zero (``-DSTLGEN_LIBM_NUDGE``), a coherent perturbation (the worst kind for accumulation). The tolerance is
PARITY_FACTOR times that run's deviation: 16 coherent ulp per transcendental, generous for perturbations of a few
ulp in directions that partly cancel (measured on an AVX2 machine: at most 3.0 times the deviation)."""
from __future__ import annotations

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.build import compile as build_compile
from stlgen.build.compile import build
from stlgen.codegen.flags import STRICT_FLAGS
from stlgen.pipeline import compile_problem
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify

# derived: 16 coherent ulp per transcendental against a few ulp that partly cancel (module docstring)
PARITY_FACTOR = 16.0
SIGNALS = ("x", "xhat", "u")


def _max_abs(a, b, name: str) -> float:
    return max(float(np.max(np.abs(getattr(a, name)[k] - getattr(b, name)[k]))) for k in getattr(a, name))


@pytest.mark.slow
def test_case_study_full_length_parity_within_the_derived_tolerance(tmp_path, monkeypatch):
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path)
    monkeypatch.setitem(build_compile.PROFILES, "strict-nudged", STRICT_FLAGS + ("-DSTLGEN_LIBM_NUDGE",))
    nudged = build(comp.code, profile="strict-nudged", cache_dir=tmp_path)
    c_run, nudged_run = run_compiled(comp.design, comp.built), run_compiled(comp.design, nudged)
    ref_run = run_reference(comp.design, progress=False)
    assert c_run.steps_done == nudged_run.steps_done == ref_run.steps_done == 25000
    assert c_run.status == nudged_run.status == ref_run.status == "ok"
    assert verify(comp.design, c_run).satisfied and verify(comp.design, ref_run).satisfied
    sensitivity = {name: _max_abs(c_run, nudged_run, name) for name in SIGNALS}
    measured = {name: _max_abs(c_run, ref_run, name) for name in SIGNALS}
    print("max |C - reference| over 25,000 steps:", {k: f"{v:.3g}" for k, v in measured.items()},
          "sensitivity run:", {k: f"{v:.3g}" for k, v in sensitivity.items()})
    for name in SIGNALS:
        # generous: the nudge must be felt (> 0) and stay small: the sensitivity run deviates by ~1e-14 (x) to ~3e-12
        # (u); 1e-9 catches a loop that amplifies one ulp without bound
        assert 0.0 < sensitivity[name] < 1e-9, (name, sensitivity[name])   # the nudge is felt, and stays small
        assert measured[name] <= PARITY_FACTOR * sensitivity[name], (name, measured[name], sensitivity[name])
