"""Monte Carlo: seeds recorded and replayable, summary consistent with the CSV, perturbed initial values run on the
one build (runtime parameters), rejected draws, and the dask path giving the same rows as local processes."""
from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from stlgen import cli
from stlgen.analysis import analyse
from stlgen.montecarlo import DaskMissingError, replay, run_montecarlo, run_seed
from stlgen.pipeline import compile_problem
from stlgen.simulate import run_compiled
from stlgen.spec import load_spec
from stlgen.verify import verify

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "zaccherini2025.yaml"
TASKS = ("1", "2", "3", "4", "5")
TIMING = ("wall_time_s", "sim_time_s")


def read_rows(out: Path) -> list[dict]:
    with open(out / "runs.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def local(cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    lines: list[str] = []
    summary = run_montecarlo(EXAMPLE, runs=4, jobs=2, out_dir=out, cache_dir=cache, echo=lines.append)
    return out, summary, read_rows(out), lines


def test_seeds_are_derived_and_distinct():
    seeds = [run_seed(7, k) for k in range(1000)]
    assert len(set(seeds)) == 1000
    assert all(0 <= s < 2**63 for s in seeds)
    assert seeds == [run_seed(7, k) for k in range(1000)]      # deterministic
    assert run_seed(8, 0) != run_seed(7, 0)


def test_local_csv_has_one_row_per_run(local):
    out, _, rows, _ = local
    assert [int(r["run"]) for r in rows] == [0, 1, 2, 3]
    assert [int(r["seed"]) for r in rows] == [run_seed(0, k) for k in range(4)]
    assert len({r["seed"] for r in rows}) == 4
    for r in rows:
        assert r["status"] == "ok", r["violation"]
        assert int(r["steps_done"]) == 25000
        assert 0 <= float(r["observer_max_ratio"]) < 1
        for a in TASKS:
            assert r[f"satisfied_{a}"] == "True" and float(r[f"min_robustness_{a}"]) > 0
    # different disturbances, different robustness
    assert len({r["min_robustness_2"] for r in rows}) == 4
    assert (out / "histogram.png").stat().st_size > 10_000


def test_summary_is_consistent_with_the_csv(local):
    out, summary, rows, lines = local
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    n = len(rows)
    assert summary["runs"] == summary["completed"] == summary["simulated"] == n == 4
    sat = sum(r["satisfied"] == "True" for r in rows)
    assert summary["satisfied"] == sat
    assert summary["satisfaction_rate"] == pytest.approx(sat / n)
    for a in TASKS:
        rate = summary["task_satisfaction_rate"][a]
        assert 0.0 <= rate <= 1.0
        assert rate == pytest.approx(sum(r[f"satisfied_{a}"] == "True" for r in rows) / n)
        vals = [float(r[f"min_robustness_{a}"]) for r in rows]
        assert summary["min_robustness"][a]["min"] == min(vals)
    assert summary["all_satisfied"] == (sat == n)
    assert len(summary["failing_runs"]) == n - sat
    assert summary["base_seed"] == 0 and summary["vary_initial"] == 0.0
    assert any("4/4 satisfied" in line for line in lines) == (sat == 4)


def test_a_run_replays_alone_from_its_seed(local, cache):
    _, _, rows, _ = local
    row = rows[2]
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=cache)
    result = run_compiled(comp.design, comp.built, seed=int(row["seed"]))
    ver = verify(comp.design, result)
    for tv in ver.tasks:
        assert tv.min_robustness == float(row[f"min_robustness_{tv.agent}"])  # exactly: same seed, same numbers
    assert ver.observer_max_ratio == float(row["observer_max_ratio"])


