"""Monte Carlo throughput on the case study (Section 5): B runs of one build in one C call
(``stlgen.sim.compiled.run_compiled_batch``, the runs as SIMD lanes), verification included
(``stlgen.verify.verdict``), in
one process (``--jobs 1``). For each profile and batch size B: runs per second per core (CPU time) and per
second of wall time, and the wall time per run (verification included) over a single run's loop time, measured
in the same process. Then a campaign of ``--campaign`` runs timed end to end. Writes ``montecarlo.json`` into
OUT_DIR.

    python benchmarks/montecarlo_throughput.py OUT_DIR [--sizes 1 8 64 512] [--runs 512] [--profiles fast strict]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine

from stlgen.pipeline import compile_problem
from stlgen.rng import run_seed
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify


def campaign(comp, seeds, batch: int) -> dict:
    """Simulate and verify every seed, ``batch`` runs per C call; wall and CPU seconds, satisfied count."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    satisfied = 0
    for k in range(0, len(seeds), batch):
        results = run_compiled_batch(comp.design, comp.built, seeds[k:k + batch])
        satisfied += sum(1 for r in results if verify(comp.design, r).satisfied)
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0, "satisfied": satisfied,
            "runs": len(seeds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, help="folder for montecarlo.json (not a tracked folder)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 512], help="batch sizes B")
    ap.add_argument("--runs", type=int, default=512, help="runs per batch size (a multiple of every B)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each measurement (min, median)")
    ap.add_argument("--profiles", nargs="+", default=["fast", "strict"], choices=["fast", "strict"])
    ap.add_argument("--campaign", type=int, default=1000, help="runs of the end-to-end campaign (0: skip)")
    ap.add_argument("--campaign-batch", type=int, default=128, help="B of the campaign")
    args = ap.parse_args()
    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    load_before = os.getloadavg()
    out = {"machine": machine(), "load_average_before": load_before, "profiles": {}}
    for profile in args.profiles:
        comp = compile_problem(problem, profile=profile)
        steps = int(round(problem.simulation.t_end / problem.simulation.dt))
        single_wall, single_cpu = [], []
        for _ in range(max(args.repeat, 3)):
            c0 = time.process_time()
            r = run_compiled(comp.design, comp.built)
            single_cpu.append(time.process_time() - c0)
            single_wall.append(r.wall_time_s)
        loop_cpu = min(single_cpu)
        rows = []
        for b in args.sizes:
            n = max(b, args.runs - args.runs % b)
            seeds = [run_seed(0, k) for k in range(n)]
            walls, cpus, sat = [], [], 0
            for _ in range(args.repeat):
                res = campaign(comp, seeds, b)
                walls.append(res["wall_s"] / n)
                cpus.append(res["cpu_s"] / n)
                sat = res["satisfied"]
            row = {"B": b, "runs": n, "satisfied": sat,
                   "cpu_s_per_run_min": min(cpus), "cpu_s_per_run_median": statistics.median(cpus),
                   "wall_s_per_run_min": min(walls), "wall_s_per_run_median": statistics.median(walls),
                   "runs_per_s_per_core": 1.0 / min(cpus), "runs_per_s_wall": 1.0 / min(walls),
                   "per_run_over_single_loop_cpu": min(cpus) / loop_cpu,
                   "us_per_run_step_cpu": 1e6 * min(cpus) / steps}
            rows.append(row)
            print(f"{profile:6s} B = {b:4d}: {row['runs_per_s_per_core']:7.1f} runs/s/core, "
                  f"{1e3 * row['cpu_s_per_run_min']:6.2f} ms CPU per run (median "
                  f"{1e3 * row['cpu_s_per_run_median']:.2f}), {row['per_run_over_single_loop_cpu']:.3f} x a single "
                  f"run's loop, {row['us_per_run_step_cpu']:.3f} us per run-step; {sat}/{n} satisfied", flush=True)
        entry = {"steps_per_run": steps, "single_loop_cpu_s_min": loop_cpu,
                 "single_loop_cpu_s_median": statistics.median(single_cpu),
                 "single_loop_wall_s_min": min(single_wall), "rows": rows}
        print(f"{profile:6s} single run loop: {1e3 * loop_cpu:.2f} ms CPU (median "
              f"{1e3 * statistics.median(single_cpu):.2f}), wall {1e3 * min(single_wall):.2f} ms")
        if args.campaign > 0:
            seeds = [run_seed(0, k) for k in range(args.campaign)]
            res = campaign(comp, seeds, args.campaign_batch)
            entry["campaign"] = {**res, "batch": args.campaign_batch}
            print(f"{profile:6s} campaign: {args.campaign} runs in {res['wall_s']:.2f} s wall, {res['cpu_s']:.2f} s "
                  f"CPU (B = {args.campaign_batch}, verification included), {res['satisfied']} satisfied")
        out["profiles"][profile] = entry
    out["load_average_after"] = os.getloadavg()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    path = args.out_dir / "montecarlo.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"load average before {load_before}, after {out['load_average_after']}; wrote {path}")


if __name__ == "__main__":
    main()
