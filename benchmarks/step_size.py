"""Step size on the shipped examples: what the a-priori guard says, where fixed-step RK4 actually holds, what the
certified step is and what it costs. Prints a table and writes benchmarks/results/step_size.json.

    python benchmarks/step_size.py [SPEC ...]      (default: examples/zaccherini2025.yaml examples/stiff_funnels.yaml)
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stlgen.laws.closed_loop import check_step_size
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.verify.certify import certify_step_size
from stlgen.verify.step_size import guard_step_size
from stlgen.verify.verdict import verify

SWEEP = (1e-3, 5e-4, 4e-4, 3e-4, 2e-4, 1e-4, 5e-5, 2.5e-5)


def measure(path: Path) -> dict:
    comp = compile_problem(load_spec(path))
    dt = comp.problem.simulation.dt
    start = time.perf_counter()
    guard = guard_step_size(comp.laws, dt)
    guard_s = time.perf_counter() - start
    old = check_step_size(comp.laws, dt, warn=False)
    sweep = []
    for h in SWEEP:
        r = run_compiled(comp.design, comp.built, dt=h)
        holds = r.ok and verify(comp.design, r).satisfied
        sweep.append({"dt": h, "status": r.status, "holds": holds, "t_stop": float(r.t[-1]) if r.t.size else 0.0})
    start = time.perf_counter()
    cert = certify_step_size(comp)
    cert_s = time.perf_counter() - start
    return {"spec": str(path.relative_to(ROOT)), "spec_dt": dt, "guard_limit": guard.limit,
            "guard_binding": guard.binding.reason if guard.binding else None, "guard_s": guard_s,
            "t0_and_observer_floor_limit": min(old.limit, old.observer_limit), "sweep": sweep,
            "recommended_dt": cert.recommended_dt, "certify_s": cert_s, "certificate": cert.message()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", type=Path,
                    default=[ROOT / "examples" / "zaccherini2025.yaml", ROOT / "examples" / "stiff_funnels.yaml"])
    rows = [measure(p.resolve()) for p in ap.parse_args().specs]
    for row in rows:
        print(f"{row['spec']}: spec dt {row['spec_dt']:g}")
        print(f"  guard at t = 0 and observer floor only: limit {row['t0_and_observer_floor_limit']:.3g} s")
        print(f"  a-priori guard (narrowest funnels):     limit {row['guard_limit']:.3g} s in {row['guard_s']:.3f} s"
              f" -- {row['guard_binding']}")
        print("  RK4 sweep: " + ", ".join(f"{s['dt']:g} {'holds' if s['holds'] else 'fails t=%.3g' % s['t_stop']}"
                                          for s in row["sweep"]))
        print(f"  certified in {row['certify_s']:.2f} s: {row['certificate']}")
    out = ROOT / "benchmarks" / "results" / "step_size.json"
    meta = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
            "load_average": os.getloadavg()[0]}
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
