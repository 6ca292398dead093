"""Monte Carlo per run-step against JAX (Section 5's case study): B runs of different disturbance seeds, the same work
on both sides (the same closed loop from the same CasADi expressions, the same agents, observer scope, dt, steps,
classic RK4, the same uniform disturbance draws of each seed), in one process run:

  (a) stlgen's batched C simulation (``stlgen.sim.compiled.run_compiled_batch``: B runs in one C call), strict and fast;
  (b) the JAX peer (``jax_peer.py``): the RK4 step translated instruction by instruction into jax.numpy, ``lax.scan``
      over the steps, ``jit``, float64, one thread (XLA_FLAGS set below unless given); the B runs as the trailing
      axis of every array (``jax``, the strong peer) and ``vmap`` over the runs (``jax_vmap``); compile time
      excluded and reported on its own.

Simulation only on both sides (no verification; stlgen keeps its per-step funnel checks, JAX has none), only the
final state kept. Times are CPU time of this process (all threads), min of ``--repeat`` round-robin repeats (medians
in the JSON); every ratio is within this run. Before timing, the JAX trajectory is checked against stlgen's strict
one (max abs difference over the saved samples). Writes ``montecarlo_jax.json`` into OUT_DIR.

    python benchmarks/montecarlo_jax.py OUT_DIR [--sizes 1 8 64 512] [--steps 25000] [--scopes all task]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
from case_study import machine  # noqa: E402
from jax_peer import build_jax_peer, stlgen_states, trajectory_difference  # noqa: E402

from stlgen.laws.layout import initial_state
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.rng import run_seed
from stlgen.sim.compiled import run_compiled_batch  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

PROFILES = ("strict", "fast")


def one_scope(problem, scope: str, args) -> dict:
    q = dataclasses.replace(problem, design=dataclasses.replace(problem.design, observer_scope=scope))
    dt, steps = q.simulation.dt, args.steps
    comp = {p: compile_problem(q, profile=p) for p in PROFILES}
    design, laws = comp["strict"].design, comp["strict"].laws
    check = trajectory_difference(comp, [run_seed(0, k) for k in range(2)], steps, args.save_every)
    print(f"observer_scope {scope}: {comp['strict'].code.layout.n_z} states, {steps} RK4 steps at dt = {dt:g}; JAX vs "
          f"stlgen over the horizon (every {args.save_every} steps, 2 runs), max |z| difference: strict "
          f"{check['strict']:.2e}, fast {check['fast']:.2e}",
          flush=True)
    peers = {"jax": build_jax_peer(laws, dt, q.disturbance, layout="trailing"),
             "jax_vmap": build_jax_peer(laws, dt, q.disturbance, layout="vmap")}
    rows = []
    for b in args.sizes:
        seeds = [run_seed(0, k) for k in range(b)]
        z0 = np.stack([initial_state(design)] * b)
        compiled, compile_wall, compile_cpu, jargs = {}, {}, {}, {}
        for name, peer in peers.items():
            w0, c0 = time.perf_counter(), time.process_time()
            compiled[name] = peer.lower(seeds, z0, steps).compile()
            compile_wall[name], compile_cpu[name] = time.perf_counter() - w0, time.process_time() - c0
            jargs[name] = peer.arguments(seeds, z0)
        cpu = {k: [] for k in (*peers, *PROFILES)}
        wall_jax, finals, done = [], {}, {}
        for _ in range(args.repeat):
            for name in peers:
                w0, c0 = time.perf_counter(), time.process_time()
                zf = compiled[name](*jargs[name]).block_until_ready()
                cpu[name].append(time.process_time() - c0)
                if name == "jax":
                    wall_jax.append(time.perf_counter() - w0)
                finals[name] = np.asarray(zf)
            for p in PROFILES:
                c0 = time.process_time()
                res = run_compiled_batch(design, comp[p].built, seeds, t_end=steps * dt, save_every=steps)
                cpu[p].append(time.process_time() - c0)
                done[p] = sum(r.steps_done == steps for r in res)
                finals[p] = stlgen_states(res, comp[p].code.layout)[:, -1]
        us = {k: {"min": 1e6 * min(v) / (b * steps), "median": 1e6 * statistics.median(v) / (b * steps)}
              for k, v in cpu.items()}
        row = {"B": b, "us_per_run_step_cpu": us,
               "jax_us_per_run_step_wall_min": 1e6 * min(wall_jax) / (b * steps),
               "jax_compile_s": {"wall": compile_wall, "cpu": compile_cpu},
               "jax_over_stlgen": {p: us["jax"]["min"] / us[p]["min"] for p in PROFILES},
               "jax_vmap_over_stlgen": {p: us["jax_vmap"]["min"] / us[p]["min"] for p in PROFILES},
               "runs_completed": done,
               "final_z_max_abs_diff_vs_strict": {k: float(np.max(np.abs(v - finals["strict"])))
                                                   for k, v in finals.items() if k != "strict"}}
        rows.append(row)
        diff = row["final_z_max_abs_diff_vs_strict"]
        print(f"  B = {b:4d}: us per run-step  JAX {us['jax']['min']:7.3f} (vmap {us['jax_vmap']['min']:7.3f})  stlgen "
              f"strict {us['strict']['min']:6.3f}  fast {us['fast']['min']:6.3f};  JAX / stlgen: strict "
              f"{row['jax_over_stlgen']['strict']:5.2f}x, fast {row['jax_over_stlgen']['fast']:5.2f}x;  JAX compile "
              f"{compile_wall['jax']:.1f} s;  final z vs strict: JAX {diff['jax']:.1e}, fast {diff['fast']:.1e}",
              flush=True)
    return {"scope": scope, "gain": q.design.observer.gain, "states": comp["strict"].code.layout.n_z, "steps": steps,
            "dt": dt, "trajectory_max_abs_diff_jax_vs": check, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, help="folder for montecarlo_jax.json (not a tracked folder)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 512], help="batch sizes B (runs per call)")
    ap.add_argument("--steps", type=int, default=25000, help="RK4 steps per run (25000: the case study's [0, 2.5])")
    ap.add_argument("--save-every", type=int, default=250, help="steps between the samples of the trajectory check")
    ap.add_argument("--repeat", type=int, default=3, help="round-robin repetitions (min and median reported)")
    ap.add_argument("--scopes", nargs="+", default=["all", "task"], choices=["all", "task"], help="observer scopes")
    args = ap.parse_args()
    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    load_before = os.getloadavg()
    out = {"machine": {**machine(), "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", "")},
           "load_average_before": load_before, "scopes": [one_scope(problem, s, args) for s in args.scopes]}
    out["load_average_after"] = os.getloadavg()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    path = args.out_dir / "montecarlo_jax.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(path)
    print(f"load average before {load_before}, after {out['load_average_after']}; wrote {path}")


if __name__ == "__main__":
    main()
