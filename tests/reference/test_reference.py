"""The sympy/numpy reference backend against the CasADi laws, the CasADi stacked closed loop and the generated C.

The reference derives the laws on its own (sympy, ``sympy.diff``); these tests are the parity evidence:
per-agent functions at admissible random points (1e-10 relative), the stacked right-hand side, short closed-loop
runs against the compiled simulation (1e-8), bitwise disturbance draws, and the same stop on a funnel violation.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import math

import casadi as ca
import numpy as np
import pytest
import sympy as sp

import stlgen.reference.agent as reference_agent
import stlgen.reference.observer as reference_observer
import stlgen.reference.predicates as reference_sympy
import stlgen.reference.simulate as reference
import stlgen.reference.task as reference_task
from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design as make_design
from stlgen.laws.closed_loop import stacked_rhs
from stlgen.laws.kernels import build_laws
from stlgen.laws.layout import initial_state, make_layout, observer_layout, task_roles
from stlgen.problem.agent import make_agent
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.options import DesignOptions, ObserverOptions
from stlgen.problem.problem import Problem, Task
from stlgen.reference.simulate import ReferenceLaws, casadi_to_sympy, literal_sympy, run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.sim.disturbance import DisturbanceSource

# generous: one evaluation of a law in both backends is the same arithmetic up to numpy's libm (a few ulp) and the
# association of some sums; funnel terms (1/rho, ln((1+e)/(1-e)) near |e| = 1) amplify that by up to ~1e2, ~1e-13
# relative; 1e-10 guards against a wrong law, off at order 1
RTOL = 1e-10


# ----------------------------------------------------------------------------------------------------------
# The paper's case study through the Python API (Section 5)
# ----------------------------------------------------------------------------------------------------------
def case_study() -> Problem:
    agents = []
    x0s = {"1": [-4, 5], "2": [-6, -2], "3": [0, -5], "4": [6, -3], "5": [5, 4]}
    for i in "12345":
        x = ca.SX.sym("x", 2)
        f = [x[0] + 2 * x[1] + 0.6 * ca.atan(x[0]) + 0.3 * ca.tanh(0.8 * x[1]),
             3 * x[0] + 4 * x[1] + 0.5 * ca.sin(0.7 * x[0] + 0.2 * x[1]) + 0.4 * ca.atan(0.5 * x[1])]
        g = [[ca.cos(0.5 * x[1]), -ca.sin(0.5 * x[1])], [ca.sin(0.5 * x[1]), ca.cos(0.5 * x[1])]]
        agents.append(make_agent(i, f, g, x, x0s[i], ("p1", "p2"), "paper"))

    def n(a, b, c):
        return stl.near(a, b, c, squared=True, dimension=2)

    tasks = [Task("1", stl.always(1, 2, stl.ball("1", [0, 2], 7), n("1", "2", 26.75), n("1", "3", 70.05))),
             Task("2", stl.always(1, 2, n("2", "3", 26.75), n("2", "4", 70.05), n("2", "5", 70.05))),
             Task("3", stl.always(1, 2, stl.ball("3", [-1.175, -1.618], 7, squared=True))),
             Task("4", stl.always(1, 2, n("4", "5", 26.75))),
             Task("5", stl.always(1, 2, stl.ball("5", [1.9, 0.618], 7, squared=True)))]
    return Problem("zaccherini2025", tuple(agents), (("1", "2"), ("1", "3"), ("2", "3"), ("3", "4"), ("4", "5")),
                   tuple(tasks))


def case_study_est(scale: float = 0.5, **replace) -> Problem:
    """The case study with initial estimates off by ``scale`` and the paper's disturbance |w| <= 6."""
    p = case_study()
    an = analyse(p)
    est = {}
    k = 0
    for i in p.agent_ids:
        for r in an.estimates[i]:
            x = np.array(p.agent(r).initial_state)
            off = scale * np.array([np.cos(1.3 * k + 0.4), np.sin(1.3 * k + 0.4)])
            est[(i, r)] = tuple(float(v) for v in np.round(x + off, 2))
            k += 1
    fields = {"initial_estimates": est, "disturbance": Disturbance("uniform", 6.0, 1)}
    fields.update(replace)
    return dataclasses.replace(p, **fields)


