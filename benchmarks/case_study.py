"""Case study (Section 5), 25,000 RK4 steps of dt = 1e-4, measured side by side in one run:

  (a) the compiled loop (strict and fast profiles), (b) the independent reference backend (sympy + numpy),
  (c) the same closed loop as one CasADi function integrated by CasADi's own mapaccum RK4 (interpreted),

plus the ratios. Prints a table and writes benchmarks/results/case_study.json.

    python benchmarks/case_study.py [--repeat 5] [--reference-steps 25000]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from stlgen.closed_loop import casadi_rk4, initial_state  # noqa: E402
from stlgen.disturbance import DisturbanceSource  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.reference import ReferenceLaws, run_reference  # noqa: E402
from stlgen.simulate import run_compiled  # noqa: E402
from stlgen.spec import load_spec  # noqa: E402


def machine() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "casadi": ca.__version__,
            "numpy": np.__version__, "load_average": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5, help="compiled runs per profile (best is reported)")
    ap.add_argument("--reference-steps", type=int, default=25000)
    ap.add_argument("--casadi-steps", type=int, default=25000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "case_study.json"))
    args = ap.parse_args()

    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    dt, steps = 1e-4, 25000
    rows = {}
    compiled = {}
    for profile in ("strict", "fast"):
        comp = compile_problem(problem, profile=profile)
        compiled[profile] = comp
        best = min(run_compiled(comp.design, comp.built, dt=dt, t_end=steps * dt).wall_time_s for _ in range(args.repeat))
        rows[f"compiled ({profile})"] = best / steps
    d = compiled["strict"].design

    # (b) reference, same problem and design
    ref_laws = ReferenceLaws(d)
    n_ref = args.reference_steps
    res = run_reference(d, dt=dt, t_end=n_ref * dt, progress=False, laws=ref_laws)
    rows["reference (sympy + numpy)"] = res.wall_time_s / max(res.steps_done, 1)

    # (c) CasADi mapaccum RK4 over the same closed loop and the same disturbance sequence
    n_ca = args.casadi_steps
    start = time.perf_counter()
    f = casadi_rk4(compiled["strict"].laws, dt, n_ca)
    build_ca = time.perf_counter() - start
    src = DisturbanceSource(problem.disturbance, problem.agents)
    w = np.stack([src(k * dt, k, dt) for k in range(n_ca)], axis=1)
    tt = (np.arange(n_ca) * dt).reshape(1, -1)
    z0 = initial_state(d)
    start = time.perf_counter()
    zs = np.array(f(z0, tt, w))
    rows["CasADi mapaccum RK4 (interpreted)"] = (time.perf_counter() - start) / n_ca

    # the peer integrates the same closed loop: compare its states with the compiled run's samples
    c = run_compiled(d, compiled["strict"].built, dt=dt, t_end=n_ca * dt, save_every=1)
    lay = compiled["strict"].code.layout
    z_c = np.concatenate([c.x[a] for a in lay.agents] + [c.xhat[k] for k in sorted(c.xhat, key=lambda k: lay.estimates[k])], axis=1)
    peer_diff = float(np.max(np.abs(zs[:, -1] - z_c[-1])))

    base = rows["compiled (strict)"]
    fast = rows["compiled (fast)"]
    ratios = {
        "reference / compiled strict": rows["reference (sympy + numpy)"] / base,
        "reference / compiled fast": rows["reference (sympy + numpy)"] / fast,
        "casadi mapaccum / compiled strict": rows["CasADi mapaccum RK4 (interpreted)"] / base,
        "casadi mapaccum / compiled fast": rows["CasADi mapaccum RK4 (interpreted)"] / fast,
    }
    print(f"case study: {len(problem.agents)} agents, {lay.n_z} states, dt = {dt:g}")
    print(f"{'backend':40s} {'us/step':>10s} {'25,000 steps (s)':>18s}")
    for k, v in rows.items():
        print(f"{k:40s} {v * 1e6:10.2f} {v * 25000:18.3f}")
    for k, v in ratios.items():
        print(f"{k:40s} {v:10.1f} x")
    print(f"CasADi peer vs compiled, final state max |diff| = {peer_diff:.3g}; peer build {build_ca:.2f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine(), "dt": dt, "steps": steps, "seconds_per_step": rows,
                               "ratios": ratios, "reference_steps": n_ref, "casadi_steps": n_ca,
                               "casadi_peer_final_state_diff": peer_diff, "casadi_peer_build_s": build_ca},
                              indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
