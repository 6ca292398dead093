"""Monte Carlo on a dask cluster on this machine (loopback): runs per second against the number of worker
processes, and the driver's overhead per run.

For each worker count a `dask scheduler` and that many `dask worker --nthreads 1` processes are started on
127.0.0.1, the case study runs ``--runs`` times (shortened to ``--t-end``), and the campaign's wall time and the
driver's CPU time (this process, all threads, from the first chunk sent to the last row written) are recorded.
A last campaign of ``--overhead-runs`` very short runs (``--overhead-t-end``) on the largest cluster measures the
driver's time per run where it matters most (the target is <= 50 us per run at 10^4 runs).

    python benchmarks/cluster.py OUT_DIR [--workers 1 2 4] [--runs 200] [--t-end 0.25]
                                        [--overhead-runs 10000] [--overhead-t-end 0.002]

Prints a table and writes OUT_DIR/cluster.json. On a machine with fewer cores than workers the runs per second
stop growing at the core count (the JSON records ``os.cpu_count()`` and the load average).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"


def start_cluster(workers: int, tmp: Path, env: dict):
    file = tmp / f"scheduler-{workers}.json"
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(file)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    deadline = time.monotonic() + 60
    while not (file.exists() and file.read_text().strip()):
        if time.monotonic() > deadline:
            raise RuntimeError("the dask scheduler did not start")
        time.sleep(0.1)
    time.sleep(0.2)
    address = json.loads(file.read_text())["address"]
    procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", str(workers),
                                   "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard",
                                   "--local-directory", str(tmp / "scratch")], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(workers, timeout=120)
    return address, procs


def stop(procs) -> None:
    for p in reversed(procs):
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def campaign(scheduler, runs: int, t_end: float, out: Path, **kw) -> dict:
    from stlgen.montecarlo.driver import run_montecarlo

    s = run_montecarlo(EXAMPLE, runs=runs, out_dir=out, scheduler=scheduler, t_end=t_end, echo=lambda _: None,
                       progress=False, **kw)
    return {"runs": runs, "t_end": t_end, "wall_s": s["wall_time_s"], "runs_per_s": runs / s["wall_time_s"],
            "chunks": s["chunks"], "driver_cpu_s": s["driver_cpu_s"],
            "driver_us_per_run": s["driver_cpu_us_per_run"], "completed": s["completed"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="folder for cluster.json (and the campaigns' outputs)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--t-end", type=float, default=0.25)
    ap.add_argument("--overhead-runs", type=int, default=10_000)
    ap.add_argument("--overhead-t-end", type=float, default=0.002)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="stlgen-bench-cluster-"))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "STLGEN_CACHE": str(tmp / "cache")}
    os.environ["STLGEN_CACHE"] = env["STLGEN_CACHE"]
    results = {"cpu_count": os.cpu_count(), "load_average_before": os.getloadavg(), "local": None, "dask": []}
    results["local"] = campaign(None, args.runs, args.t_end, tmp / "local", jobs=1)
    print(f"local, 1 process: {results['local']['runs_per_s']:.1f} runs/s")
    for n in args.workers:
        address, procs = start_cluster(n, tmp, env)
        try:
            campaign(address, 2 * n, args.t_end, tmp / f"warm-{n}")           # each worker builds once
            r = {"workers": n, **campaign(address, args.runs, args.t_end, tmp / f"dask-{n}")}
            if n == max(args.workers) and args.overhead_runs:
                results["overhead"] = {"workers": n, **campaign(address, args.overhead_runs, args.overhead_t_end,
                                                                tmp / "overhead")}
        finally:
            stop(procs)
        results["dask"].append(r)
        print(f"dask, {n} worker processes: {r['runs_per_s']:.1f} runs/s, {r['chunks']} chunks, "
              f"driver {r['driver_us_per_run']:.0f} us/run")
    if "overhead" in results:
        o = results["overhead"]
        print(f"driver overhead at {o['runs']} runs ({o['workers']} workers, t_end {o['t_end']}): "
              f"{o['driver_us_per_run']:.1f} us/run ({o['chunks']} chunks, {o['runs_per_s']:.0f} runs/s)")
    results["load_average_after"] = os.getloadavg()
    (args.out / "cluster.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out / 'cluster.json'}")


if __name__ == "__main__":
    main()
