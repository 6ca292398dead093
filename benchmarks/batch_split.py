"""Where a Monte Carlo batch's time goes, and what the third pass of issue 25 changed in it (docs/performance.md):
the case study as ``stlgen montecarlo`` runs it (the spec as written, strict), one batch of B runs of different
seeds per call, in this process.

For each variant, the best of ``--repeat`` calls (the variants take turns, so that they share the machine's load):
the C call (its wall time), the rest of ``run_compiled_batch`` (the arrays, each run's exact conjunct values and
its result) and the verification of every run (``verify_runs``), each per run. The variants:

* ``rows, states``: what a campaign runs now: the kernels' row form, only the states saved;
* ``rows, all``: every signal saved;
* ``copies, all``: the gathers and scatters of the lane kernels' copying form (``ROWS_RUNS`` raised, another build);
* ``fast, rows, states``: the first, built in the fast profile (glibc's vector libm, with its tables and, on
  x86-64-v3, FMA: what stlgen's own functions may not use in strict, docs/numerics.md).

And one run's loop (``run_compiled``, CPU time, best of ``--repeat``), the denominator of issue 25's Monte Carlo
target: each variant's batch (C call, the rest, verification) per run over it, the fast variant's over the fast
profile's own loop.

    python benchmarks/batch_split.py OUT_DIR [--runs 128] [--repeat 5] [--march x86-64-v3]

``--march x86-64-v3`` builds both profiles for AVX2 with FMA instead of ``-march=native`` (what a machine
without AVX-512 runs). Writes ``batch_split.json`` (``batch_split_<march>.json`` with ``--march``; machine, date,
versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine, with_march, write_results  # noqa: E402

from stlgen.build import compile as build_compile  # noqa: E402
from stlgen.codegen.targets import sim as sim_target  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.compiled import run_compiled, run_compiled_batch  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402
from stlgen.verify.verdict import verify_runs  # noqa: E402

SPEC = ROOT / "examples" / "zaccherini2025.yaml"


def _builds():
    rows = compile_problem(load_spec(SPEC))
    saved = sim_target.ROWS_RUNS
    sim_target.ROWS_RUNS = 10**9         # the copying form for every batch
    try:
        copies = compile_problem(load_spec(SPEC))
    finally:
        sim_target.ROWS_RUNS = saved
    fast = compile_problem(load_spec(SPEC), profile="fast")
    return {"rows, states": (rows, "states"), "rows, all": (rows, "all"), "copies, all": (copies, "all"),
            "fast, rows, states": (fast, "states")}


def _once(comp, signals: str, runs: int) -> tuple[float, float, float]:
    start = time.perf_counter()
    results = run_compiled_batch(comp.design, comp.built, list(range(runs)), signals=signals)
    mid = time.perf_counter()
    verify_runs(comp.design, results)
    end = time.perf_counter()
    c_call = results[0].wall_time_s * runs
    return c_call / runs, (mid - start - c_call) / runs, (end - mid) / runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--runs", type=int, default=128)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--march", default="native", help="gcc -march of both profiles (x86-64-v3: AVX2 + FMA)")
    args = ap.parse_args()
    for profile in ("strict", "fast"):
        build_compile.PROFILES[profile] = with_march(build_compile.PROFILES[profile], args.march)
    builds = _builds()
    best: dict[str, list[float]] = {name: [float("inf")] * 3 for name in builds}
    loops = {"strict": float("inf"), "fast": float("inf")}
    for _ in range(args.repeat):
        for name, (comp, signals) in builds.items():
            best[name] = [min(a, b) for a, b in zip(best[name], _once(comp, signals, args.runs), strict=True)]
        for profile, variant in (("strict", "rows, states"), ("fast", "fast, rows, states")):
            comp = builds[variant][0]
            c0 = time.process_time()
            run_compiled(comp.design, comp.built)
            loops[profile] = min(loops[profile], time.process_time() - c0)
    loop = loops["strict"]

    def over_loop(name: str) -> float:
        return loops["fast"] if name.startswith("fast") else loop

    rows = {name: {"c_call_ms_per_run": 1e3 * c, "python_batch_ms_per_run": 1e3 * p, "verify_ms_per_run": 1e3 * v,
                   "batch_per_run_over_single_loop": (c + p + v) / over_loop(name)}
            for name, (c, p, v) in best.items()}
    print(f"one run's loop {1e3 * loop:.2f} ms CPU (fast profile: {1e3 * loops['fast']:.2f})")
    for name, r in rows.items():
        print(f"{name:13s}: C call {r['c_call_ms_per_run']:.2f} ms per run, the rest of run_compiled_batch "
              f"{r['python_batch_ms_per_run']:.2f}, verify_runs {r['verify_ms_per_run']:.2f}: "
              f"{r['batch_per_run_over_single_loop']:.3f}x the loop")
    out = {"machine": machine(), "march": args.march, "runs": args.runs, "repeat": args.repeat,
           "single_loop_ms": 1e3 * loop, "fast_single_loop_ms": 1e3 * loops["fast"], "variants": rows}
    write_results(args.out, "batch_split", args.march, out)


if __name__ == "__main__":
    main()
