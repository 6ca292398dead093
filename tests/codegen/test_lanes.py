"""The simulation on lane kernels: time functions split from the stage, lane kernels equal to CasADi's, the
batched C call equal run by run to single runs, runs that fail alone."""
from __future__ import annotations

import platform

import casadi as ca
import numpy as np
import pytest
from support.problems import case_study, compiled_casadi_function

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.codegen.lanes import lane_kernel
from stlgen.codegen.sim_plan import make_plan
from stlgen.design.assembly import design
from stlgen.laws.closed_loop import stacked_rhs
from stlgen.laws.kernels import build_laws
from stlgen.laws.layout import initial_state
from stlgen.sim.compiled import run_compiled, run_compiled_batch


def _compiled(problem, tmp_path_factory):
    """(design, laws, code, strict build, fast build) of ``problem``."""
    d = design(problem, analyse(problem))
    laws = build_laws(d)
    code = generate(laws)
    cache = tmp_path_factory.mktemp("cache")
    return d, laws, code, build(code, cache_dir=cache), build(code, cache_dir=cache, profile="fast")


def _assert_same_run(r, s):
    """Batch run ``r`` is bit for bit the single run ``s``: states, disturbance, inputs, estimates, funnel errors
    and true robustness."""
    for a in s.x:
        np.testing.assert_array_equal(r.x[a], s.x[a])
        np.testing.assert_array_equal(r.w[a], s.w[a])
        np.testing.assert_array_equal(r.u[a], s.u[a])
    for k in s.xhat:
        np.testing.assert_array_equal(r.xhat[k], s.xhat[k])
    for a in s.e:
        np.testing.assert_array_equal(r.e[a], s.e[a])
        np.testing.assert_array_equal(r.robustness_true[a], s.robustness_true[a])


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    return _compiled(case_study(), tmp_path_factory)


def test_kernels_are_their_time_part_composed_with_their_stage(paper):
    _, laws, _, _, _ = paper
    rng = np.random.default_rng(3)
    for k in laws.kernels:
        if k.kind not in ("observer", "task"):
            assert k.time_function is None and k.stage_function is None
            continue
        f = k.function
        args = [rng.uniform(-1, 1, f.nnz_in(j)) for j in range(f.n_in())]
        args[0] = np.array([0.37])
        params = args[-1] = np.abs(args[-1]) + 0.5
        full = [np.array(v).ravel() for v in f(*args)]
        time_values = np.array(k.time_function(args[0], params)).ravel()
        if k.kind == "observer":
            stage = [np.array(v).ravel() for v in k.stage_function(time_values, *args[1:4])]
            expected = stage
        else:
            stage = [np.array(v).ravel() for v in k.stage_function(time_values, *args[1:])]
            expected = stage + [time_values]
        for a, b in zip(full, expected, strict=True):
            np.testing.assert_array_equal(a, b)


def test_lane_kernel_source_covers_every_instruction(paper):
    _, laws, _, _, _ = paper
    for k in laws.kernels:
        fn = k.stage_function if k.stage_function is not None else k.function
        text = lane_kernel(fn, "probe")
        outputs = sum(1 for j in range(fn.n_instructions()) if fn.instruction_id(j) == ca.OP_OUTPUT)
        assert text.count("r") and text.count("* lanes + i] = w") == 2 * outputs  # plain and wide variant


def test_plan_routes_every_state_once(paper):
    d, laws, code, _, _ = paper
    lay = code.layout
    plan = make_plan(laws, lay, *_starts(d, laws, lay))
    dz_rows = []
    for g in plan.groups:
        dz_rows += list(g.scatters.get("xhat_dot", ())) + list(g.scatters.get("xdot", ()))
    assert sorted(dz_rows) == list(range(lay.n_z))
    coordinates = [g for g in plan.groups if g.kind == "observer"]
    assert len(coordinates) == 1 and len(coordinates[0].slots) == lay.n_obs
    assert len(plan.consensus) == lay.n_obs and all(plan.consensus)
    # one model, agents receiving 1 to 3 task terms: one actuation kernel, the missing terms read from -0.0
    actuation = [g for g in plan.groups if g.kind == "actuation"]
    assert len(actuation) == 1 and len(actuation[0].slots) == len(lay.agents) and plan.pad_row >= 0
    assert plan.pad_row in actuation[0].gathers["terms_in"]


