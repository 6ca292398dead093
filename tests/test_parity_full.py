"""Parity at full length (README, "Performance"): the case study's 25,000 RK4 steps of dt = 1e-4, compiled C
against the sympy/numpy reference, at the tolerances the README states (7e-15 in x, 9e-15 in x_hat, 4e-12 in u).

The README gives one significant digit; measured on this machine (gcc 12.2, strict profile) the maxima are
7.11e-15 in x, 8.88e-15 in x_hat and 4.06e-12 in u, so each stated number is read as what it rounds from
(7e-15 covers [6.5e-15, 7.5e-15)): the bound is the stated value plus half a unit of its last digit."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from helpers import EXAMPLE

from stlgen.pipeline import compile_problem
from stlgen.reference import run_reference
from stlgen.simulate import run_compiled
from stlgen.spec import load_spec
from stlgen.verify import verify

#: the maxima over [0, 2.5] the README states, per signal (read from its Performance section), and half a unit of
#: their one significant digit
_STATED = re.search(r"max \|reference - C\| is ([0-9.e+-]+) in x, ([0-9.e+-]+) in x_hat, ([0-9.e+-]+) in u",
                    (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8"))
assert _STATED is not None, "the README states the full-length parity"
README_STATED = dict(zip(("x", "xhat", "u"), (float(v) for v in _STATED.groups()), strict=True))
README_TOLERANCE = {k: v + 0.5 * 10.0 ** np.floor(np.log10(v)) for k, v in README_STATED.items()}


@pytest.mark.slow
def test_case_study_full_length_parity_at_the_readme_tolerances(tmp_path):
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path)
    c_run = run_compiled(comp.design, comp.built)
    ref_run = run_reference(comp.design, progress=False)
    assert c_run.steps_done == ref_run.steps_done == 25000
    assert c_run.status == ref_run.status == "ok"
    assert verify(comp.design, c_run).satisfied and verify(comp.design, ref_run).satisfied
    measured = {name: max(float(np.max(np.abs(getattr(c_run, name)[k] - getattr(ref_run, name)[k])))
                          for k in getattr(c_run, name)) for name in README_TOLERANCE}
    print("max |C - reference| over 25,000 steps:", {k: f"{v:.3g}" for k, v in measured.items()})
    for name, tol in README_TOLERANCE.items():
        assert measured[name] <= tol, (name, measured[name], tol)
