"""The time functions' exponentials kept by recurrence along the step (stlgen.codegen.time_recurrence,
docs/performance.md "Time functions: exponentials by recurrence"): the split is the original function bit for bit
when the exponentials are evaluated directly, and in a run the tasks' Gamma_psi(t) stays within the derived bound of
the directly evaluated one (the compiled right-hand side evaluates them directly at any t)."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.codegen.time_recurrence import ANCHOR_EVERY, time_recurrence
from stlgen.laws.closed_loop import casadi_rk4
from stlgen.laws.layout import initial_state
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.sim.disturbance import DisturbanceSource
from stlgen.spec.reader import load_spec

U = 2.0 ** -53


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    q = load_spec(EXAMPLE)
    q = dataclasses.replace(q, design=dataclasses.replace(q.design, observer_scope="all"))
    return compile_problem(q, cache_dir=tmp_path_factory.mktemp("recurrence"))


def _exps(f: ca.Function) -> int:
    return sum(f.instruction_id(j) == ca.OP_EXP for j in range(f.n_instructions()))


def _time_kernels(comp):
    return [k for k in comp.laws.kernels if k.time_function is not None]


def test_the_split_is_the_time_function_bit_for_bit(compiled):
    rng = np.random.default_rng(5)
    kernels = _time_kernels(compiled)
    assert kernels
    for k in kernels:
        tf = k.time_function
        split = time_recurrence(tf)
        assert split is not None and split.count >= 1, k.key
        # the exponentials taken are gone from the function: it calls exp that many times fewer
        assert _exps(tf) - _exps(split.function) == split.count, k.key
        for _ in range(20):
            p = rng.uniform(0.05, 4.0, tf.nnz_in(1))
            tv = float(rng.uniform(0.0, 20.0))
            direct = np.array(tf(tv, p)).ravel()
            composed = np.array(split.function(tv, p, split.exponentials(tv, p))).ravel()
            np.testing.assert_array_equal(composed, direct)
            s = float(rng.uniform(1e-5, 1e-2))
            step = np.array(split.exponentials(tv + s, p)).ravel()
            moved = np.array(split.exponentials(tv, p)).ravel() * np.array(split.factors(s, p)).ravel()
            np.testing.assert_allclose(moved, step, rtol=1e-13, atol=0)   # generous: exp(a + b) = exp(a) exp(b)


def _bound(split, t: float, p: np.ndarray, dt: float) -> float:
    """The derived bound on |Gamma_psi(recurrent E) - Gamma_psi(direct E)| at t (docs/performance.md): the relative
    error of every E is at most delta = ANCHOR_EVERY (eps_exp + u + |alpha h| 4u), eps_exp = 2u (stlgen's exp: at
    most 1 ulp, docs/numerics.md); propagated to first order by |dGamma/dE_k| |E_k|, the derivative taken at E
    and at E (1 +- delta) (the largest: a kink of fmin/fmax within reach), doubled for the second-order terms, plus
    8 ulp of Gamma for the operations after E (generous)."""
    e = np.array(split.exponentials(t, p)).ravel()
    alpha_h = np.abs(np.log(np.array(split.factors(dt, p)).ravel()))
    delta = ANCHOR_EVERY * (2 * U + U + alpha_h * 4 * U)
    e_sym = ca.SX.sym("E", split.count)
    jac = ca.Function("j", [e_sym], [ca.jacobian(split.function(t, p, e_sym), e_sym)])
    slope = np.max([np.abs(np.array(jac(e * (1 + s * delta))).ravel()) for s in (-1.0, 0.0, 1.0)], axis=0)
    value = float(np.array(split.function(t, p, e)).ravel()[0])
    return float(2.0 * np.sum(slope * np.abs(e) * delta) + 8 * np.spacing(abs(value)))


def test_a_run_keeps_gamma_within_the_derived_bound_of_the_direct_evaluation(compiled):
    comp = compiled
    dt, every = 1e-4, 7        # saved steps at every remainder modulo ANCHOR_EVERY
    r = run_compiled(comp.design, comp.built, dt=dt, t_end=0.35, save_every=every)
    assert r.status == "ok", r.status
    code, built = comp.code, comp.built
    lay = code.layout
    ffi, lib = built.ffi, built.lib

    def p(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    z0 = initial_state(comp.design)
    dz, u = np.zeros(lay.n_z), np.zeros(lay.n_u)
    diag, obs, work = np.zeros(3 * len(lay.tasks)), np.zeros(lay.n_obs), np.zeros(lay.work)
    out = ffi.new(f"{code.cname}_outcome *")
    w = np.zeros(lay.n_x)
    splits = {a: time_recurrence(comp.laws.of(a).task.time_function) for a in lay.tasks}
    params = {a: np.asarray(comp.laws.of(a).task_params, dtype=float) for a in lay.tasks}
    worst = 0.0
    for j, tv in enumerate(r.t):
        # Gamma_psi depends on t alone: the rhs at any state gives the directly evaluated one
        getattr(lib, f"{code.cname}_rhs")(float(tv), p(z0), p(w), p(dz), p(u), p(diag), p(obs), ffi.NULL, ffi.NULL,
                                          p(work), out)
        for n, a in enumerate(lay.tasks):
            split = splits[a]
            assert split is not None
            gap = abs(float(r.tightened_funnel[a][j]) - float(diag[3 * n + 2]))
            bound = _bound(split, float(tv), params[a], dt)
            assert gap <= bound, (a, float(tv), gap, bound)
            worst = max(worst, gap / bound)
    assert worst > 0.0   # the recurrence is in the loop: some value differs from the direct one


def test_a_run_is_casadis_own_rk4_of_the_closed_loop_to_rounding(compiled):
    """Every stage time's exponentials, the midpoint's included (which no saved value shows): the compiled run
    against the same closed loop integrated by CasADi's RK4 (mapaccum, exp evaluated directly at every stage
    time), the same disturbance. Tolerance 1e-10 on the states, generous: a midpoint exponential off by its step
    factor (exp(alpha h / 2) for exp(alpha h)) moves the states by 1e-6 and more within these steps."""
    comp = compiled
    dt, steps = 1e-4, 1500
    r = run_compiled(comp.design, comp.built, dt=dt, t_end=steps * dt, save_every=1)
    assert r.status == "ok", r.status
    lay = comp.code.layout
    src = DisturbanceSource(comp.problem.disturbance, comp.problem.agents)
    w = np.stack([src(k * dt, k, dt) for k in range(steps)])
    f = casadi_rk4(comp.laws, dt, steps)
    z = np.array(f(initial_state(comp.design), (np.arange(steps) * dt).reshape(1, -1), w.T))
    for a in lay.agents:
        off = lay.x_offset[a]
        ours = r.x[a][1:]
        theirs = z[off:off + ours.shape[1], :].T
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-10, err_msg=a)   # generous (docstring)


def test_a_batch_that_shares_its_parameters_evaluates_the_time_functions_once_with_the_same_bits(compiled):
    """Runs of the compiled-in parameters share their time functions (one run's, copied to every run); runs given
    their own parameter tables (here the same numbers) evaluate them run by run: the same bits."""
    comp = compiled
    seeds = [3, 4, 5]
    shared = run_compiled_batch(comp.design, comp.built, seeds, t_end=0.2, save_every=5)
    own = run_compiled_batch(comp.design, comp.built, seeds, t_end=0.2, save_every=5, parameters=[comp.laws] * 3)
    for a, b in zip(shared, own, strict=True):
        assert a.status == b.status == "ok"
        for agent in comp.code.layout.agents:
            np.testing.assert_array_equal(a.x[agent], b.x[agent])
        for task in comp.code.layout.tasks:
            np.testing.assert_array_equal(a.tightened_funnel[task], b.tightened_funnel[task])