def forms_problem() -> Problem:
    """The case study with every predicate form and tightening kind in agents 1's and 2's tasks (design not strict)."""
    p = case_study_est(0.5)
    a, b = ca.SX.sym("a", 2), ca.SX.sym("b", 2)
    gen = stl.Predicate(stl.General(("2", "5"), ca.Function("P", [a, b], [30 - ca.sumsqr(a - b) + 0.1 * ca.sin(a[0])]),
                                    "30 - |x2 - x5|^2 + 0.1 sin(x2_1)", lipschitz=20.0))
    t2 = Task("2", stl.always(1, 2, stl.near("2", "3", 26.75, dimension=2),
                              stl.linear({"2": [1.0, 0.5], "4": [-0.3, 0.2]}, 15.0),
                              stl.negate(stl.near("2", "4", 1.0, dimension=2)),
                              stl.negate(stl.ball("2", [30.0, 30.0], 5.0)),
                              gen))
    t1 = Task("1", stl.always(1, 2, stl.ball("1", [0, 2], 7),
                              stl.near("1", "2", 26.75, squared=False, offset=[0.5, -0.5])))
    tasks = tuple(t2 if t.agent == "2" else (t1 if t.agent == "1" else t) for t in p.tasks)
    return dataclasses.replace(p, tasks=tasks)


@pytest.fixture(scope="module")
def cs():
    p = case_study_est(0.5)
    d = make_design(p, analyse(p))
    laws = build_laws(d)
    return d, laws, ReferenceLaws(d)


@pytest.fixture(scope="module")
def built(cs, tmp_path_factory):
    _d, laws, _r = cs
    return build(generate(laws), cache_dir=tmp_path_factory.mktemp("c"))


@pytest.fixture(scope="module")
def trajectory(cs, built):
    """A full compiled run of the case study: admissible closed-loop states at every time in [0, 2.5]."""
    d, _laws, _r = cs
    res = run_compiled(d, built, save_every=50)
    assert res.ok
    z = np.concatenate([res.x[a] for a in d.problem.agent_ids]
                       + [res.xhat[k] for k in make_layout(d).estimates], axis=1)
    return res.t, z


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    assert a.shape == b.shape
    if a.size == 0:
        return 0.0
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


def _np(v) -> np.ndarray:
    return np.array(v, dtype=float).ravel()


def _sample_points(trajectory, lay, rng, count):
    """(t, z): half near the initial state at t in [0, 2.5], half near the compiled trajectory."""
    times, zs = trajectory
    pts = []
    for k in range(count):
        if k % 2 == 0:
            t = float(rng.uniform(0.0, 2.5))
            z = zs[0] + rng.normal(0.0, 0.05, zs.shape[1])
        else:
            j = int(rng.integers(0, len(times)))
            t = float(max(0.0, times[j] + rng.uniform(-2e-3, 2e-3)))
            z = zs[j] + rng.normal(0.0, 1e-3, zs.shape[1])
            z[lay.n_x:] = zs[j, lay.n_x:] + rng.normal(0.0, 1e-4, zs.shape[1] - lay.n_x)
        pts.append((t, z))
    return pts


# ----------------------------------------------------------------------------------------------------------
# (a) per function, reference vs the CasADi kernels
# ----------------------------------------------------------------------------------------------------------
def _observer_args(d, lay, i, z):
    an = d.analysis
    own, peers, relays = [], [], []
    for r in an.estimates[i]:
        n = d.problem.agent(r).n
        inp = an.estimator_inputs[(i, r)]
        own += list(z[lay.estimates[(i, r)]:lay.estimates[(i, r)] + n])
        for peer in inp.peers:
            peers += list(z[lay.estimates[(peer, r)]:lay.estimates[(peer, r)] + n])
        for _l in inp.relays:
            relays += list(z[lay.x_offset[r]:lay.x_offset[r] + n])
    return np.array(own), np.array(peers), np.array(relays)


