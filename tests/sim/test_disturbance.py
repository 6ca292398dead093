"""Disturbance kinds: the C simulation and the Python source apply the same w (tests guard: simulation)."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from support.problems import case_study

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.errors import SpecError
from stlgen.laws.kernels import build_laws
from stlgen.problem.disturbance import DISTURBANCE_KIND_TABLE, Disturbance
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.sim.disturbance import DisturbanceSource

EXAMPLE = "examples/zaccherini2025.yaml"


def _expression_disturbance():
    t = ca.SX.sym("t")
    return Disturbance("expression", expressions={
        "2": ca.Function("w2", [t], [ca.vertcat(0.5 * ca.sin(3 * t), -0.2 * ca.cos(t))]),
        "4": ca.Function("w4", [t], [ca.vertcat(0.3 * t, 0.1)]),
    })


def _table_disturbance():
    rng = np.random.default_rng(3)
    return Disturbance("table", 6.0, hold=0.003, values=tuple(map(tuple, rng.uniform(-6, 6, (7, 10)))))


#: one disturbance of every kind but none (uniform held over several steps)
KINDS = [
    Disturbance("sinusoidal", 2.0, frequency=7.0),
    Disturbance("uniform", 6.0, seed=11, hold=0.0025),
    _expression_disturbance(),
    Disturbance("uniform_interpolated", 6.0, seed=11, hold=0.0025),
    _table_disturbance(),
]
KIND_IDS = ["sinusoidal", "uniform-hold", "expression", "uniform-interpolated", "table"]


def test_every_kind_of_the_table_is_compared_between_c_and_python():
    """A row added to the kind table (stlgen.problem.disturbance) joins the C-versus-Python comparisons below, or
    this fails: the table, the numpy sampler and the C template are the three places a kind lives."""
    assert {d.kind for d in KINDS} | {"none"} == set(DISTURBANCE_KIND_TABLE)
    for row in DISTURBANCE_KIND_TABLE.values():
        assert set(row.required) <= set(row.keys), row.name


@pytest.mark.parametrize("dist", KINDS, ids=KIND_IDS)
def test_c_and_python_apply_the_same_disturbance(dist, tmp_path):
    p = dataclasses.replace(case_study(), disturbance=dist)
    d = design(p, analyse(p))
    built = build(generate(build_laws(d)), cache_dir=tmp_path)
    ffi, lib = built.ffi, built.lib
    fn = getattr(lib, f"{built.code.cname}_disturbance")
    src = DisturbanceSource(dist, p.agents)
    dt = 1e-4
    for step in (0, 1, 24, 25, 26, 29, 30, 999, 12345):
        for t in (step * dt, step * dt + 0.5 * dt, step * dt + dt):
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
        # generous: C against the reference, a few ulp per evaluation over 200 RK4 steps
        assert np.max(np.abs(res_c.x[a] - res_r.x[a])) < 1e-10
        assert np.array_equal(res_c.w[a], res_r.w[a])


@pytest.mark.parametrize("dist", KINDS, ids=KIND_IDS)
def test_the_deployment_harness_applies_the_same_disturbance(dist, tmp_path):
    """The harness of the agents' own files draws w from the one disturbance template the simulation uses."""
    from stlgen.pipeline import compile_problem
    from stlgen.sim.deployment import run_deployment

    p = dataclasses.replace(case_study(), disturbance=dist)
    comp = compile_problem(p, target="deploy", cache_dir=tmp_path)
    dep = run_deployment(comp.design, comp.built_module, t_end=0.01, seed=dist.seed)
    assert dep.t.size > 10
    src = DisturbanceSource(dist, p.agents)
    dt = p.simulation.dt
    stacked = np.column_stack([dep.w[a.id] for a in p.agents])
    expected = np.array([src(t, int(round(t / dt)), dt) for t in dep.t])
    assert np.any(expected != 0) and np.array_equal(stacked, expected)


