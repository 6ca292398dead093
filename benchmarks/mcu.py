"""Per-agent firmware on a Cortex-M4F, measured on the board model (qemu-system-arm -M mps2-an386), in one command:

  (a) the resource table of stlgen.firmware.resources.measure (single precision over the whole horizon; double precision
      over --double-periods control periods: software double is 20x slower): flash, RAM with the caller-owned
      buffers, stack (painted, at in-range and extreme/refused samples), instructions per tick (mean, max,
      extreme) and per received packet (-icount shift=8), the packet's bytes and rate per link;
  (b) the closed loop of every agent's firmware and the plants on the board model against the host float build
      of the deployment harness (max relative difference in x), and single against double on the host;
  (c) the longest exchange period (a whole multiple of dt) at which every task still holds;

and writes the README's MCU table (between its mcu-table markers) and benchmarks/results/mcu.json, with the date,
the toolchain and the machine.

    python benchmarks/mcu.py [--double-periods 300] [--max-multiple 40] [--no-readme]
"""
from __future__ import annotations

import argparse
import datetime
import json
import platform
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stlgen.files.atomic import atomic_write  # noqa: E402
from stlgen.firmware.project import write_firmware  # noqa: E402
from stlgen.firmware.resources import measure, missing_tools  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.deployment import run_deployment  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402
from stlgen.verify.verdict import verify  # noqa: E402

EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"
README = ROOT / "README.md"
RESULTS = ROOT / "benchmarks" / "results" / "mcu.json"
BEGIN, END = "<!-- mcu-table: benchmarks/mcu.py writes this table -->", "<!-- /mcu-table -->"


def _version(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()[0].strip()
    except (OSError, subprocess.CalledProcessError):
        return "absent"


def _board_vs_host(comp) -> float:
    """Max relative difference in x between the board model's closed loop and the host float build."""
    with tempfile.TemporaryDirectory() as tmp:
        fw = write_firmware(comp.laws, comp.code, Path(tmp) / "fw", "mps2-an386")
        subprocess.run(["make", "-C", str(fw), "loop.elf"], check=True, capture_output=True)
        run = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial",
                              "none", "-semihosting-config", "enable=on,target=native", "-kernel",
                              str(fw / "loop.elf")], capture_output=True, text=True, check=True, timeout=1800)
    line = next(v for v in (run.stdout + run.stderr).splitlines() if v.startswith("x "))
    x_board = np.array([struct.unpack(">d", bytes.fromhex(v))[0] for v in line.split()[1:]])
    host = run_deployment(comp.design, comp.built, save_every=1)
    x_host = np.concatenate([host.x[a][-1] for a in comp.problem.agent_ids])
    return float(np.max(np.abs(x_board - x_host) / np.maximum(np.abs(x_host), 1.0)))


def _table(res: dict) -> str:
    s, d = res["single"]["agents"], res.get("double", {}).get("agents", {})
    head = ("| agent | instructions / tick, M4F single: mean / max / extreme | same, double (mean) | "
            "per packet received | flash single / double | RAM (of which buffers) | stack single / double | "
            "packet, rate per link |\n|---|---|---|---|---|---|---|---|")
    rows = [head]
    for a, r in s.items():
        q = d.get(a, {})
        rows.append(
            f"| {a} | {r['instructions_per_tick_mean']:,.0f} / {r['instructions_per_tick_max']:,} / "
            f"{r['instructions_per_tick_max_extreme']:,} | {q.get('instructions_per_tick_mean', float('nan')):,.0f} | "
            f"{r['instructions_per_packet_received_mean']:,.0f} | {r['flash_bytes']:,} B / "
            f"{q.get('flash_bytes', 0):,} B | {r['ram_static_bytes']:,} B ({r['ram_buffers_bytes']} B) | "
            f"{r['stack_bytes']} B / {q.get('stack_bytes', 0)} B | {r['packet_bytes']} B, "
            f"{r['packets_per_s_per_link']:g} /s x {r['links']} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--double-periods", type=int, default=300, help="control periods measured in double")
    ap.add_argument("--max-multiple", type=int, default=40, help="longest exchange period tried, in units of dt")
    ap.add_argument("--no-readme", action="store_true", help="do not rewrite the README's table")
    args = ap.parse_args()
    if missing_tools():
        sys.exit(f"needs {', '.join(missing_tools())}: apt-get install -y gcc-arm-none-eabi "
                 "libnewlib-arm-none-eabi qemu-system-arm make")
    problem = load_spec(EXAMPLE)
    comps = {p: compile_problem(problem, precision=p, target="deploy") for p in ("single", "double")}
    out: dict = {
        "spec": str(EXAMPLE.relative_to(ROOT)),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {"cpu": platform.processor() or platform.machine(), "platform": platform.platform(),
                    "python": platform.python_version()},
        "toolchain": {"gcc": _version(["arm-none-eabi-gcc", "--version"]),
                      "qemu": _version(["qemu-system-arm", "--version"])},
        "command": "python benchmarks/mcu.py",
    }
    out["resources"] = {"single": measure(comps["single"].laws, comps["single"].code),
                        "double": measure(comps["double"].laws, comps["double"].code, periods=args.double_periods)}
    print("(a) measured on the board model:\n" + _table(out["resources"]))
    out["board_vs_host_max_relative_x"] = _board_vs_host(comps["single"])
    runs = {p: run_deployment(c.design, c.built) for p, c in comps.items()}
    vers = {p: verify(comps[p].design, r) for p, r in runs.items()}
    xdev = max(float(abs(runs["single"].x[a] - runs["double"].x[a]).max()) for a in runs["double"].x)
    out["closed_loop"] = {"satisfied": {p: bool(v.satisfied) for p, v in vers.items()},
                          "max_state_deviation_single_double": xdev}
    print(f"(b) board model vs host float build: max relative difference in x "
          f"{out['board_vs_host_max_relative_x']:.3g}; host single vs double: {xdev:.3g}; "
          + ", ".join(f"{p} {'satisfies' if v.satisfied else 'FAILS'}" for p, v in vers.items()))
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
    print("(c) longest exchange period with every task satisfied: "
          + ", ".join(f"{p} {v:g} s" for p, v in longest.items() if v))
    atomic_write(RESULTS, (json.dumps(out, indent=2, sort_keys=True, default=str) + "\n").encode())
    print(f"wrote {RESULTS.relative_to(ROOT)}")
    if not args.no_readme:
        text = README.read_text()
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        atomic_write(README, (head + BEGIN + "\n" + _table(out["resources"]) + "\n" + END + tail).encode())
        print("wrote the README's MCU table")


if __name__ == "__main__":
    main()