def _task_args(d, lay, i, z):
    comm, est = task_roles(d, i)
    n_of = {a.id: a.n for a in d.problem.agents}
    x_own = z[lay.x_offset[i]:lay.x_offset[i] + n_of[i]]
    nb = [z[lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in comm[1:]]
    es = [z[lay.estimates[(i, a)]:lay.estimates[(i, a)] + n_of[a]] for a in est]
    def cat(parts):
        return np.concatenate(parts) if parts else np.zeros(0)
    return np.array(x_own), cat(nb), cat(es)


def test_observer_matches_casadi(cs, trajectory):
    d, laws, ref = cs
    lay = make_layout(d)
    rng = np.random.default_rng(1)
    for al in laws.agents:
        if al.observer is None:
            continue
        i = al.agent
        checked = 0
        for t, z in _sample_points(trajectory, lay, rng, 60):
            own, peers, relays = _observer_args(d, lay, i, z)
            dot_c, e_c = (_np(v) for v in al.observer.function(t, own, peers, relays, al.observer_params))
            if not np.all(np.abs(e_c) < 1.0):
                continue  # outside the observer funnel
            dot_r, e_r = ref.observer(i, t, own, peers, relays)
            assert _rel(e_r, e_c) < RTOL, (i, t)
            assert _rel(dot_r, dot_c) < RTOL, (i, t)
            checked += 1
        assert checked >= 25, (i, checked)


@pytest.mark.parametrize("gain", ["derivative", "printed"])
def test_observer_gain_matches_casadi(trajectory, gain):
    """Both gains J(e) of eq. (observer dynamics): the default (derivative) and the paper's printed ln(2/(1-e^2))."""
    opts = DesignOptions(observer=ObserverOptions(gain=gain))
    p = case_study_est(0.5, design=opts)
    d = make_design(p, analyse(p))
    assert d.gain == gain
    laws, ref, lay = build_laws(d), ReferenceLaws(d), make_layout(d)
    rng = np.random.default_rng(2)
    checked = 0
    for al in laws.agents:
        if al.observer is None:
            continue
        for t, z in _sample_points(trajectory, lay, rng, 20):
            own, peers, relays = _observer_args(d, lay, al.agent, z)
            dot_c, e_c = (_np(v) for v in al.observer.function(t, own, peers, relays, al.observer_params))
            if not np.all(np.abs(e_c) < 1.0):
                continue
            dot_r, _e = ref.observer(al.agent, t, own, peers, relays)
            assert _rel(dot_r, dot_c) < RTOL
            checked += 1
    assert checked >= 30


def test_task_terms_match_casadi(cs, trajectory):
    d, laws, ref = cs
    lay = make_layout(d)
    rng = np.random.default_rng(3)
    for al in laws.agents:
        if al.task is None:
            continue
        i = al.agent
        checked = 0
        for t, z in _sample_points(trajectory, lay, rng, 60):
            x_own, nb, est = _task_args(d, lay, i, z)
            terms_c, e_c, rho_c, gam_c = (_np(v) for v in al.task.function(t, x_own, nb, est, al.task_params))
            if not (-1.0 < e_c[0] < 0.0):
                continue  # outside the control funnel
            terms_r, e_r, rho_r, gam_r = ref.task_terms(i, t, x_own, nb, est)
            assert _rel(e_r, e_c) < RTOL, (i, t)
            assert _rel(rho_r, rho_c) < RTOL, (i, t)
            assert _rel(gam_r, gam_c) < RTOL, (i, t)
            assert _rel(terms_r, terms_c) < RTOL, (i, t, terms_r, terms_c)
            checked += 1
        assert checked >= 25, (i, checked)


def test_input_and_plant_match_casadi(cs):
    d, laws, ref = cs
    rng = np.random.default_rng(4)
    for al in laws.agents:
        a = d.problem.agent(al.agent)
        n_src = len(d.analysis.term_sources[al.agent])
        for _ in range(50):
            x = np.array(a.initial_state) + rng.normal(0.0, 2.0, a.n)
            terms = rng.normal(0.0, 50.0, a.n * n_src)
            u_c = _np(al.input.function(x, terms))
            u_r = ref.input(al.agent, x, terms)
            assert _rel(u_r, u_c) < RTOL
            u = rng.normal(0.0, 100.0, a.m)
            w = rng.uniform(-6.0, 6.0, a.n)
            assert _rel(ref.plant(al.agent, x, u, w), _np(al.plant.function(x, u, w))) < RTOL


def test_every_predicate_form_and_tightening_matches_casadi():
    p = forms_problem()
    d = make_design(p, analyse(p), strict=False)
    kinds = {c.tightening.kind for td in d.tasks.values() for c in td.conjuncts}
    assert kinds == {"none", "lipschitz", "radius_squared_outside"}
    laws, ref, lay = build_laws(d), ReferenceLaws(d), make_layout(d)
    z0 = initial_state(d)
    rng = np.random.default_rng(5)
    inside = 0
    for i in ("1", "2"):
        al = laws.of(i)
        for _ in range(50):
            t = float(rng.uniform(0.0, 2.5))
            z = z0 + rng.normal(0.0, 1.0, z0.size)
            x_own, nb, est = _task_args(d, lay, i, z)
            terms_c, e_c, rho_c, gam_c = (_np(v) for v in al.task.function(t, x_own, nb, est, al.task_params))
            terms_r, e_r, rho_r, gam_r = ref.task_terms(i, t, x_own, nb, est)
            assert _rel(rho_r, rho_c) < RTOL and _rel(gam_r, gam_c) < RTOL and _rel(e_r, e_c) < RTOL
            if -1.0 < e_c[0] < 0.0:
                assert _rel(terms_r, terms_c) < RTOL
                inside += 1
            else:  # outside the funnel both give the same non-finite terms
                assert np.array_equal(np.isfinite(terms_r), np.isfinite(terms_c))
    assert inside >= 20


# ----------------------------------------------------------------------------------------------------------
# (b) the stacked right-hand side
# ----------------------------------------------------------------------------------------------------------
def test_rhs_matches_casadi_stacked(cs, trajectory):
    d, laws, ref = cs
    lay = make_layout(d)
    f = stacked_rhs(laws)
    rng = np.random.default_rng(6)
    checked = 0
    for t, z in _sample_points(trajectory, lay, rng, 40):
        w = rng.uniform(-6.0, 6.0, lay.n_x)
        dz_c, u_c, e_c = (_np(v) for v in f(t, z, w))
        if not np.all(np.isfinite(dz_c)):
            continue
        dz_r, u_r, diag_r, obs_r = ref.rhs(t, z, w)
        assert _rel(dz_r, dz_c) < RTOL
        assert _rel(u_r, u_c) < RTOL
        assert _rel(diag_r[0::3], e_c) < RTOL
        assert obs_r.shape == (lay.n_obs,) and diag_r.shape == (3 * len(lay.tasks),)
        checked += 1
    assert checked >= 15


# ----------------------------------------------------------------------------------------------------------
# (c) short closed-loop parity with the compiled simulation
# ----------------------------------------------------------------------------------------------------------
def _max_diff(a, b) -> float:
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in a)


