"""The network bound against the runs, per shipped example: the longest exchange period at which the design's
derived bounds (T) and (O) of docs/network.md hold (stlgen design certifies no network yet: its dominance half is
not derived), and the longest exchange period seen to hold in the deployment (the agents' own code in single
precision, every task satisfied) on an ideal network (control period = exchange period, no delay, no loss) and on
the spec's own network. Prints a table and writes benchmarks/results/network_period.json.

    python benchmarks/network_period.py [SPEC ...]   (default: examples/zaccherini2025.yaml examples/stiff_funnels.yaml)
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

import casadi
import numpy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stlgen.design.network import network_design  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.problem.network import Network  # noqa: E402
from stlgen.sim.deployment import run_deployment  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402
from stlgen.verify import verify  # noqa: E402

#: issue 21's target: 100 Hz exchange, 1 kHz control, delays up to one period, 10 % losses in bursts of at most 3
TARGET = Network(exchange_period=0.01, control_period=0.001, delay=0.01, loss=0.1, burst=3)
SWEEP = (1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2)


def _holds(comp, net: Network, dt: float | None = None) -> tuple[bool, str]:
    r = run_deployment(comp.design, comp.built_module, network=net, dt=dt)
    ok = r.ok and verify(comp.design, r).satisfied
    return ok, "holds" if ok else (r.violation or {}).get("message", "a task is not satisfied")


def measure(path: Path) -> dict:
    problem = load_spec(path)
    comp = compile_problem(problem, precision="single")
    dt = problem.simulation.dt
    spec_net = problem.network
    nominal = spec_net or Network(exchange_period=dt)
    nd = network_design(comp.design, nominal)
    ideal = []
    for T in SWEEP:
        step = min(dt, T)  # the plants' RK4 step: the spec's, or the period when that is shorter
        if abs(T / step - round(T / step)) > 1e-9:
            continue
        ok, why = _holds(comp, Network(exchange_period=T), step)
        ideal.append({"exchange_period": T, "plant_dt": step, "holds": ok, "outcome": why})
    held = [s["exchange_period"] for s in ideal if s["holds"]]
    # the longest period of the sweep below which every period held (a period that holds above a failing one is
    # luck, not a limit)
    first_fail = min((s["exchange_period"] for s in ideal if not s["holds"]), default=None)
    held = [T for T in held if first_fail is None or T < first_fail]
    spec_run = None
    if spec_net is not None:
        ok, why = _holds(comp, spec_net)
        spec_run = {"network": spec_net.as_dict(), "holds": ok, "outcome": why}
    target = network_design(comp.design, TARGET)
    ok, why = _holds(comp, TARGET)
    worst = sorted(target.margins.items, key=lambda m: m.normalized)[:5]
    at_target = {"network": TARGET.as_dict(), "reason": target.reason, "bound_period": target.max_period_bound,
                 "largest_age": max(target.margins.ages.values()), "sub_funnel_margins":
                 [target.margins.mu, target.margins.mu_observer], "sender_speeds": target.margins.speeds,
                 "input_bounds": target.margins.input_bounds,
                 "drift_sups": {a: d.drift for a, d in target.inputs.dynamics.items()},
                 "worst_margins": [m.describe() for m in worst], "run": {"holds": ok, "outcome": why}}
    return {"spec": str(path.relative_to(ROOT)), "network": nominal.as_dict(), "at_target": at_target,
            "bound_period": nd.max_period_bound, "bound_sub_funnel_margins": nd.bound_margins,
            "binding": nd.margins.failing, "certified": nd.certified, "reason": nd.reason,
            "ideal_sweep": ideal, "longest_ideal_period_seen_to_hold": max(held) if held else None,
            "spec_network_run": spec_run}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", type=Path,
                    default=[ROOT / "examples" / "zaccherini2025.yaml", ROOT / "examples" / "stiff_funnels.yaml"])
    rows = [measure(p.resolve()) for p in ap.parse_args().specs]
    print(f"{'spec':<34} {'bound (T),(O)':>14} {'seen to hold':>13}  binding bound")
    for row in rows:
        seen = row["longest_ideal_period_seen_to_hold"]
        print(f"{row['spec']:<34} {row['bound_period']:>14.3g} {seen if seen else 'none':>13}  {row['binding']}")
        if row["spec_network_run"]:
            print(f"  spec's network: {row['spec_network_run']['outcome']}")
        t = row["at_target"]
        print(f"  at T = 10 ms, h = 1 ms, d <= 10 ms, 10 % loss (B = 3): {t['worst_margins'][0]}; "
              f"run: {t['run']['outcome']}")
    meta = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "machine": platform.processor() or platform.machine(), "python": platform.python_version(),
            "numpy": numpy.__version__, "casadi": casadi.__version__, "load_average": os.getloadavg()[0]}
    out = ROOT / "benchmarks" / "results" / "network_period.json"
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
