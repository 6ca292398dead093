"""Speed and scale: N = 5 (the case study), 50, 500, 5000 agents, each measured in its own process:

  analysis + design time, laws + code generation time, compile time (fresh cache), C size, peak memory, and the
  time per RK4 step of (a) the compiled loop in the strict and fast profiles (CPU time, min of --repeat runs),
  (b) the reference backend, (c) CasADi's interpreted mapaccum RK4, plus the ratios; next to a libm calibration
  measured in the same run (ns per scalar exp call, strict flags), so that ns per agent-step read as
  "exp-equivalents per agent-step" on any machine.

    python benchmarks/scale.py OUT_DIR [--sizes 5 50 500 5000] [--kind chain] [--horizon 0.5] [--march ARCH]

``--march x86-64-v3`` builds both profiles (and the calibration) for AVX2 with FMA instead of ``-march=native``:
on an AVX-512 machine, the code an AVX2 machine runs (the same core, so an approximation of such a machine, not a
measurement of one).

Prints a table and writes scale.json (scale_<march>.json with ``--march``) into OUT_DIR. The reference and the
CasADi peer are measured over fewer steps where a full horizon would take too long, and skipped (with the reason)
where even their set-up is out of reach; the compiled loop runs the whole horizon at dt = 1e-4.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


CALIBRATION_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <time.h>
double calibrate_exp(long n, double *sink)
{
    struct timespec a, b;
    double s = 0.0, x = -0.5;
    long k;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
    for (k = 0; k < n; ++k) {
        s += exp(x);
        x -= 1e-9;
    }
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
    *sink = s;
    return ((double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec)) / (double)n;
}
"""


def _with_march(flags, march: str) -> tuple[str, ...]:
    return tuple(f"-march={march}" if f == "-march=native" else f for f in flags)