@pytest.mark.parametrize("method", ["rk4", "rk2", "euler"])
def test_closed_loop_parity_with_c(cs, built, method):
    d, _laws, ref = cs
    kw = dict(t_end=0.05 if method == "rk4" else 0.01, dt=1e-4, save_every=5 if method == "rk4" else 7,
              method=method)
    c = run_compiled(d, built, **kw)
    r = run_reference(d, progress=False, laws=ref, **kw)
    assert c.status == r.status == "ok"
    assert r.backend == "reference" and r.steps_done == c.steps_done == r.steps
    np.testing.assert_array_equal(r.t, c.t)
    for a in c.w:
        np.testing.assert_array_equal(r.w[a], c.w[a])
    # generous: per evaluation the backends differ by a few ulp (RTOL above); over 500 (rk4) or 100 steps that stays far
    # below 1e-8 (the full case study's 25,000 steps: ~1e-13 in x, test_parity_full); a wrong law is off by much more
    assert _max_diff(r.x, c.x) < 1e-8
    assert _max_diff(r.xhat, c.xhat) < 1e-8  # generous: as for x
    assert _max_diff(r.u, c.u) < 1e-8  # generous: as for x
    assert _max_diff(r.e, c.e) < 1e-8  # generous: as for x
    assert _max_diff(r.observer_error, c.observer_error) < 1e-8  # generous: as for x
    assert _max_diff(r.tightened_funnel, c.tightened_funnel) < 1e-8  # generous: as for x
    assert set(r.report()) == set(c.report())


