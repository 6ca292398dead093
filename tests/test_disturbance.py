"""Disturbance kinds: the C simulation and the Python source apply the same w (tests guard: simulation)."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from stlgen.analysis import analyse
from stlgen.build import build
from stlgen.codegen import generate
from stlgen.design import design
from stlgen.disturbance import DisturbanceSource
from stlgen.laws import build_laws
from stlgen.model import Disturbance
from stlgen.reference import run_reference
from stlgen.simulate import run_compiled

from helpers import case_study


def _expression_disturbance():
    t = ca.SX.sym("t")
    return Disturbance("expression", expressions={
        "2": ca.Function("w2", [t], [ca.vertcat(0.5 * ca.sin(3 * t), -0.2 * ca.cos(t))]),
        "4": ca.Function("w4", [t], [ca.vertcat(0.3 * t, 0.1)]),
    })


@pytest.mark.parametrize("dist", [
    Disturbance("sinusoidal", 2.0, frequency=7.0),
    Disturbance("uniform", 6.0, seed=11, hold=0.0025),
    _expression_disturbance(),
], ids=["sinusoidal", "uniform-hold", "expression"])
def test_c_and_python_apply_the_same_disturbance(dist, tmp_path):
    p = dataclasses.replace(case_study(), disturbance=dist)
    d = design(p, analyse(p))
    built = build(generate(build_laws(d)), cache_dir=tmp_path)
    ffi, lib = built.ffi, built.lib
    fn = getattr(lib, f"{built.code.cname}_disturbance")
    src = DisturbanceSource(dist, p.agents)
    dt = 1e-4
    for step in (0, 1, 24, 25, 26, 999, 12345):
        for t in (step * dt, step * dt + dt / 2):
            w = np.zeros(10)
            fn(t, step, dt, dist.seed, ffi.cast("double *", ffi.from_buffer(w)))
            assert np.array_equal(w, src(t, step, dt)), (step, t)
    if dist.kind == "uniform":  # held over 25 steps of 1e-4
        a, b = src(0.0, 0, dt), src(24 * dt, 24, dt)
        assert np.array_equal(a, b) and not np.array_equal(a, src(25 * dt, 25, dt))
    # and the closed loops agree under it
    res_c = run_compiled(d, built, t_end=0.02)
    res_r = run_reference(d, t_end=0.02, progress=False)
    assert res_c.ok and res_r.ok
    for a in res_c.x:
        assert np.max(np.abs(res_c.x[a] - res_r.x[a])) < 1e-10
        assert np.array_equal(res_c.w[a], res_r.w[a])
