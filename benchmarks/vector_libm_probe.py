"""Does the fast profile call glibc's vector libm? The case study (Section 5) built in the fast profile with three
flag sets, each in its own temporary build cache: the profile as it is (``stlgen.build.compile.PROFILES["fast"]``), the
same
with ``-D__FAST_MATH__`` (glibc's <bits/math-vector.h> declares the SIMD variants of exp, log, sin, ... only under
``__FAST_MATH__``, which gcc leaves undefined with ``-fno-finite-math-only``), and ``FAST_FLAGS`` alone (no
``-fno-finite-math-only``: the NaN/Inf checks are no longer guaranteed). For each: the number of vector libm symbols
(``_ZGV*``) the module imports and the batched simulation's CPU time per run-step (min of ``--repeat``). A
diagnostic, not a profile change: it writes ``vector_libm_probe.json`` into OUT_DIR.

    python benchmarks/vector_libm_probe.py OUT_DIR [--sizes 8 64 512] [--steps 2500]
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

import stlgen.build.compile as build  # noqa: E402
from stlgen.codegen.flags import FAST_FLAGS
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.rng import run_seed
from stlgen.sim.compiled import run_compiled_batch  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402


def vector_symbols(module_file: str) -> int:
    out = subprocess.run(["nm", "-D", module_file], capture_output=True, text=True, check=True).stdout
    return sum(1 for line in out.splitlines() if " _ZGV" in line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, help="folder for vector_libm_probe.json (not a tracked folder)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 64, 512], help="batch sizes B (runs per call)")
    ap.add_argument("--steps", type=int, default=2500, help="RK4 steps per run")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (min reported)")
    args = ap.parse_args()
    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    dt = problem.simulation.dt
    variants = {"fast profile as it is": build.PROFILES["fast"],
                "fast + -D__FAST_MATH__": (*build.PROFILES["fast"], "-D__FAST_MATH__"),
                "FAST_FLAGS without -fno-finite-math-only": FAST_FLAGS}
    rows = []
    original = build.PROFILES["fast"]
    try:
        for name, flags in variants.items():
            build.PROFILES["fast"] = tuple(flags)
            with tempfile.TemporaryDirectory(prefix="stlgen-libm-probe-") as cache:
                os.environ["STLGEN_CACHE"] = cache
                comp = compile_problem(problem, profile="fast")
                n_vec = vector_symbols(comp.built.module.__file__)
                for b in args.sizes:
                    seeds = [run_seed(0, k) for k in range(b)]
                    best, ok = float("inf"), 0
                    for _ in range(args.repeat):
                        c0 = time.process_time()
                        res = run_compiled_batch(comp.design, comp.built, seeds, t_end=args.steps * dt,
                                                 save_every=args.steps)
                        best = min(best, time.process_time() - c0)
                        ok = sum(r.ok for r in res)
                    rows.append({"variant": name, "flags": list(flags), "vector_libm_symbols": n_vec, "B": b,
                                 "us_per_run_step_cpu_min": 1e6 * best / (b * args.steps), "runs_ok": ok})
                    print(f"{name:42s} {n_vec:3d} vector libm symbols  B = {b:4d}: "
                          f"{rows[-1]['us_per_run_step_cpu_min']:.3f} us per run-step, {ok}/{b} runs ok", flush=True)
    finally:
        build.PROFILES["fast"] = original
    args.out_dir.mkdir(parents=True, exist_ok=True)
    path = args.out_dir / "vector_libm_probe.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"steps": args.steps, "load_average": os.getloadavg(), "rows": rows}, indent=2) + "\n")
    tmp.replace(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
