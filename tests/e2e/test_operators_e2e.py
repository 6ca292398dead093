"""End to end for every operator of the fragment (G, F, F∘G), both backends, both observer scopes, both build profiles;
the commands `demo`, `build`, `generate --update` and the README's Python API example; the agent status codes and
the "no malloc, no mutable globals" claim of the generated per-agent C (README, "The generated C")."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from support.operator_problems import operator_problem, with_formula
from support.problems import EXAMPLE, ROOT

from stlgen import stl
from stlgen.build.compile import build
from stlgen.codegen.generate import write
from stlgen.pipeline import compile_problem
from stlgen.reference.design_check import assert_design_sound
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.stl import semantics
from stlgen.verify.verdict import verify

WINDOWS = {"G": (1.0, 2.0), "F": (2.0, 2.0), "FG": (1.0, 2.0)}            # T_wdw of the design (t* = b)
SEMANTIC = {"G": (1.0, 2.0), "F": (1.0, 2.0), "FG": (0.5, 2.0)}           # what rho^phi at 0 depends on


def _max_diff(a, b):
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in a)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.mark.parametrize("scope", ["task", "all"])
@pytest.mark.parametrize("operator", ["G", "F", "FG"])
def test_operator_designed_compiled_simulated_in_both_backends_and_verified(operator, scope, cache):
    problem = operator_problem(operator, scope=scope)
    comp = compile_problem(problem, cache_dir=cache)
    assert_design_sound(comp.design)
    assert comp.design.tasks["a"].window == WINDOWS[operator]
    assert len(comp.design.observer_funnels) == (1 if scope == "task" else 2)
    c_run = run_compiled(comp.design, comp.built)
    ref_run = run_reference(comp.design, progress=False)
    for run in (c_run, ref_run):
        assert run.status == "ok", run.violation
        v = verify(comp.design, run)
        assert v.satisfied, v.as_dict()
        (va,) = [t for t in v.tasks if t.agent == "a"]
        assert va.window == SEMANTIC[operator] and va.min_robustness > 0
        assert 0 < v.observer_max_ratio < 1
    assert c_run.steps_done == ref_run.steps_done == round(problem.simulation.t_end / problem.simulation.dt)
    # generous, not derived: C against the reference over 11,000 RK4 steps; their per-evaluation differences (numpy's
    # libm, a few ulp) integrate into x. For information, one run of G on a 2-vCPU Xeon left 1.8e-15 in x, 5.6e-17 in
    # x_hat and 1.0e-12 in u, so 1e-12 and 1e-9 leave factors of ~500 and ~1000; a wrong law is off at once by far
    # more. test_parity_full bounds the same for the case study from a sensitivity run
    assert _max_diff(c_run.x, ref_run.x) < 1e-12
    assert _max_diff(c_run.xhat, ref_run.xhat) < 1e-12  # generous: as for x
    assert _max_diff(c_run.u, ref_run.u) < 1e-9  # generous: as for x (u carries the funnel gains)


def test_eventually_always_needs_its_whole_inner_window(cache):
    """F[0.5,1]G[0,1]: enforced on [t* + c, t* + d] it holds; enforced at the single instant 2 = t* + d (an F task
    at the end of the inner window) the same body is violated earlier in the inner window."""
    problem = operator_problem("FG")
    formula = problem.task_of("a").formula
    comp = compile_problem(problem, cache_dir=cache)
    good = run_compiled(comp.design, comp.built)
    # generous: the ball conjunct's robustness is at most 1 (radius 1): the task holds with room, not at rounding level
    assert semantics.robustness(formula, good.t, good.x) > 0.5
    pointwise = with_formula(problem, "a", stl.eventually(2.0, 2.0, *formula.body.literals))
    comp_p = compile_problem(pointwise, cache_dir=cache)
    bad = run_compiled(comp_p.design, comp_p.built)
    assert bad.status == "ok" and verify(comp_p.design, bad).satisfied      # the F task itself holds
    # generous: violated by a fifth of the reachable maximum 1, not a sign at rounding level
    assert semantics.robustness(formula, bad.t, bad.x) < -0.2               # the F∘G task does not


def test_fast_profile_runs_and_stays_close_to_strict(cache):
    problem = operator_problem("FG")
    strict = compile_problem(problem, cache_dir=cache)
    fast = compile_problem(problem, cache_dir=cache, profile="fast")
    assert "-ffast-math" in fast.built.flags and "-ffast-math" not in strict.built.flags
    r_fast, r_strict = run_compiled(fast.design, fast.built), run_compiled(strict.design, strict.built)
    assert r_fast.status == "ok" and verify(fast.design, r_fast).satisfied
    # generous: fast (libmvec, -ffast-math) against strict differs in the last bits per evaluation
    # (docs/performance.md); 1e-9 after 11,000 steps catches a wrong fast kernel, off by far more
    assert _max_diff(r_fast.x, r_strict.x) < 1e-9


# ---------------------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------------------
def _stlgen(*args, cwd, cache_dir):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "STLGEN_CACHE": str(cache_dir)}
    return subprocess.run([sys.executable, "-m", "stlgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


def test_demo_command(tmp_path, cache):
    proc = _stlgen("demo", "--out", tmp_path / "demo", cwd=tmp_path, cache_dir=cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "simulation: ok, 25000 RK4 steps" in proc.stdout
    assert proc.stdout.count(": satisfied, robustness") == 5
    for name in ("report.json", "trajectory.npz", "figures/fig2.png", "generated/manifest.json"):
        assert (tmp_path / "demo" / name).is_file(), name


def test_build_command_builds_then_hits_the_cache(tmp_path):
    first = _stlgen("build", EXAMPLE, "--profile", "fast", "--cache", tmp_path / "c", cwd=tmp_path, cache_dir=tmp_path)
    assert first.returncode == 0, first.stderr
    path = re.search(r"^cache (\S+) \(built, flags (.*)\)$", first.stdout, re.M)
    assert path and "-ffast-math" in path.group(2) and os.path.isdir(path.group(1))
    second = _stlgen("build", EXAMPLE, "--profile", "fast", "--cache", tmp_path / "c", cwd=tmp_path, cache_dir=tmp_path)
    assert f"cache {path.group(1)} (cached" in second.stdout


def test_generate_update_refreshes_a_copy_of_the_golden_files(tmp_path, cache):
    """--update rewrites generated/<name>/ of the source checkout stlgen runs from (wherever it is run from):
    run a temporary copy of the checkout, never the repo's."""
    for part in ("stlgen", "templates", "examples", "generated"):
        shutil.copytree(ROOT / part, tmp_path / part, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    golden = ROOT / "generated" / "zaccherini2025"
    copy = tmp_path / "generated" / "zaccherini2025"
    (copy / "agent_1.c").write_text("/* stale */\n")
    (copy / "notes.txt").write_text("a file stlgen did not write\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "STLGEN_CACHE": str(cache)}
    spec = str(tmp_path / "examples" / "zaccherini2025.yaml")
    proc = subprocess.run([sys.executable, "-m", "stlgen", "generate", spec, "--update", "--force"],
                          cwd=elsewhere, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert f"to {copy}" in proc.stdout and not (elsewhere / "generated").exists()
    # the hand-edited agent_1.c needs --force; a file stlgen did not write is kept
    assert sorted(p.name for p in copy.iterdir()) == sorted([p.name for p in golden.iterdir()] + ["notes.txt"])
    for f in golden.iterdir():
        assert (copy / f.name).read_bytes() == f.read_bytes(), f.name


def test_readme_python_api_example_runs(tmp_path, cache):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    script = tmp_path / "api.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "STLGEN_CACHE": str(cache)}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "True"


# ---------------------------------------------------------------------------------------------------------
# The embedded per-agent C
# ---------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_agents(tmp_path_factory):
    from support.problems import case_study

    comp = compile_problem(case_study(), do_build=False)
    built = build(comp.code, target="agents", cache_dir=tmp_path_factory.mktemp("agents"))
    return comp, built


def test_agent_status_codes_observer_violation_and_not_finite(paper_agents):
    comp, built = paper_agents
    ffi, lib, code = built.ffi, built.lib, comp.code
    def p(a):
        return ffi.cast("double *", ffi.from_buffer(a))
    prefix = code.agent_prefixes["2"]
    header = code.files[f"{code.cname}_protocol.h"]   # the status codes every agent_<id>.h includes
    codes = {name: int(v) for name, v in re.findall(r"#define (STLGEN_[A-Z_]+) (\d+)", header)}
    # agent 2 estimates 4 and 5; its estimates far from its neighbours' put |e| >= 1 (observer funnel left)
    xhat = np.array([50.0, 50.0, -50.0, -50.0])
    peers, relays = np.zeros(6), np.zeros(2)
    xhat_dot, err = np.zeros(4), np.zeros(4)
    status = getattr(lib, f"{prefix}_observer")(0.5, p(xhat), p(peers), p(relays), ffi.NULL, p(xhat_dot), p(err))
    assert status == codes["STLGEN_OBSERVER_VIOLATION"] == 2 and np.max(np.abs(err)) >= 1
    # consistent estimates: STLGEN_OK
    x4, x5 = np.array(comp.problem.agent("4").initial_state), np.array(comp.problem.agent("5").initial_state)
    xhat = np.concatenate([x4, x5])
    status = getattr(lib, f"{prefix}_observer")(0.5, p(xhat), p(np.concatenate([x4, x5, x5])), p(x4.copy()),
                                                 ffi.NULL, p(xhat_dot), p(err))  # NULL: the designed numbers
    assert status == codes["STLGEN_OK"] == 0 and np.all(np.isfinite(xhat_dot))
    # a non-finite input term: u is NaN / inf -> STLGEN_NOT_FINITE
    u = np.zeros(2)
    for bad in (np.nan, np.inf, 1e308):
        terms_in = np.full(4, bad)
        status = getattr(lib, f"{prefix}_input")(p(np.array([-6.0, -2.0])), p(terms_in), p(u))
        assert status == codes["STLGEN_NOT_FINITE"] == 3, bad
        assert not np.all(np.isfinite(u))


def test_agent_objects_call_no_allocator_and_hold_no_mutable_globals(paper_agents, tmp_path):
    comp, _built = paper_agents
    gen = write(comp.code, tmp_path / "gen")
    sources = [s for s in sorted(comp.code.files) if s.endswith(".c") and (s.startswith("agent_")
                                                                        or s.startswith("kernel_"))]
    assert len([s for s in sources if s.startswith("agent_")]) == 5
    for name in sources:
        obj = tmp_path / (name + ".o")
        subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(gen / name), "-o", str(obj)], check=True)
        symbols = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()
        undefined = {line.split()[-1] for line in symbols if line.split()[-2:-1] == ["U"]}
        assert not undefined & {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}, name
        # data and bss symbols (D, d, B, b, also common C) are mutable storage; read-only data is R/r
        mutable = [line for line in symbols if len(line.split()) == 3 and line.split()[1] in "DdBbCGgSs"]
        assert not mutable, (name, mutable)
        sections = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True, check=True).stdout
        for sec in (".data", ".bss"):
            m = re.search(rf"^\{sec}\s+(\d+)", sections, re.M)
            assert m is None or int(m.group(1)) == 0, (name, sec, sections)


