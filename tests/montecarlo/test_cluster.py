"""Monte Carlo on a real dask cluster on 127.0.0.1 (a `dask scheduler` and `dask worker --nthreads 2` processes):
rows identical to the local path, every worker killed mid-campaign and back, incompatible and broken workers named
before any work is sent, an unreachable scheduler a named error; and the pipeline run from four threads at once."""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from stlgen.build import objects  # noqa: E402
from stlgen.build.cache import verify_record  # noqa: E402
from stlgen.montecarlo.driver import run_montecarlo  # noqa: E402  (after the importorskip above)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"
TIMING = ("wall_time_s", "sim_time_s")
RUNS, T_END = 40, 2.0


def rows_of(out: Path) -> list[dict]:
    with open(out / "runs.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


class Cluster:
    """A scheduler and workers as separate processes (each worker under its nanny, which restarts it)."""

    def __init__(self, tmp: Path):
        self.tmp, self.procs = tmp, []
        self.file = tmp / "scheduler.json"
        self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(self.file)], os.environ)
        deadline = time.monotonic() + 60
        while not (self.file.exists() and self.file.read_text().strip()):
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.1)
        time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]

    def _start(self, args, env, cwd=None):
        self.procs.append(subprocess.Popen([sys.executable, "-m", "dask", *args], env=env, cwd=cwd,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    def add_worker(self, *, nthreads=2, env=None, cwd=None, count=1):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "STLGEN_CACHE": str(self.tmp / "worker-cache"), **(env or {})}
        with distributed.Client(self.address, timeout=30) as client:
            before = len(client.scheduler_info(n_workers=-1)["workers"])
            self._start(["worker", self.address, "--nthreads", str(nthreads), "--host", "127.0.0.1",
                         "--no-dashboard", "--local-directory", str(self.tmp / "scratch")], env, cwd)
            client.wait_for_workers(before + count, timeout=60)

    def close(self):
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    try:
        c.add_worker()
        c.add_worker()
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    run_montecarlo(EXAMPLE, runs=RUNS, jobs=2, out_dir=out, t_end=T_END, cache_dir=tmp_path_factory.mktemp("c"),
                   echo=lambda s: None)
    return rows_of(out)


def test_two_workers_with_two_threads_give_the_local_rows(cluster, local, tmp_path):
    summary = run_montecarlo(EXAMPLE, runs=RUNS, out_dir=tmp_path, scheduler=cluster.address, t_end=T_END,
                             echo=lambda s: None)
    assert rows_of(tmp_path) == local
    assert [int(r["run"]) for r in local] == list(range(RUNS))
    assert summary["backend"] == "dask" and summary["completed"] == RUNS
    assert 4 < summary["chunks"] < RUNS   # a first wave of one-run chunks (4 threads), then chunks of several runs


def test_killing_every_worker_mid_campaign_only_delays_it(cluster, local, tmp_path):
    with distributed.Client(cluster.address, timeout=30) as client:
        pids = client.run(os.getpid)
    seen = {}

    def kill_when_rows_arrive():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                n = len((tmp_path / "runs.csv").read_text().splitlines()) - 1
            except OSError:
                n = 0
            if n >= 1:
                seen["rows at kill"] = n
                for pid in pids.values():
                    os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_when_rows_arrive)
    killer.start()
    try:
        summary = run_montecarlo(EXAMPLE, runs=RUNS, out_dir=tmp_path, scheduler=cluster.address, t_end=T_END,
                                 echo=lambda s: None)
    finally:
        killer.join()
    assert 1 <= seen["rows at kill"] < RUNS
    assert rows_of(tmp_path) == local and summary["completed"] == RUNS
    with distributed.Client(cluster.address, timeout=30) as client:
        client.wait_for_workers(2, timeout=60)
        assert set(client.run(os.getpid).values()).isdisjoint(pids.values())   # both were really replaced


def _cli(*args, timeout=120):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "stlgen", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_an_unreachable_scheduler_is_a_named_error_and_writes_nothing(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]                   # closed again: nobody listens there
    out = tmp_path / "out"
    res = _cli("montecarlo", str(EXAMPLE), "--runs", "4", "--out", str(out), "--scheduler",
               f"tcp://127.0.0.1:{port}", "--connect-timeout", "1")
    assert res.returncode == 2, res.stderr
    assert f"ClusterError: cannot reach the dask scheduler at 'tcp://127.0.0.1:{port}' within 1 s" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


