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
from stlgen.analysis.graphs import analyse
from stlgen.errors import SimulationError
from stlgen.montecarlo.campaign import Progress, chunk_size
from stlgen.montecarlo.cluster import DaskMissingError
from stlgen.montecarlo.driver import replay, run_montecarlo
from stlgen.pipeline import compile_problem
from stlgen.rng import run_seed
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "zaccherini2025.yaml"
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
            # not a tolerance: the draws' amplitude vary_initial = 0.05
            assert np.all(np.abs(moved) <= 0.05) and np.any(moved != 0)
        for e in rec["initial_estimates"]:
            moved = np.array(e["value"]) - np.array(problem.initial_estimate(e["estimator"], e["estimated"]))
            assert np.all(np.abs(moved) <= 0.05)  # not a tolerance: the amplitude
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


def test_dask_with_two_threads_per_worker_gives_the_rows_of_one_process(local, cache, tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    _, _, rows, _ = local
    serial = tmp_path / "serial"
    run_montecarlo(EXAMPLE, runs=4, jobs=1, out_dir=serial, cache_dir=cache, echo=lambda s: None)
    assert strip(read_rows(serial)) == strip(rows)
    monkeypatch.setenv("STLGEN_CACHE", str(cache))     # the workers' own build cache (inherited)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=2,
                                  dashboard_address=None) as cluster:
        summary = run_montecarlo(EXAMPLE, runs=4, out_dir=tmp_path / "dask", scheduler=cluster.scheduler_address,
                                 echo=lambda s: None)
    assert summary["backend"] == "dask" and summary["chunks"] == 4     # 4 threads: a first wave of 4 chunks
    assert strip(read_rows(tmp_path / "dask")) == strip(read_rows(serial))


def strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_chunk_size_follows_the_run_time_and_keeps_the_end_balanced():
    assert chunk_size(0.1, 10_000, 4) == 20              # 2 s of work per chunk
    assert chunk_size(0.01, 1000, 4) == 63               # but at least 4 chunks per slot: ceil(1000 / 16)
    assert chunk_size(0.1, 40, 4) == 5                   # and never less than 0.5 s of work
    assert chunk_size(10.0, 10_000, 4) == 1
    assert chunk_size(1e-9, 10**9, 1) == 10_000          # capped
    assert chunk_size(0.5, 0, 8) == 1
    assert chunk_size(0.01, 1000, 1) == 200              # one slot: nothing to balance, 2 s of work per chunk


def test_an_interrupted_campaign_resumes_with_only_the_missing_runs(cache, tmp_path, local):
    _, _, rows, _ = local
    out = tmp_path / "resume"
    run_montecarlo(EXAMPLE, runs=2, jobs=1, out_dir=out, cache_dir=cache, echo=lambda s: None)
    text = (out / "runs.csv").read_text()
    (out / "runs.csv").write_text(text + text.splitlines()[1][:30])    # a row cut short by a kill
    summary = run_montecarlo(EXAMPLE, runs=4, jobs=1, out_dir=out, cache_dir=cache, echo=lambda s: None,
                             resume=True)
    # one slot: the two missing runs in one first chunk (stlgen.montecarlo.campaign.FIRST_CHUNK_ONE_SLOT)
    assert summary["resumed_runs"] == 2 and summary["completed"] == 4 and summary["chunks"] == 1
    assert strip(read_rows(out)) == strip(rows)
    assert summary["satisfied"] == 4 and summary["all_satisfied"]
    # another campaign in the same folder is refused, naming what differs
    with pytest.raises(SimulationError, match=r"another campaign \(different base_seed: 0 there, 1 now\)"):
        run_montecarlo(EXAMPLE, runs=4, jobs=1, out_dir=out, cache_dir=cache, base_seed=1, resume=True,
                       echo=lambda s: None)


def test_runs_csv_grows_as_batches_arrive(cache, tmp_path, monkeypatch):
    import stlgen.montecarlo.driver as driver  # the driver calls the campaign's execute by the name it imported

    out, seen, real = tmp_path / "grow", [], driver.execute

    def spy(executor, pending, size, on_batch):
        def counted(worker, rows):
            on_batch(worker, rows)
            seen.append(len((out / "runs.csv").read_text().splitlines()) - 1)   # rows on disk after each batch
        return real(executor, pending, size, counted)

    monkeypatch.setattr(driver, "execute", spy)
    run_montecarlo(EXAMPLE, runs=3, jobs=1, out_dir=out, cache_dir=cache, echo=lambda s: None, chunk_size=1,
                   t_end=0.2)
    assert seen == [1, 2, 3]


def test_progress_shows_outcomes_and_worker_shares():
    bar = Progress(4, [{"run": 0, "status": "ok", "satisfied": True}], enabled=True)
    bar.update("tcp://10.0.0.1:1", [{"run": 1, "status": "ok", "satisfied": False},
                                    {"run": 2, "status": "rejected", "satisfied": False}])
    bar.update("tcp://10.0.0.2:1", [{"run": 3, "status": "ok", "satisfied": True}])
    text = bar.bar.postfix
    assert "satisfied 2, failed 1, rejected 1" in text and "10.0.0.1:1 67%" in text and "10.0.0.2:1 33%" in text
    assert bar.bar.n == 4
    bar.close()