def test_vary_initial_runs_on_the_same_build(local, cache, tmp_path):
    before = sorted(os.listdir(cache))
    out = tmp_path / "vary"
    summary = run_montecarlo(EXAMPLE, runs=3, jobs=2, out_dir=out, cache_dir=cache, vary_initial=0.05,
                             echo=lambda s: None)
    assert sorted(os.listdir(cache)) == before                      # nothing was compiled
    rows = read_rows(out)
    assert [r["rebuilt"] for r in rows] == ["False"] * 3
    assert summary["vary_initial"] == 0.05 and summary["rejected"] + summary["simulated"] == 3
    problem = load_spec(EXAMPLE)
    for k in range(3):
        rec = json.loads((out / "runs" / f"run_{k}.json").read_text())
        assert rec["seed"] == run_seed(0, k) and rec["vary_initial"] == 0.05
        for a in problem.agents:
            moved = np.array(rec["initial_states"][a.id]) - np.array(a.initial_state)
            assert np.all(np.abs(moved) <= 0.05) and np.any(moved != 0)
        for e in rec["initial_estimates"]:
            moved = np.array(e["value"]) - np.array(problem.initial_estimate(e["estimator"], e["estimated"]))
            assert np.all(np.abs(moved) <= 0.05)
        pairs = [(e["estimator"], e["estimated"]) for e in rec["initial_estimates"]]
        assert pairs == list(analyse(problem).estimator_pairs)     # every estimator that runs
    # the recorded draw replays alone (built from scratch: its numbers are in the tables this time)
    row = rows[1]
    assert row["status"] == "ok", row["violation"]
    design, result = replay(EXAMPLE, out / "runs" / "run_1.json", cache_dir=tmp_path / "replay-cache")
    ver = verify(design, result)
    for tv in ver.tasks:
        assert tv.min_robustness == float(row[f"min_robustness_{tv.agent}"])


def test_draws_that_break_an_assumption_are_rejected_not_run(cache, tmp_path):
    out = tmp_path / "far"
    summary = run_montecarlo(EXAMPLE, runs=2, jobs=1, out_dir=out, cache_dir=cache, vary_initial=20.0, t_end=0.05,
                             echo=lambda s: None)
    rows = read_rows(out)
    rejected = [r for r in rows if r["status"] == "rejected"]
    assert rejected, "states moved by up to 20 should break an assumption of the design"
    for r in rejected:
        assert 1 <= int(r["assumption"]) <= 9
        assert r["violation"].startswith(f"Assumption {r['assumption']}")
        assert r["steps_done"] == "" and r["min_robustness_2"] == ""          # never simulated
    assert summary["rejected"] == len(rejected)
    assert [f["run"] for f in summary["rejected_runs"]] == [int(r["run"]) for r in rejected]
    assert summary["all_satisfied"] is False


def test_cli_montecarlo(cache, tmp_path, monkeypatch):
    monkeypatch.setenv("STLGEN_CACHE", str(cache))
    res = CliRunner().invoke(cli.main, ["montecarlo", str(EXAMPLE), "--runs", "2", "--jobs", "1", "--seed", "3",
                                        "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    rows = read_rows(tmp_path)
    assert [int(r["seed"]) for r in rows] == [run_seed(3, 0), run_seed(3, 1)]
    assert "2/2 satisfied" in res.output


def test_missing_dask_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(DaskMissingError, match=r"pip install"):
        run_montecarlo(EXAMPLE, runs=1, out_dir=tmp_path, scheduler="tcp://127.0.0.1:1", echo=lambda s: None)
    assert not (tmp_path / "runs.csv").exists()


def test_dask_gives_the_same_rows_as_local_processes(local, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    _, _, rows, _ = local
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        summary = run_montecarlo(EXAMPLE, runs=4, out_dir=tmp_path, scheduler=cluster.scheduler_address,
                                 echo=lambda s: None)
    assert summary["backend"] == "dask"
    remote = read_rows(tmp_path)
    assert len(remote) == 4
    for a, b in zip(rows, remote):
        assert {k: v for k, v in a.items() if k not in TIMING} == {k: v for k, v in b.items() if k not in TIMING}