def test_forms_problem_closed_loop_parity(tmp_path):
    p = forms_problem()
    d = make_design(p, analyse(p), strict=False)
    laws = build_laws(d)
    c = run_compiled(d, build(generate(laws), cache_dir=tmp_path), t_end=0.01, dt=1e-4, save_every=1)
    r = run_reference(d, t_end=0.01, dt=1e-4, save_every=1, progress=False)
    assert r.status == c.status and r.steps_done == c.steps_done and r.t.size == c.t.size
    if c.violation is not None:
        assert {k: v for k, v in r.violation.items() if k not in ("value", "message")} == \
            {k: v for k, v in c.violation.items() if k not in ("value", "message")}
    # generous: as in test_closed_loop_parity_with_c (100 steps)
    assert _max_diff(r.x, c.x) < 1e-8 and _max_diff(r.xhat, c.xhat) < 1e-8 and _max_diff(r.u, c.u) < 1e-8


# ----------------------------------------------------------------------------------------------------------
# (d) the disturbance draws, bitwise
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("hold", [None, 1e-3, 3.7e-3])
def test_disturbance_bitwise_equal_to_c(tmp_path, hold):
    p = case_study_est(0.5, disturbance=Disturbance("uniform", 6.0, 7, hold=hold))
    d = make_design(p, analyse(p))
    b = build(generate(build_laws(d)), cache_dir=tmp_path)
    lib, ffi = b.lib, b.ffi
    fn = getattr(lib, f"{b.code.cname}_disturbance")
    n = make_layout(d).n_w
    buf = np.zeros(n)
    ptr = ffi.cast("double *", ffi.from_buffer(buf))
    dt = 1e-4
    for seed in (0, 7, 123456789, 2**63 - 1):
        src = DisturbanceSource(p.disturbance, p.agents, seed=seed)
        for step in (0, 1, 2, 9, 10, 11, 36, 37, 38, 999, 1000, 24999):
            for t in (step * dt, step * dt + 0.5 * dt, step * dt + dt):
                fn(t, step, dt, seed, ptr)
                ours = src(t, step, dt)
                assert ours.tobytes() == buf.tobytes(), (seed, step, hold)
                assert np.all(np.abs(ours) <= 6.0)


# ----------------------------------------------------------------------------------------------------------
# (e) a too large step: the reference stops like the C, naming the agent, without NaN
# ----------------------------------------------------------------------------------------------------------
def test_large_step_stops_with_funnel_violation(cs, built):
    d, _laws, ref = cs
    r = run_reference(d, dt=1e-2, t_end=2.5, progress=False, laws=ref)
    assert r.status == "funnel_violation"
    assert r.violation["agent"] in d.problem.agent_ids
    assert r.violation["kind"] in ("task", "observer")
    assert r.steps_done < r.steps
    for group in (r.x, r.u, r.w, r.xhat, r.e, r.observer_error, r.robustness_estimated, r.tightened_funnel):
        for v in group.values():
            assert np.all(np.isfinite(v))
    c = run_compiled(d, built, dt=1e-2, t_end=2.5)
    assert c.status == r.status and c.steps_done == r.steps_done and c.t.size == r.t.size
    same = ("t", "agent", "kind", "estimated", "component")
    assert {k: r.violation.get(k) for k in same} == {k: c.violation.get(k) for k in same}


def test_progress_bar_on_stderr(cs, capsys):
    d, _laws, ref = cs
    r = run_reference(d, t_end=2e-3, dt=1e-4, laws=ref)
    assert r.ok and r.t.size == 3
    err = capsys.readouterr().err
    assert "reference" in err and "20/20" in err