def test_broken_and_incompatible_workers_are_named_before_any_work(tmp_path):
    c = Cluster(tmp_path)
    out = tmp_path / "out"
    try:
        res = _cli("montecarlo", str(EXAMPLE), "--runs", "4", "--out", str(out), "--scheduler", c.address,
                   "--connect-timeout", "0.5")
        assert res.returncode == 2 and "ClusterError: the dask scheduler at" in res.stderr, res.stderr
        assert "has no workers (waited 0.5 s); start one with `dask worker" in res.stderr and not out.exists()
        with distributed.Client(c.address, timeout=30) as client:
            c.add_worker(nthreads=1, env={"CC": str(tmp_path / "no-such-cc")})
            (bad_cc,) = client.scheduler_info(n_workers=-1)["workers"]
            res = _cli("montecarlo", str(EXAMPLE), "--runs", "4", "--out", str(out), "--scheduler", c.address)
            assert res.returncode == 4, res.stderr
            assert "BuildError: 1 of 1 dask workers cannot build" in res.stderr and bad_cc in res.stderr
            assert "no-such-cc" in res.stderr and not out.exists()
            # a worker that cannot import stlgen at all: started elsewhere, with a path entry that shadows an installed
            # stlgen (as in a fresh venv where stlgen is installed) by a package that cannot be imported
            shadow = tmp_path / "no-stlgen" / "stlgen"
            shadow.mkdir(parents=True)
            shadow_code = 'raise ModuleNotFoundError("No module named \'stlgen\'", name="stlgen")\n'
            (shadow / "__init__.py").write_text(shadow_code)
            c.add_worker(nthreads=1, env={"PYTHONPATH": str(shadow.parent)}, cwd=tmp_path)
            (no_stlgen,) = set(client.scheduler_info(n_workers=-1)["workers"]) - {bad_cc}
            res = _cli("montecarlo", str(EXAMPLE), "--runs", "4", "--out", str(out), "--scheduler", c.address)
            assert res.returncode == 2, res.stderr
            assert "ClusterError: 1 of 2 dask workers are not compatible" in res.stderr
            assert f"{no_stlgen}: cannot run stlgen (ModuleNotFoundError: No module named 'stlgen')" in res.stderr
            assert bad_cc in res.stderr and "Traceback" not in res.stderr and not out.exists()
    finally:
        c.close()


THREADS = """
import json, sys
from concurrent.futures import ThreadPoolExecutor
from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.laws.kernels import build_laws
from stlgen.montecarlo.worker import perturbed_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify

base = load_spec(sys.argv[1])
def pipeline(item, cache):
    problem, _ = perturbed_problem(base, analyse(base), item, 0.05)   # another problem: another module to build
    d = design(problem, analyse(problem))
    built = build(generate(build_laws(d)), cache_dir=cache)
    result = run_compiled(d, built, seed=item, t_end=0.3)
    return {"key": built.key, "rho_max": {a: t.rho_max for a, t in d.tasks.items()}, "status": result.status,
            "final": [v.tolist()[-1] for v in result.x.values()],
            "robustness": [t.min_robustness for t in verify(d, result).tasks]}
items = [0, 2, 0, 2]   # two problems, each built by two threads at once
serial = [pipeline(i, sys.argv[2]) for i in (0, 2)]
with ThreadPoolExecutor(4) as pool:
    threaded = list(pool.map(pipeline, items, [sys.argv[3]] * 4))
print(json.dumps({"serial": serial, "threaded": threaded}))
"""


def test_design_build_and_simulate_from_four_threads_equal_serial(tmp_path):
    """In a child process, so that a crash is a failure of this test, not of the test session."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", THREADS, str(EXAMPLE), str(tmp_path / "serial"),
                          str(tmp_path / "threads")], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}: {res.stderr[-2000:]}"
    out = json.loads(res.stdout)
    serial, threaded = out["serial"], out["threaded"]
    assert serial[0]["key"] != serial[1]["key"]
    assert threaded == [serial[0], serial[1], serial[0], serial[1]]
    # one module entry per problem, and the objects the four builds shared (stlgen.build.objects) all verify
    root = tmp_path / "threads"
    modules = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name != objects.OBJECTS)
    assert modules == sorted(s["key"] for s in serial)
    shared = sorted((root / objects.OBJECTS).iterdir())
    assert shared and all(verify_record(root, e, f"object {e.name}")[0] is not None for e in shared)