def test_interpolated_uniform_is_continuous_bounded_and_passes_through_the_held_draws():
    """Assumption 1 (iii) literally: w continuous in t and |w| <= bound; at the knots it equals the held draws."""
    hold, bound, dt = 0.01, 6.0, 1e-4
    cont = DisturbanceSource(Disturbance("uniform_interpolated", bound, seed=5, hold=hold), case_study().agents)
    held = DisturbanceSource(Disturbance("uniform", bound, seed=5, hold=hold), case_study().agents)
    ts = np.arange(0, 20001) * (dt / 2)   # stage times of 10000 RK4 steps
    w = np.array([cont(t, 0, dt) for t in ts])
    assert np.max(np.abs(w)) <= bound
    # Lipschitz in t with the constant the knots give: |w(t+d) - w(t)| <= 2 bound d / hold
    # derived: the Lipschitz constant of linear interpolation between knots <= bound apart in value, hold apart in time;
    # (1 + 1e-9) is a roundoff allowance
    assert np.max(np.abs(np.diff(w, axis=0))) <= 2 * bound * (dt / 2) / hold * (1 + 1e-9)
    # generous: not constant
    assert np.max(np.abs(np.diff(w, axis=0))) > 0.1 * bound * (dt / 2) / hold   # and not constant
    for h in (0, 1, 7, 50):
        step = h * 100 + 50   # mid-interval h of the held draws (hold = 100 steps)
        # derived: at a knot the interpolation weight is 0 up to the rounding of t / hold, times draws <= 6: ~1e-15;
        # 1e-12 is generous
        np.testing.assert_allclose(cont(h * hold, 0, dt), held(step * dt, step, dt), rtol=0, atol=1e-12)


def test_table_holds_its_last_knot_and_rejects_values_beyond_the_bound():
    d = _table_disturbance()
    src = DisturbanceSource(d, case_study().agents)
    # derived: the last knot's value up to a rounding, ulp(6) = 8.9e-16
    np.testing.assert_allclose(src(1.0, 0, 1e-4), d.values[-1], rtol=0, atol=1e-14)
    # derived: the weight 0.5 up to the rounding of t / hold, values <= 6: a few ulp (~1e-15); 1e-12 is generous
    np.testing.assert_allclose(src(1.5 * d.hold, 0, 1e-4), 0.5 * (np.array(d.values[1]) + d.values[2]), atol=1e-12)
    with pytest.raises(SpecError, match="knot 1 entry 0"):
        Disturbance("table", 1.0, hold=0.1, values=((0.0,), (1.5,)))
    with pytest.raises(SpecError, match="needs a knot spacing"):
        Disturbance("uniform_interpolated", 1.0)


def _spec_with(disturbance: str):
    from stlgen.spec.reader import load_spec_text

    text = open(EXAMPLE).read()
    line = "disturbance: {kind: uniform, bound: 6, seed: 1, hold: null}\n"
    assert line in text
    return load_spec_text(text.replace(line, disturbance))


def test_spec_reads_the_continuous_kinds():
    p = _spec_with("disturbance:\n  kind: uniform_interpolated\n  bound: 6\n  seed: 2\n  hold: 0.05\n")
    assert (p.disturbance.kind, p.disturbance.hold, p.disturbance.seed) == ("uniform_interpolated", 0.05, 2)
    p = _spec_with("disturbance:\n  kind: table\n  bound: 6\n  hold: 0.5\n  values:\n    '2': [[1, 2], [3, -6]]\n")
    assert len(p.disturbance.values) == 2 and p.disturbance.values[1][2:4] == (3.0, -6.0)
    assert sum(map(abs, p.disturbance.values[1])) == 9.0
    with pytest.raises(SpecError, match="agent 2, knot 1: 1 entries"):
        _spec_with("disturbance:\n  kind: table\n  bound: 6\n  hold: 0.5\n  values:\n    '2': [[1, 2], [3]]\n")
    with pytest.raises(SpecError, match="needs the key 'hold'"):
        _spec_with("disturbance:\n  kind: uniform_interpolated\n  bound: 6\n")