def _starts(d, laws, lay):
    an = d.analysis
    n_of = {a.id: a.n for a in d.problem.agents}
    terms, o = {}, 0
    for a in lay.agents:
        terms[a] = o
        o += n_of[a] * len(an.term_sources[a])
    obs, o = {}, 0
    for al in laws.agents:
        obs[al.agent] = o
        o += al.observer_params.size
    task, o = {}, 0
    for a in lay.tasks:
        task[a] = o
        o += laws.of(a).task_params.size
    return terms, obs, task


@pytest.mark.parametrize("t", [0.0, 0.05, 1.3])
def test_compiled_rhs_is_the_stacked_closed_loop_bit_for_bit(paper, t, tmp_path):
    d, laws, code, built, _ = paper
    lay = code.layout
    ffi, lib = built.ffi, built.lib
    rng = np.random.default_rng(11)
    z = initial_state(d) + (0.0 if t == 0.0 else rng.uniform(-1e-3, 1e-3, lay.n_z))
    w = rng.uniform(-6, 6, lay.n_x)
    dz, u = np.zeros(lay.n_z), np.zeros(lay.n_u)
    diag, obs, work = np.zeros(3 * len(lay.tasks)), np.zeros(lay.n_obs), np.zeros(lay.work)
    out = ffi.new(f"{code.cname}_outcome *")

    def p(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    getattr(lib, f"{code.cname}_rhs")(t, p(z), p(w), p(dz), p(u), p(diag), p(obs), ffi.NULL, ffi.NULL, p(work), out)
    ref_dz, ref_u, ref_e = compiled_casadi_function(stacked_rhs(laws), tmp_path / "stacked")(t, z, w)
    np.testing.assert_array_equal(dz, ref_dz)
    np.testing.assert_array_equal(u, ref_u)
    np.testing.assert_array_equal(diag[0::3], ref_e)


def test_batch_runs_are_the_single_runs_bit_for_bit_in_strict(paper):
    d, _, _, built, _ = paper
    seeds = [7, 8, 9]
    batch = run_compiled_batch(d, built, seeds, t_end=0.3)
    for seed, r in zip(seeds, batch, strict=True):
        s = run_compiled(d, built, seed=seed, t_end=0.3)
        assert (r.status, r.steps_done, r.seed) == (s.status, s.steps_done, seed)
        _assert_same_run(r, s)
    assert not np.array_equal(batch[0].w["1"], batch[1].w["1"])  # the seeds really differ


def test_a_failing_run_stops_alone(paper):
    d, _, code, built, _ = paper
    z0 = np.stack([initial_state(d)] * 3)
    z0[1, code.layout.x_offset["3"]] += 40.0   # agent 3 starts far outside its funnel
    res = run_compiled_batch(d, built, [1, 1, 1], initial_states=z0, t_end=0.2)
    assert res[1].status == "funnel_violation" and res[1].violation["kind"] == "task"
    assert res[1].violation["agent"] in ("1", "2", "3")  # the tasks that involve x_3
    assert res[1].steps_done == 0 and res[1].t.size == 0
    assert res[0].ok and res[2].ok and res[0].steps_done == 2000
    for a in res[0].x:
        np.testing.assert_array_equal(res[0].x[a], res[2].x[a])


def test_batch_with_per_run_designs_matches_runtime_parameters(paper):
    d, laws, _, built, _ = paper
    from dataclasses import replace

    from stlgen.laws.kernels import same_structure

    p = d.problem
    moved = replace(p, agents=tuple(replace(a, initial_state=tuple(v + 0.2 for v in a.initial_state))
                                    if a.id == "3" else a for a in p.agents))
    d2 = design(moved, analyse(moved))
    laws2 = build_laws(d2)
    assert same_structure(laws2, laws)
    batch = run_compiled_batch(d, built, [4, 4], parameters=[laws, laws2], t_end=0.2)
    single = run_compiled(d2, built, seed=4, t_end=0.2, parameters=laws2)
    for a in single.x:
        np.testing.assert_array_equal(batch[1].x[a], single.x[a])
    assert not np.array_equal(batch[0].x["3"], batch[1].x["3"])


def test_fast_profile_batch_agrees_with_strict(paper):
    d, _, _, built, fast = paper
    strict = run_compiled_batch(d, built, [2, 3], t_end=0.5)
    quick = run_compiled_batch(d, fast, [2, 3], t_end=0.5)
    for s, f in zip(strict, quick, strict=True):
        assert s.ok and f.ok
        # generous: the fast profile (libmvec, -ffast-math) differs from strict in the last bits (about 1e-14 on the
        # case study, docs/performance.md); 1e-8 guards against a wrong fast kernel or lane, which is off by far more
        assert max(float(np.max(np.abs(s.x[a] - f.x[a]))) for a in s.x) < 1e-8


@pytest.mark.skipif(platform.machine() != "x86_64" or platform.system() != "Linux", reason="glibc's libmvec: x86_64")
def test_fast_simulation_calls_the_vector_libm_and_the_agents_keep_their_nan_checks(paper):
    """glibc declares libmvec's variants (_ZGV...) only under __FAST_MATH__, which -fno-finite-math-only undefines:
    the fast simulation (checks on bits) must not get it, the per-agent files (isfinite checks) must."""
    _, _, code, _, fast = paper
    assert "-fno-finite-math-only" not in fast.flags
    assert b"_ZGV" in next(fast.path.glob("*.so")).read_bytes()
    agents = build(code, target="agents", profile="fast", cache_dir=fast.path.parent)
    assert "-fno-finite-math-only" in agents.flags


def test_batch_needs_seeds(paper):
    d, _, _, built, _ = paper
    from stlgen.errors import SimulationError

    with pytest.raises(SimulationError, match="at least one seed"):
        run_compiled_batch(d, built, [])
    with pytest.raises(SimulationError, match="values per run"):
        run_compiled_batch(d, built, [1], initial_states=np.zeros((1, 3)))


def test_montecarlo_in_process_batches_give_the_rows_of_separate_processes(tmp_path):
    import csv

    from support.problems import EXAMPLE

    from stlgen.montecarlo.driver import run_montecarlo

    def rows(jobs):
        out = tmp_path / f"jobs{jobs}"
        run_montecarlo(EXAMPLE, runs=3, jobs=jobs, out_dir=out, cache_dir=tmp_path / "cache", t_end=0.3,
                       echo=lambda _line: None, progress=False)
        with open(out / "runs.csv", newline="") as fh:
            return list(csv.DictReader(fh))

    batched, pooled = rows(1), rows(2)
    timing = ("wall_time_s", "sim_time_s")
    assert len(batched) == 3
    for b, p in zip(batched, pooled, strict=True):
        assert {k: v for k, v in b.items() if k not in timing} == {k: v for k, v in p.items() if k not in timing}


def test_a_batched_chunk_gives_the_rows_of_single_runs(tmp_path):
    """run_chunk (local and dask campaigns alike) sends the seeds of a chunk in batches; each row is the row the run
    gets alone (montecarlo._run: one run_compiled call), timing aside."""
    from pathlib import Path

    from support.problems import EXAMPLE

    from stlgen.montecarlo import worker as montecarlo
    from stlgen.rng import run_seed
    from stlgen.spec.reader import load_spec_text

    text = Path(EXAMPLE).read_text(encoding="utf-8")
    problem = load_spec_text(text, str(EXAMPLE))
    code = generate(build_laws(design(problem, analyse(problem))))
    job = montecarlo.Job(text, str(EXAMPLE), code, "strict", str(tmp_path / "cache"), None, 0.3, 0.0)
    seeds = [run_seed(5, k) for k in range(3)]
    batched = montecarlo.run_chunk(job, [4, 5, 6], seeds)
    base = montecarlo._base(job)
    single = [montecarlo._run(job, base, k, s) for k, s in zip([4, 5, 6], seeds, strict=True)]
    timing = ("wall_time_s", "sim_time_s")
    assert [r["run"] for r in batched] == [4, 5, 6]
    for b, s in zip(batched, single, strict=True):
        assert {k: v for k, v in b.items() if k not in timing} == {k: v for k, v in s.items() if k not in timing}
    assert all(r["status"] == "ok" for r in batched)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A chain of 40 agents: lane groups of 12 to 48 slots, those of 16 or more read through their tables."""
    from stlgen.spec.scenarios import scenario_problem

    return _compiled(scenario_problem("chain", 40), tmp_path_factory)


def test_large_groups_of_a_single_run_read_and_write_through_their_tables(chain):
    _, _, code, _, _ = chain
    sim = code.files[f"{code.cname}_sim.c"]
    lanes = code.files[f"{code.cname}_lanes.c"]
    calls = [line for line in sim.splitlines() if "_indexed(" in line]
    assert calls and all("L, arg, from, res, to);" in line for line in calls)
    assert "[g1[" in lanes or "[g2[" in lanes  # an input loaded through its gather table
    assert "[s0[" in lanes                     # an output stored through its scatter table


def test_indexed_rhs_is_the_stacked_closed_loop_bit_for_bit(chain, tmp_path):
    d, laws, code, built, _ = chain
    lay = code.layout
    ffi, lib = built.ffi, built.lib
    rng = np.random.default_rng(5)
    z = initial_state(d) + rng.uniform(-1e-3, 1e-3, lay.n_z)
    w = rng.uniform(-1, 1, lay.n_x)
    dz, u = np.zeros(lay.n_z), np.zeros(lay.n_u)
    diag, obs, work = np.zeros(3 * len(lay.tasks)), np.zeros(max(lay.n_obs, 1)), np.zeros(lay.work)
    out = ffi.new(f"{code.cname}_outcome *")

    def p(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    getattr(lib, f"{code.cname}_rhs")(0.21, p(z), p(w), p(dz), p(u), p(diag), p(obs), ffi.NULL, ffi.NULL, p(work),
                                      out)
    ref_dz, ref_u, ref_e = compiled_casadi_function(stacked_rhs(laws), tmp_path / "stacked")(0.21, z, w)
    np.testing.assert_array_equal(dz, ref_dz)
    np.testing.assert_array_equal(u, ref_u)
    np.testing.assert_array_equal(diag[0::3], ref_e)


def test_indexed_single_runs_are_the_copying_batch_bit_for_bit_and_fast_stays_close(chain):
    d, _, _, built, fast = chain
    batch = run_compiled_batch(d, built, [5, 6], t_end=0.1)
    quick = run_compiled(d, fast, seed=5, t_end=0.1)
    singles = {seed: run_compiled(d, built, seed=seed, t_end=0.1) for seed in (5, 6)}
    for seed, r in zip([5, 6], batch, strict=True):
        s = singles[seed]
        assert s.ok and (r.status, r.steps_done) == (s.status, s.steps_done)
        _assert_same_run(r, s)
    s = singles[5]
    # generous: fast against strict, as in test_fast_profile_batch_agrees_with_strict
    assert quick.ok and max(float(np.max(np.abs(quick.x[a] - s.x[a]))) for a in s.x) < 1e-8
