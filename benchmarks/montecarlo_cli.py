"""Issue 25's Monte Carlo target as a user meets it: ``stlgen montecarlo examples/zaccherini2025.yaml --runs 128
--jobs 1`` (the default, strict profile), per run, against one run's loop of the same problem in the same profile.

Two figures per repetition: the campaign's own time (the command's line "128 runs in X s": the runs, their
verification and the rows written) and the whole command's CPU time (start-up, design, build-cache lookup and the
histogram included), each divided by the runs and by the single loop's CPU time (min of 5 runs in this process).

    python benchmarks/montecarlo_cli.py OUT_DIR [--runs 128] [--repeat 3]

Writes ``montecarlo_cli.json`` (machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import json
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine  # noqa: E402

from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.compiled import run_compiled  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

SPEC = ROOT / "examples" / "zaccherini2025.yaml"


def _single_loop() -> float:
    comp = compile_problem(load_spec(SPEC))
    best = float("inf")
    for _ in range(5):
        c0 = time.process_time()
        run_compiled(comp.design, comp.built)
        best = min(best, time.process_time() - c0)
    return best


def _command(runs: int) -> tuple[float, float]:
    """(the campaign's seconds from its own line, the whole command's CPU seconds)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-m", "stlgen", "montecarlo", str(SPEC), "--runs", str(runs),
                               "--jobs", "1", "--out", tmp], capture_output=True, text=True, check=True, cwd=ROOT)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    found = re.search(r"(\d+) runs in ([0-9.]+) s", proc.stdout + proc.stderr)
    if not found:
        raise RuntimeError(f"no 'runs in' line in the command's output:\n{proc.stdout}{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return float(found.group(2)), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--runs", type=int, default=128)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    loop = _single_loop()
    reps = [_command(args.runs) for _ in range(args.repeat)]
    campaign, whole = min(r[0] for r in reps), min(r[1] for r in reps)
    out = {"machine": machine(), "runs": args.runs, "single_loop_cpu_s": loop,
           "campaign_s_min": campaign, "command_cpu_s_min": whole, "repeats": [list(r) for r in reps],
           "campaign_per_run_over_single_loop": campaign / args.runs / loop,
           "command_per_run_over_single_loop": whole / args.runs / loop}
    print(f"single loop {1e3 * loop:.1f} ms CPU; campaign {campaign:.2f} s = "
          f"{out['campaign_per_run_over_single_loop']:.3f} x the loop per run; whole command {whole:.2f} s CPU = "
          f"{out['command_per_run_over_single_loop']:.3f} x")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "montecarlo_cli.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out / 'montecarlo_cli.json'}")


if __name__ == "__main__":
    main()
