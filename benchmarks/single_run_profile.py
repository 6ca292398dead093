"""Where a single run's time goes: the case study (Section 5, observer scope ``all``, gain ``printed``, RK4 at
dt = 1e-4) in the strict profile under ``perf record``, each function of the compiled simulation as a share of the
simulation's samples (the Python around the loop left out), next to the loop's CPU time per step.

    python benchmarks/single_run_profile.py OUT_DIR [--steps 400000] [--profile strict]
    python benchmarks/single_run_profile.py OUT_DIR --batch 128 --scope task [--steps 25000]
    python benchmarks/single_run_profile.py OUT_DIR --march x86-64-v3     # built for AVX2 + FMA: ..._x86-64-v3.json

``--batch B`` profiles one C call of B runs (different seeds) instead, per run-step, and writes
``batch_profile.json``; ``--scope`` picks the observer scope (default ``all``).

Needs Linux perf (``perf record``); where perf cannot sample (some virtual machines), it says so and writes the
timing alone. Writes ``single_run_profile.json`` (machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine, variant, with_march, write_results  # noqa: E402

from stlgen.build import compile as build_compile  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.compiled import run_compiled, run_compiled_batch  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

CHILD = """
import sys, time
sys.path[:0] = [{root!r}, {bench!r}]
from stlgen.build import compile as build_compile
build_compile.PROFILES[{profile!r}] = {flags!r}
from case_study import variant
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.spec.reader import load_spec
c = compile_problem(variant(load_spec({spec!r}), {scope!r}, "printed"), profile={profile!r})
if {batch} > 1:
    run_compiled_batch(c.design, c.built, list(range({batch})), dt=1e-4, t_end={steps} * 1e-4, save_every={steps})
else:
    run_compiled(c.design, c.built, dt=1e-4, t_end={steps} * 1e-4, save_every={steps})
"""


def _timing(profile: str, steps: int, scope: str, batch: int, repeat: int = 5) -> float:
    """CPU us per step (per run-step of a batch), min of ``repeat`` runs."""
    c = compile_problem(variant(load_spec(ROOT / "examples" / "zaccherini2025.yaml"), scope, "printed"),
                        profile=profile)
    best = float("inf")
    for _ in range(repeat):
        c0 = time.process_time()
        if batch > 1:
            run_compiled_batch(c.design, c.built, list(range(batch)), dt=1e-4, t_end=steps * 1e-4, save_every=steps)
        else:
            run_compiled(c.design, c.built, dt=1e-4, t_end=steps * 1e-4, save_every=steps)
        best = min(best, time.process_time() - c0)
    return 1e6 * best / (steps * batch)


def _shares(profile: str, steps: int, scope: str, batch: int) -> dict[str, float] | str:
    if shutil.which("perf") is None:
        return "perf is not installed"
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        code = CHILD.format(root=str(ROOT), bench=str(ROOT / "benchmarks"),
                            spec=str(ROOT / "examples" / "zaccherini2025.yaml"), profile=profile, steps=steps,
                            scope=scope, batch=batch, flags=build_compile.PROFILES[profile])
        rec = subprocess.run(["perf", "record", "-q", "-F", "10000", "-o", str(data), sys.executable, "-c", code],
                             capture_output=True, text=True)
        if rec.returncode != 0 or not data.exists():
            return f"perf record failed: {rec.stderr.strip()[-300:]}"
        rep = subprocess.run(["perf", "report", "-i", str(data), "--stdio", "--no-children", "--sort", "dso,symbol"],
                             capture_output=True, text=True)
    samples: dict[str, float] = {}
    for line in rep.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0].endswith("%") and "_stlgen_zaccherini2025" in parts[1] and "[.]" in parts:
            name = parts[parts.index("[.]") + 1]
            samples[name] = samples.get(name, 0.0) + float(parts[0].rstrip("%"))
    total = sum(samples.values())
    if total == 0:
        return "perf sampled nothing in the simulation"
    return {k: 100.0 * v / total for k, v in sorted(samples.items(), key=lambda kv: -kv[1]) if v / total >= 0.002}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--steps", type=int, default=400_000)
    ap.add_argument("--profile", default="strict", choices=["strict", "fast"])
    ap.add_argument("--scope", default="all", choices=["all", "task"])
    ap.add_argument("--batch", type=int, default=1, help="runs per C call (1: a single run)")
    ap.add_argument("--march", default="native", help="gcc -march instead of native (x86-64-v3: AVX2 + FMA)")
    args = ap.parse_args()
    build_compile.PROFILES[args.profile] = with_march(build_compile.PROFILES[args.profile], args.march)
    timed = 25_000 if args.batch == 1 else 5_000
    us = _timing(args.profile, timed, args.scope, args.batch)
    shares = _shares(args.profile, args.steps, args.scope, args.batch)
    what = "RK4 step" if args.batch == 1 else f"run-step of a batch of {args.batch}"
    print(f"{args.profile}, scope {args.scope}: {us:.3f} us per {what} ({timed:,} steps, min of 5)")
    if isinstance(shares, str):
        print(f"no profile: {shares}")
    else:
        for name, share in shares.items():
            print(f"  {share:5.1f} %  {name}")
    out = {"machine": machine(), "profile": args.profile, "scope": args.scope, "batch": args.batch,
           "march": args.march, "us_per_step": us, "profiled_steps": args.steps,
           "shares_percent_of_simulation_samples": shares}
    write_results(args.out, "single_run_profile" if args.batch == 1 else "batch_profile", args.march, out)


if __name__ == "__main__":
    main()