def test_verification_rejects_a_broken_observer_bound_and_a_failed_run(cache):
    """verify: satisfied needs the run to be complete (status ok) and ||x_tilde|| < delta at every sample."""
    import dataclasses

    comp = compile_problem(operator_problem("G"), cache_dir=cache)
    run = run_compiled(comp.design, comp.built)
    good = verify(comp.design, run)
    # derived: above 0.5, so halving delta below must push it over 1
    assert good.satisfied and 0.5 < good.observer_max_ratio < 1
    halved = dataclasses.replace(run, delta={k: 0.5 * v for k, v in run.delta.items()})
    bad = verify(comp.design, halved)
    assert bad.observer_max_ratio == pytest.approx(2 * good.observer_max_ratio)
    assert not bad.observer_ok and not bad.satisfied and all(t.satisfied for t in bad.tasks)
    failed = verify(comp.design, dataclasses.replace(run, status="funnel_violation"))
    assert not failed.run_ok and not failed.satisfied and all(t.satisfied for t in failed.tasks)


@pytest.mark.parametrize("method", ["rk2", "euler"])
def test_simulate_command_method_option_in_both_backends(tmp_path, cache, method):
    """`stlgen simulate --method`: both backends take the same fixed-step method and agree on the samples."""
    import json

    runs = {}
    for backend in ("c", "reference"):
        out = tmp_path / backend
        proc = _stlgen("simulate", EXAMPLE, "--backend", backend, "--out", out, "--t-end", "0.05", "--method", method,
                       cwd=tmp_path, cache_dir=cache)
        # the run completes; the 0.05 s horizon ends before the tasks' window, so simulate exits 1
        assert proc.returncode == 1 and "not decided" in proc.stdout, proc.stderr
        report = json.loads((out / "report.json").read_text())
        assert report["method"] == method and report["steps_done"] == 500 and report["status"] == "ok"
        runs[backend] = np.load(out / "trajectory.npz")
    keys = [k for k in runs["c"].files if k.startswith("x_")]
    # generous: C against the reference over 500 steps of RK2 or Euler: a few ulp per evaluation (as in
    # test_operator_designed_compiled_simulated_in_both_backends_and_verified)
    assert keys and max(float(np.max(np.abs(runs["c"][k] - runs["reference"][k]))) for k in keys) < 1e-12