def test_bad_arguments(cs):
    d, _laws, ref = cs
    from stlgen.errors import SimulationError
    with pytest.raises(SimulationError):
        run_reference(d, method="leapfrog", progress=False, laws=ref)
    with pytest.raises(SimulationError):
        run_reference(d, dt=-1.0, progress=False, laws=ref)


# ----------------------------------------------------------------------------------------------------------
# The CasADi -> sympy walker and the predicate forms
# ----------------------------------------------------------------------------------------------------------
def test_casadi_to_sympy_covers_the_scalar_opcodes():
    x = ca.SX.sym("x", 3)
    exprs = [x[0] + x[1], x[0] - x[1], x[0] * x[1], x[0] / x[1], -x[0], ca.sin(x[0]), ca.cos(x[1]), ca.tan(x[2]),
             ca.atan(x[0]), ca.tanh(x[1]), ca.exp(x[2]), ca.log(x[1]), ca.sqrt(x[1]), x[0] ** 2, x[1] ** x[2],
             x[1] ** 2.5, ca.fabs(x[0]), ca.fmin(x[0], x[1]), ca.fmax(x[0], x[1]), ca.atan2(x[0], x[1]),
             ca.asin(x[2] / 4), ca.acos(x[2] / 4), ca.sinh(x[0]), ca.cosh(x[0]), 2 * x[0], 1 / x[1],
             ca.asinh(x[0]), ca.atanh(x[2] / 4), ca.acosh(x[1] + 1), ca.erf(x[0]), ca.sign(x[0]),
             ca.floor(x[2]), ca.ceil(x[2]), ca.if_else(x[0] < x[1], x[2], 0), ca.log1p(x[1]), ca.expm1(x[0]),
             ca.hypot(x[0], x[1]), x[0] <= x[1], x[0] == x[1], x[0] != x[1], ca.logic_and(x[0] < 0, x[1] > 0),
             ca.logic_or(x[0] < 0, x[1] > 0), ca.logic_not(x[0] < 0), 0.1 * x[0] + 1.0 / 3.0]
    f = ca.Function("ops", [x], [ca.vertcat(*exprs)])
    s = sp.symbols("a b c", real=True)
    out, = casadi_to_sympy(f, [list(s)])
    ops = {f.instruction_id(k) for k in range(f.n_instructions())}
    assert {ca.OP_SQ, ca.OP_TWICE, ca.OP_CONSTPOW, ca.OP_POW, ca.OP_INV} & ops
    num = sp.lambdify(s, list(out), "numpy")
    rng = np.random.default_rng(7)
    for _ in range(20):
        v = np.array([rng.uniform(-2, 2), rng.uniform(0.2, 3), rng.uniform(-3, 3)])
        # generous: each output is one or two operations, numpy's libm against glibc's (a few ulp, 2.2e-16 each): 1e-13
        # is ~450 ulp, atol 1e-14 for outputs near 0; a wrong translation is off at order 1
        np.testing.assert_allclose(np.array(num(*v), dtype=float), _np(f(v)), rtol=1e-13, atol=1e-14)


def test_casadi_to_sympy_matrix_outputs_and_mx():
    x = ca.MX.sym("x", 2)
    f = ca.Function("g", [x], [ca.vertcat(ca.horzcat(ca.cos(x[1]), 0), ca.horzcat(ca.sin(x[0]), 1))])
    s = sp.symbols("p q", real=True)
    g, = casadi_to_sympy(f, [list(s)])
    assert g.shape == (2, 2)
    v = np.array([0.3, -1.2])
    # derived: every entry is 0, 1 or one cos / sin call, <= 1 ulp on each side: <= 2 ulp = 4.4e-16 relative < 1e-15
    np.testing.assert_allclose(np.array(sp.lambdify(s, g, "numpy")(*v), dtype=float), np.array(f(v)), rtol=1e-15)


