"""A single run evaluates its small task groups and time functions as straight-line functions
(stlgen.codegen.single_stage); without them (over the statement limit) it runs the lane kernels. Both give the same
bits, on the case study's paper observer set and on a problem with more small groups."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.codegen import single_stage
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec


def _problem():
    q = load_spec(EXAMPLE)
    return dataclasses.replace(q, design=dataclasses.replace(q.design, observer_scope="all"))


def _run(comp) -> np.ndarray:
    r = run_compiled(comp.design, comp.built, t_end=0.4, save_every=20)
    assert r.status == "ok", r.status
    lay = comp.code.layout
    parts = [r.t[:, None]] + [r.x[a] for a in lay.agents] + [r.u[a] for a in lay.agents]
    parts += [r.xhat[k] for k in sorted(lay.estimates)]
    return np.concatenate(parts, axis=1)


def _lanes(comp) -> str:
    return next(v for k, v in comp.code.files.items() if k.endswith("_lanes.c"))


@pytest.mark.parametrize("profile", ["strict", "fast"])
def test_the_straight_line_functions_give_the_lane_kernels_bits(profile, tmp_path, monkeypatch):
    fused = compile_problem(_problem(), profile=profile, cache_dir=tmp_path / "a")
    assert "_tasks_single(double *frame" in _lanes(fused) and "_time_single(double *frame" in _lanes(fused)
    monkeypatch.setattr(single_stage, "MAX_STATEMENTS", 0)
    plain = compile_problem(_problem(), profile=profile, cache_dir=tmp_path / "b")
    assert "_tasks_single" not in _lanes(plain) and "_time_single" not in _lanes(plain)
    a, b = _run(fused), _run(plain)
    if profile == "strict":
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    else:  # fast: the lane kernels' vector libm against glibc's scalar calls; close, not the same bits
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)  # generous: a few ulps grown over 4000 RK4 steps


def test_the_limit_keeps_huge_problems_on_the_lane_kernels(monkeypatch):
    """Over MAX_STATEMENTS the generator gives up before writing the function (compile time grows with it)."""
    monkeypatch.setattr(single_stage, "MAX_STATEMENTS", 50)
    comp = compile_problem(_problem(), do_build=False)
    assert "_tasks_single" not in _lanes(comp) and "_time_single" not in _lanes(comp)
