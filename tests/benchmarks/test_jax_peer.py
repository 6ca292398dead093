"""The JAX peer of ``benchmarks/montecarlo_jax.py`` does the compiled loop's work: its translation of CasADi SX into
jax.numpy evaluates every operation as CasADi does, its disturbance draws are stlgen's, and its case-study
trajectory (Section 5) follows the compiled simulation's. Skipped where jax is not installed (``pip install
".[bench]"``; CI does not install it)."""
from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

pytest.importorskip("jax", reason="jax is not installed (the `bench` extra): the JAX peer is a benchmark only")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import jax_peer  # noqa: E402

from stlgen.rng import run_seed, uniform_draw  # noqa: E402


def test_every_translated_operation_evaluates_as_casadi_does():
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 3)
    a, b = x[0], y[0]
    exprs = [-a, ca.exp(a), ca.log(ca.fabs(a) + 1), ca.sqrt(ca.fabs(b)), a**2, 2 * a, ca.sin(a), ca.cos(b), ca.tan(a),
             ca.asin(a / 4), ca.acos(b / 4), ca.atan(a), ca.floor(a), ca.ceil(b), ca.sign(a), ca.erf(a), 1 / b,
             ca.sinh(a), ca.cosh(b), ca.tanh(a), ca.asinh(a), ca.acosh(ca.fabs(b) + 1), ca.atanh(a / 4),
             ca.log1p(ca.fabs(a)), ca.expm1(a), a + b, a - b, a * b, a / b, ca.fabs(a) ** b, a**3, a < b, a <= b,
             a == b, ca.logic_and(a < 0, b < 0), ca.logic_or(a < 0, b < 0), ca.logic_not(a < b), ca.fmod(a, b),
             ca.copysign(a, b), ca.if_else(a < b, x[1] * y[1], 0), ca.fmin(a, b), ca.fmax(a, b), ca.atan2(a, b),
             ca.hypot(a, b), x[2] * ca.exp(-y[2]) + ca.sin(x[1] - y[2])]
    f = ca.Function("ops", [x, y], [ca.vertcat(*exprs), x[1] - y[1]])
    evaluate = jax_peer.jax_function(f)
    rng = np.random.default_rng(3)
    for _ in range(20):
        xv, yv = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        xv[0] = yv[0] if rng.random() < 0.2 else xv[0]
        got = [np.asarray(o) for o in evaluate(xv, yv)]
        want = [np.array(o).reshape(-1) for o in f(xv, yv)]
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            # generous: each output is one or a few operations and XLA's functions differ from glibc's by a few ulp
            # (2.2e-16 each); 1e-13 relative is ~450 ulp, atol 1e-14 for outputs near 0; a mistranslated operation is
            # off at order 1
            np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-14)


def test_disturbance_draws_are_stlgen_draws():
    import jax.numpy as jnp

    for k in (0, 1, 77):
        seed = run_seed(0, k)
        for step in (0, 1, 24999, 2**40 + 3):
            got = np.asarray(jax_peer.uniform_draw(jnp.uint64(seed), jnp.int64(step), 10, 6.0))
            np.testing.assert_array_equal(got, uniform_draw(seed, step, 10, 6.0))


def test_case_study_trajectory_follows_the_compiled_loop():
    from stlgen.pipeline import compile_problem
    from stlgen.spec.reader import load_spec

    comp = compile_problem(load_spec(ROOT / "examples" / "zaccherini2025.yaml"), profile="strict")
    diff = jax_peer.trajectory_difference({"strict": comp}, [run_seed(0, 0), run_seed(0, 5)], 300, 100)
    # generous: rounding only (XLA's exp/log/tanh are not glibc's); a wrong law is off by > 1e-6
    assert diff["strict"] < 1e-11


def test_a_disturbance_the_peer_cannot_draw_is_refused_by_name():
    from stlgen.problem.disturbance import Disturbance

    for d in (Disturbance("sinusoidal", 1.0, 0), Disturbance("uniform", 6.0, 1, hold=0.01)):
        with pytest.raises(ValueError, match=d.kind):
            jax_peer.build_jax_peer(None, 1e-4, d)
