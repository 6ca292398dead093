"""Per-agent firmware on a Cortex-M4F, measured (issue: float32, step API, sampled exchange):

  (a) executed instructions per agent step under qemu-arm (every agent's M4F object code and newlib's float libm,
      the deployment harness driving them; qemu -singlestep -d exec,nochain counts one line per instruction),
      single and double precision;
  (b) the closed loop in single vs double precision (deployment harness, exchange period = dt): robustness per task;
  (c) the longest exchange period (a whole multiple of dt) at which every task still holds;
  (d) the resource table (flash, RAM, stack) per agent.

    python benchmarks/mcu.py [--periods 12] [--max-multiple 40] [--save benchmarks/results/mcu.json]
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from stlgen.pipeline import compile_problem
from stlgen.resources import measure
from stlgen.simulate import run_deployment
from stlgen.spec import load_spec
from stlgen.verify import verify

EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"
M4F = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-std=c99", "-O2", "-fno-math-errno"]
LIBM = Path("/usr/lib/arm-none-eabi/newlib/thumb/v7e-m+fp/hard/libm.a")


def _instructions_per_step(comp, periods: int, tmp: Path) -> dict[str, float]:
    from test_firmware import _arm_closed_loop  # the same ARM build as the test

    code = comp.code
    exe_dir = tmp / comp.code.precision
    exe_dir.mkdir()
    _arm_closed_loop(comp, exe_dir, periods * comp.problem.simulation.dt)
    exe = exe_dir / "closed_loop_arm"
    syms = {}
    for line in subprocess.run(["arm-linux-gnueabihf-nm", "-S", str(exe)], capture_output=True, text=True,
                               check=True).stdout.splitlines():
        parts = line.split()
        if len(parts) == 4:
            syms[parts[3]] = (int(parts[0], 16) & ~1, int(parts[1], 16))
    entry = {syms[f"{p}_step"][0]: a for a, p in code.agent_prefixes.items()}
    lo, n = syms["step_all"]
    log = exe_dir / "trace.log"
    subprocess.run(["qemu-arm", "-cpu", "cortex-a7", "-singlestep", "-d", "exec,nochain", "-D", str(log), str(exe)],
                   check=True, capture_output=True)
    counts: dict[str, list[int]] = {a: [] for a in code.agent_prefixes}
    current, c = None, 0
    pc_re = re.compile(r"\[[0-9a-f]+/([0-9a-f]+)/")
    with open(log) as fh:
        for line in fh:
            m = pc_re.search(line)
            if not m:
                continue
            pc = int(m.group(1), 16)
            if current is None:
                if pc in entry:
                    current, c = entry[pc], 1
                continue
            if lo <= pc < lo + n:
                counts[current].append(c)
                current = None
            else:
                c += 1
    # the first two calls are the start-up rounds (dt = 0); the rest are control periods
    return {a: sum(v[2:]) / len(v[2:]) for a, v in counts.items() if len(v) > 2}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--periods", type=int, default=12, help="control periods traced under qemu")
    ap.add_argument("--max-multiple", type=int, default=40, help="longest exchange period tried, in units of dt")
    ap.add_argument("--save", type=Path, default=None, help="also write the figures as JSON to this file")
    args = ap.parse_args()
    problem = load_spec(EXAMPLE)
    comps = {p: compile_problem(problem, precision=p, target="deploy") for p in ("single", "double")}
    out: dict = {"spec": str(EXAMPLE.relative_to(ROOT))}

    tools = all(shutil.which(t) for t in ("arm-none-eabi-gcc", "arm-linux-gnueabihf-gcc", "qemu-arm"))
    if tools and LIBM.is_file():
        with tempfile.TemporaryDirectory() as tmp:
            out["instructions_per_step"] = {p: _instructions_per_step(c, args.periods, Path(tmp))
                                            for p, c in comps.items()}
        print("(a) executed instructions per agent step, M4F, under qemu:")
        for p, v in out["instructions_per_step"].items():
            print(f"    {p:6}: " + ", ".join(f"agent {a} {n:,.0f}" for a, n in v.items()))
    else:
        print("(a) skipped: arm-none-eabi-gcc, arm-linux-gnueabihf-gcc, qemu-arm and newlib are needed")

    runs = {p: run_deployment(c.design, c.built) for p, c in comps.items()}
    vers = {p: verify(comps[p].design, r) for p, r in runs.items()}
    rob = {p: {tv.agent: tv.min_robustness for tv in v.tasks} for p, v in vers.items()}
    dev = max(abs(rob["single"][a] - rob["double"][a]) for a in rob["double"])
    xdev = max(float(abs(runs["single"].x[a] - runs["double"].x[a]).max()) for a in runs["double"].x)
    out["closed_loop"] = {"satisfied": {p: bool(v.satisfied) for p, v in vers.items()}, "min_robustness": rob,
                          "max_robustness_deviation": dev, "max_state_deviation": xdev}
    print(f"(b) closed loop, exchange period = dt: single {'satisfies' if vers['single'].satisfied else 'FAILS'}, "
          f"double {'satisfies' if vers['double'].satisfied else 'FAILS'} every task; "
          f"max |robustness single - double| = {dev:.3g}, max |x single - x double| = {xdev:.3g}")

    dt = problem.simulation.dt
    longest = {}
    for p, c in comps.items():
        best = None
        for m in range(1, args.max_multiple + 1):
            r = run_deployment(c.design, c.built, exchange_period=m * dt)
            if not (r.ok and verify(c.design, r).satisfied):
                out.setdefault("first_failure", {})[p] = {"exchange_period": m * dt, "status": r.status,
                                                          "violation": r.violation}
                break
            best = m * dt
        longest[p] = best
    out["longest_exchange_period_s"] = longest
    print("(c) longest exchange period with every task satisfied (observer: forward Euler per agent, plants RK4 "
          f"dt = {dt:g}): " + ", ".join(f"{p} {v:g} s" for p, v in longest.items() if v)
          + "".join(f"; {p} fails at {f['exchange_period']:g} s ({(f['violation'] or {}).get('message', f['status'])})"
                    for p, f in out.get("first_failure", {}).items()))

    res = measure(comps["single"].laws, comps["single"].code)
    resd = measure(comps["double"].laws, comps["double"].code)
    if res and resd:
        out["resources"] = {"single": res["agents"], "double": resd["agents"]}
        print("(d) per agent (M4F, generated code only): flash text / static RAM / worst stack, single | double")
        for a in res["agents"]:
            s, d = res["agents"][a], resd["agents"][a]
            print(f"    agent {a}: {s['flash_text_bytes']} B / {s['static_ram_bytes']} B / {s['worst_stack_bytes']} B"
                  f"  |  {d['flash_text_bytes']} B / {d['static_ram_bytes']} B / {d['worst_stack_bytes']} B")
    if args.save:
        args.save.write_text(json.dumps(out, indent=2, sort_keys=True, default=str) + "\n")
        print(f"wrote {args.save}")


if __name__ == "__main__":
    main()