def exp_calibration(repeat: int = 7, calls: int = 20_000_000, march: str = "native") -> dict:
    """ns per scalar libm exp call (a dependent sum, so calls do not overlap), strict profile flags."""
    import ctypes

    from stlgen.codegen.flags import STRICT_FLAGS

    flags = _with_march(STRICT_FLAGS, march)

    with tempfile.TemporaryDirectory(prefix="stlgen-calibrate-") as tmp:
        src, so = Path(tmp) / "calibrate.c", Path(tmp) / "calibrate.so"
        src.write_text(CALIBRATION_C)
        subprocess.run(["gcc", *flags, "-fPIC", "-shared", "-o", str(so), str(src), "-lm"], check=True)
        lib = ctypes.CDLL(str(so))
        lib.calibrate_exp.restype = ctypes.c_double
        lib.calibrate_exp.argtypes = [ctypes.c_long, ctypes.POINTER(ctypes.c_double)]
        sink = ctypes.c_double()
        ns = sorted(1e9 * lib.calibrate_exp(calls, ctypes.byref(sink)) for _ in range(repeat))
    return {"ns_per_exp_min": ns[0], "ns_per_exp_median": ns[len(ns) // 2], "repeat": repeat}


def one(n: int, kind: str, horizon: float, ref_steps: int, peer_steps: int, repeat: int, march: str) -> dict:
    import stlgen.build.compile as compile_module

    for name, flags in list(compile_module.PROFILES.items()):
        compile_module.PROFILES[name] = _with_march(flags, march)
    import numpy as np

    from stlgen.analysis.graphs import analyse
    from stlgen.build.compile import build
    from stlgen.codegen.generate import generate
    from stlgen.design.assembly import design
    from stlgen.laws.kernels import build_laws
    from stlgen.sim.compiled import run_compiled

    out: dict = {"agents": n, "kind": kind if n != 5 else "case study"}
    t0 = time.perf_counter()
    if n == 5:
        from stlgen.spec.reader import load_spec

        problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    else:
        from stlgen.spec.scenarios import scenario_problem

        problem = scenario_problem(kind, n)
    out["load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    an = analyse(problem)
    d = design(problem, an)
    out["analysis_design_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    laws = build_laws(d)
    code = generate(laws)
    out["laws_codegen_s"] = time.perf_counter() - t0
    out["kernels"] = len(laws.kernels)
    out["c_bytes"] = sum(len(v.encode()) for k, v in code.files.items() if k.endswith((".c", ".h")))
    out["c_files"] = sum(1 for k in code.files if k.endswith((".c", ".h")))
    out["states"] = code.layout.n_z
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        built = build(code, cache_dir=cache)
        out["compile_s"] = time.perf_counter() - t0
        out["generate_plus_compile_s"] = out["laws_codegen_s"] + out["compile_s"]
        fast = build(code, cache_dir=cache, profile="fast")
        dt = 1e-4
        for profile, b in (("strict", built), ("fast", fast)):
            cpu = []
            for _ in range(repeat):
                c0 = time.process_time()
                res = run_compiled(d, b, dt=dt, t_end=horizon, save_every=100)
                cpu.append(time.process_time() - c0)
            steps = max(res.steps_done, 1)
            out[f"{profile}_status"] = res.status
            out[f"{profile}_steps"] = res.steps_done
            out[f"{profile}_s"] = min(cpu)
            out[f"{profile}_ns_per_agent_step"] = min(cpu) / steps / n * 1e9
            out[f"{profile}_ns_per_agent_step_median"] = sorted(cpu)[len(cpu) // 2] / steps / n * 1e9
        out["compiled_s_per_step"] = out["strict_s"] / max(out["strict_steps"], 1)

        # (b) reference: sympy derivation per agent structure, numpy evaluation
        if ref_steps > 0 and n <= 500:
            from stlgen.reference.simulate import ReferenceLaws, run_reference

            t0 = time.perf_counter()
            ref = ReferenceLaws(d)
            out["reference_setup_s"] = time.perf_counter() - t0
            c0 = time.process_time()
            r = run_reference(d, dt=dt, t_end=ref_steps * dt, progress=False, laws=ref)
            out["reference_steps"] = r.steps_done
            out["reference_s_per_step"] = (time.process_time() - c0) / max(r.steps_done, 1)  # CPU, as the others
            out["reference_over_compiled"] = out["reference_s_per_step"] / out["compiled_s_per_step"]  # strict
        else:
            out["reference_skipped"] = "reference set-up (a sympy derivation per agent) is out of reach at this N"

        # (c) CasADi mapaccum RK4 (interpreted)
        if peer_steps > 0 and n <= 500:
            from stlgen.laws.closed_loop import casadi_rk4
            from stlgen.laws.layout import initial_state
            from stlgen.sim.disturbance import DisturbanceSource

            t0 = time.perf_counter()
            f = casadi_rk4(laws, dt, peer_steps)
            out["casadi_setup_s"] = time.perf_counter() - t0
            src = DisturbanceSource(problem.disturbance, problem.agents)
            w = np.stack([src(k * dt, k, dt) for k in range(peer_steps)], axis=1)
            tt = (np.arange(peer_steps) * dt).reshape(1, -1)
            c0 = time.process_time()
            f(initial_state(d), tt, w)
            out["casadi_steps"] = peer_steps
            out["casadi_s_per_step"] = (time.process_time() - c0) / peer_steps
            out["casadi_over_compiled"] = out["casadi_s_per_step"] / out["compiled_s_per_step"]
        else:
            out["casadi_skipped"] = "one SX function for all agents is out of reach at this N (docs/performance.md)"
    self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out["peak_rss_mb"] = self_rss / 1024
    out["peak_rss_compiler_mb"] = child_rss / 1024
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, nargs="?", help="folder for scale.json (not a tracked folder)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 50, 500, 5000])
    ap.add_argument("--kind", default="chain", choices=["chain", "ring", "grid"])
    ap.add_argument("--horizon", type=float, default=0.5, help="simulated seconds for the compiled loop")
    ap.add_argument("--repeat", type=int, default=3, help="compiled runs per profile (min and median)")
    ap.add_argument("--reference-steps", type=int, default=200)
    ap.add_argument("--casadi-steps", type=int, default=500)
    ap.add_argument("--march", default="native", help="gcc -march for both profiles (e.g. x86-64-v3: AVX2 + FMA)")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(one(args.one, args.kind, args.horizon, args.reference_steps, args.casadi_steps,
                             args.repeat, args.march)))
        return
    if args.out_dir is None:
        ap.error("OUT_DIR is required")
    load_before = os.getloadavg()
    calibration = [exp_calibration(march=args.march)]
    rows = []
    for n in args.sizes:
        cmd = [sys.executable, __file__, "--one", str(n), "--kind", args.kind, "--horizon", str(args.horizon),
               "--reference-steps", str(args.reference_steps), "--casadi-steps", str(args.casadi_steps),
               "--repeat", str(args.repeat), "--march", args.march]
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": "0"})
        if proc.returncode != 0:
            rows.append({"agents": n, "error": proc.stderr[-2000:]})
            print(f"N = {n}: failed\n{proc.stderr[-2000:]}")
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["process_s"] = time.perf_counter() - start
        rows.append(row)
        print(f"N = {n}: done in {row['process_s']:.1f} s", flush=True)

    calibration.append(exp_calibration(march=args.march))
    ns_exp = min(c["ns_per_exp_min"] for c in calibration)
    for r in rows:
        for profile in ("strict", "fast"):
            if f"{profile}_ns_per_agent_step" in r:
                r[f"{profile}_exp_equivalents_per_agent_step"] = r[f"{profile}_ns_per_agent_step"] / ns_exp
    print(f"libm calibration: {ns_exp:.2f} ns per exp call (min of the runs before and after: "
          + ", ".join(f"{c['ns_per_exp_min']:.2f}" for c in calibration) + ")")
    cols = [("agents", "N", "{:d}"), ("analysis_design_s", "design s", "{:.2f}"),
            ("laws_codegen_s", "codegen s", "{:.2f}"), ("compile_s", "compile s", "{:.2f}"),
            ("kernels", "kernels", "{:d}"), ("c_bytes", "C kB", "{:.0f}"), ("peak_rss_mb", "RSS MB", "{:.0f}"),
            ("peak_rss_compiler_mb", "gcc MB", "{:.0f}"),
            ("strict_ns_per_agent_step", "strict ns/ag", "{:.0f}"),
            ("strict_exp_equivalents_per_agent_step", "strict exp-eq", "{:.0f}"),
            ("fast_ns_per_agent_step", "fast ns/ag", "{:.0f}"),
            ("fast_exp_equivalents_per_agent_step", "fast exp-eq", "{:.0f}"),
            ("reference_over_compiled", "ref/C", "{:.0f}"), ("casadi_over_compiled", "casadi/C", "{:.1f}")]
    print(" ".join(f"{h:>13s}" for _, h, _ in cols))
    for r in rows:
        cells = []
        for key, _h, fmt in cols:
            v = r.get(key)
            if key == "c_bytes" and v is not None:
                v = v / 1024
            cells.append(f"{fmt.format(v):>13s}" if v is not None else f"{'-':>13s}")
        print(" ".join(cells))
    good = [r for r in rows if "error" not in r]
    summary = {"ns_per_exp": ns_exp}
    by_n = {r["agents"]: r for r in good}
    if 5 in by_n and 5000 in by_n:
        summary["generate_plus_compile_5000_over_5"] = (by_n[5000]["generate_plus_compile_s"]
                                                        / by_n[5]["generate_plus_compile_s"])
    if 50 in by_n and 5000 in by_n:
        summary["per_agent_step_cost_5000_over_50_strict"] = (by_n[5000]["strict_ns_per_agent_step"]
                                                              / by_n[50]["strict_ns_per_agent_step"])
    for k, v in summary.items():
        print(f"{k}: {v:.3g}")
    from case_study import machine, write_results

    write_results(args.out_dir, "scale", args.march,
                  {"machine": machine(), "load_average_before": load_before, "kind": args.kind, "march": args.march,
                   "horizon_s": args.horizon, "calibration": calibration, "rows": rows, "summary": summary},
                  indent=2)


if __name__ == "__main__":
    main()