def test_casadi_to_sympy_names_an_unknown_opcode():
    x = ca.SX.sym("x")
    f = ca.Function("bad", [x], [ca.fmod(x, 0.7)])
    with pytest.raises(NotImplementedError, match="OP_FMOD"):
        casadi_to_sympy(f, [[sp.Symbol("x", real=True)]])


def test_predicates_match_stl_expressions():
    a, b = ca.SX.sym("a", 2), ca.SX.sym("b", 2)
    gen = stl.General(("1", "2"), ca.Function("P", [a, b], [4 - ca.sumsqr(a - 2 * b) + ca.sin(a[1])]), "gen")
    lits = [stl.ball("1", [0.5, 2], 7), stl.ball("1", [0.5, 2], 7, squared=True),
            stl.near("1", "2", 3.0, squared=False, offset=[1.0, -1.0]), stl.near("1", "2", 3.0, dimension=2),
            stl.linear({"1": [1.0, 0.5], "2": [-0.3, 0.2]}, 15.0), stl.negate(stl.ball("2", [1, 1], 2.0)),
            stl.Predicate(gen)]
    s = {"1": sp.symbols("a0 a1", real=True), "2": sp.symbols("b0 b1", real=True)}
    allsyms = [*s["1"], *s["2"]]
    rng = np.random.default_rng(8)
    for lit in lits:
        e_ref = literal_sympy(lit, s)
        grad_ref = sp.lambdify(allsyms, [sp.diff(e_ref, v) for v in allsyms], "numpy")
        val_ref = sp.lambdify(allsyms, e_ref, "numpy")
        e_ca = stl.literal_expression(lit, {"1": a, "2": b})
        fc = ca.Function("c", [a, b], [e_ca, ca.gradient(e_ca, ca.vertcat(a, b))])
        for _ in range(10):
            va, vb = rng.normal(0, 2, 2), rng.normal(0, 2, 2)
            val, grad = fc(va, vb)
            # generous: value and gradient of a predicate, a few operations (one sin, one sqrt) on values of order 10 in
            # both: a few ulp; 1e-12 relative (~4500 ulp) guards against a wrong form, off at order 1
            assert abs(val_ref(*va, *vb) - float(val)) <= 1e-12 * max(1.0, abs(float(val)))
            np.testing.assert_allclose(np.array(grad_ref(*va, *vb), dtype=float), _np(grad), rtol=1e-12,
                                       atol=1e-12)  # generous: as the line above
    # the guard of non-squared norms: finite gradient at the centre
    e = literal_sympy(stl.ball("1", [0.5, 2], 7), s)
    g = [float(sp.diff(e, v).subs({s["1"][0]: 0.5, s["1"][1]: 2.0})) for v in s["1"]]
    assert all(math.isfinite(v) for v in g)


def test_reference_does_not_use_the_casadi_laws():
    """Independence: the reference modules import layout helpers from laws, never the expression builders."""
    imported = {}
    modules = (reference, reference_agent, reference_observer, reference_sympy, reference_task)
    for node in (n for mod in modules for n in ast.walk(ast.parse(inspect.getsource(mod)))):
        if isinstance(node, ast.ImportFrom):
            imported.setdefault(node.module, set()).update(n.name for n in node.names)
        elif isinstance(node, ast.Import):
            for n in node.names:
                imported.setdefault(n.name, set())
    assert imported.get("stlgen.laws.layout", set()) <= {"make_layout", "observer_layout", "task_roles",
                                                          "initial_state"}
    assert not {m for m in imported if m.startswith("stlgen.laws.") and m != "stlgen.laws.layout"}
    assert not {m for m in imported if m.startswith(("stlgen.codegen", "stlgen.build"))}
    assert not imported.get("stlgen.stl.robustness", set()) & {"literal_expression", "predicate_expression",
                                                              "guarded_norm", "smooth_min_sx"}
    # and the layouts it imports agree with what it computes itself
    p = case_study_est(0.5)
    d = make_design(p, analyse(p))
    ref = ReferenceLaws(d)
    for i in p.agent_ids:
        assert ref.agents[i].n_hat == sum(n for _, n, _, _ in observer_layout(d, i))
