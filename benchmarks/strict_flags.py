"""What a change of the strict profile's compiler flags does to the case study (the spec as written, observer scope
``task``), A/B in one process: A is the strict profile without the flags given, B with them (the default
``-fschedule-insns -fsched-pressure``: the flags the strict profile has had since the fourth pass of issue 25,
docs/performance.md). For each: a batch of ``--runs`` runs (CPU time of ``run_compiled_batch`` with the states
alone, per run) and one run's loop (CPU time), best of ``--repeat``, A and B taking turns; and whether both builds
give the same bits (a single run's states, every sample).

    python benchmarks/strict_flags.py OUT_DIR [--march x86-64-v3] [--flags "-fschedule-insns -fsched-pressure"]

Writes ``strict_flags.json`` (``strict_flags_<march>.json`` with ``--march``; machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from case_study import machine, with_march, write_results  # noqa: E402

from stlgen.build import compile as build_compile  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.compiled import run_compiled, run_compiled_batch  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

SPEC = ROOT / "examples" / "zaccherini2025.yaml"
DEFAULT_FLAGS = "-fschedule-insns -fsched-pressure"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--march", default="native", help="gcc -march instead of native (x86-64-v3: AVX2 + FMA)")
    ap.add_argument("--flags", default=DEFAULT_FLAGS, help="the flags B adds to A")
    ap.add_argument("--runs", type=int, default=128)
    ap.add_argument("--repeat", type=int, default=4)
    args = ap.parse_args()
    extra = tuple(args.flags.split())
    strict = with_march(build_compile.PROFILES["strict"], args.march)
    base = tuple(f for f in strict if f not in extra)
    comps = {}
    for tag, flags in (("A", base), ("B", base + extra)):
        build_compile.PROFILES["strict"] = flags
        comps[tag] = compile_problem(load_spec(SPEC))
    best = {tag: {"batch_ms_per_run": float("inf"), "single_loop_ms": float("inf")} for tag in comps}
    states = {}
    for _ in range(args.repeat):
        for tag, comp in comps.items():
            c0 = time.process_time()
            run_compiled_batch(comp.design, comp.built, list(range(args.runs)), signals="states")
            batch = (time.process_time() - c0) / args.runs
            c0 = time.process_time()
            single = run_compiled(comp.design, comp.built)
            loop = time.process_time() - c0
            states[tag] = np.concatenate([single.x[a] for a in sorted(single.x)]
                                         + [single.xhat[k] for k in sorted(single.xhat)], axis=1)
            best[tag]["batch_ms_per_run"] = min(best[tag]["batch_ms_per_run"], 1e3 * batch)
            best[tag]["single_loop_ms"] = min(best[tag]["single_loop_ms"], 1e3 * loop)
    same = bool(np.array_equal(states["A"].view(np.uint64), states["B"].view(np.uint64)))
    for tag, row in best.items():
        row["batch_over_single_loop"] = row["batch_ms_per_run"] / row["single_loop_ms"]
        print(f"{tag} ({'without' if tag == 'A' else 'with'} {args.flags}): batch {row['batch_ms_per_run']:.2f} ms per "
              f"run, one run's loop {row['single_loop_ms']:.2f} ms, {row['batch_over_single_loop']:.3f}x")
    print(f"A / B: batch {best['A']['batch_ms_per_run'] / best['B']['batch_ms_per_run']:.3f}, one run "
          f"{best['A']['single_loop_ms'] / best['B']['single_loop_ms']:.3f}; the same bits: {same}")
    out = {"machine": machine(), "march": args.march, "flags": list(extra), "runs": args.runs, "repeat": args.repeat,
           "without": best["A"], "with": best["B"], "same_bits": same}
    write_results(args.out, "strict_flags", args.march, out)


if __name__ == "__main__":
    main()
