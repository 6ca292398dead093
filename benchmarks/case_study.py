"""Case study (Section 5), classic RK4 at dt = 1e-4, per step, side by side in one process run, for each observer
scope (``all``: the paper's ten estimators; ``task``: the default) and observer gain:

  (a) the compiled simulation, strict and fast profiles;
  (b) the peer a user writes by hand: the same closed loop as one CasADi function per RK4 step, CasADi codegen, a
      plain C loop, gcc -O3 (and the fast profile's flags, the fair peer of the fast profile);
  (c) CasADi's interpreted ``mapaccum`` RK4 of the same closed loop;
  (d) the sympy/numpy reference backend (default scope only, fewer steps).

Every implementation is run ``--repeat`` times, round-robin (the machine is shared), timed in CPU time of this
process (less disturbed by other load than wall time), and min and median are reported; the ratios use the
minima. Writes ``case_study.json`` into OUT_DIR.

    python benchmarks/case_study.py OUT_DIR [--repeat 7] [--scopes all task] [--gains printed derivative]
                                    [--march x86-64-v3]

``--march x86-64-v3`` builds stlgen's two profiles and the peer's fast flags for AVX2 with FMA instead of
``-march=native`` (the peer's -O3 has no -march) and writes ``case_study_<march>.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from casadi_peer import build_peer

from stlgen.codegen.flags import FAST_FLAGS
from stlgen.laws.closed_loop import casadi_rk4
from stlgen.laws.layout import initial_state
from stlgen.pipeline import compile_problem
from stlgen.reference.simulate import ReferenceLaws, run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.sim.disturbance import DisturbanceSource
from stlgen.spec.reader import load_spec

PEER_FLAGS = {"strict": ["-O3"], "fast": [f for f in FAST_FLAGS if f not in ("-std=c99", "-g0")]}


def machine() -> dict:
    """The machine and the versions a figure was measured with: CPU, its widest vector extension (AVX-512, AVX2:
    the strict and fast profiles' lane loops use it), compiler, Python, CasADi, numpy, stlgen, date and load."""
    import datetime
    import subprocess

    from stlgen import __version__

    cpu, flags = "", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not cpu:
                cpu = line.split(":", 1)[1].strip()
            elif line.startswith(("flags", "Features")) and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("asimd", "NEON"), ("sse2", "SSE2"))
                 if flag in flags), "unknown")
    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.splitlines()[:1]
    return {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "cpu": cpu,
            "simd": simd, "fma": "fma" in flags, "cores": os.cpu_count(), "gcc": gcc[0] if gcc else "",
            "python": platform.python_version(), "casadi": ca.__version__, "numpy": np.__version__,
            "stlgen": __version__, "load_average": os.getloadavg()}


def write_results(out_dir: Path, stem: str, march: str, data: dict, indent: int = 1) -> Path:
    """Write ``data`` as ``OUT_DIR/<stem>.json``, or ``<stem>_<march>.json`` for a ``--march`` other than native, and
    say so; returns the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / (f"{stem}.json" if march == "native" else f"{stem}_{march}.json")
    path.write_text(json.dumps(data, indent=indent) + "\n")
    print(f"wrote {path}")
    return path


def with_march(flags, march: str) -> tuple[str, ...]:
    """Compiler flags with ``-march=native`` replaced by ``-march=<march>`` (x86-64-v3: AVX2 + FMA): the benchmarks'
    ``--march`` option."""
    return tuple(f"-march={march}" if f == "-march=native" else f for f in flags)


def variant(problem, scope: str, gain: str):
    opts = problem.design
    return dataclasses.replace(problem, design=dataclasses.replace(
        opts, observer_scope=scope, observer=dataclasses.replace(opts.observer, gain=gain)))


def stats(seconds: list[float], steps: int) -> dict:
    per = [s / steps for s in seconds]
    return {"min_us": 1e6 * min(per), "median_us": 1e6 * statistics.median(per), "repeats": len(per)}


def one_variant(problem, scope, gain, args, workdir: Path) -> dict:
    dt, steps = 1e-4, args.steps
    q = variant(problem, scope, gain)
    comp = {p: compile_problem(q, profile=p) for p in ("strict", "fast")}
    d, laws = comp["strict"].design, comp["strict"].laws
    probe = run_compiled(d, comp["strict"].built, dt=dt, t_end=steps * dt, save_every=steps)
    note = None
    if not probe.ok:  # measure every implementation on the same work: the steps before the stop
        note = f"the run stops at step {probe.steps_done} ({probe.violation['message']}): timed over the steps before"
        steps = max(probe.steps_done - 1, 1)
        print(f"  note: {note}")
    src = DisturbanceSource(q.disturbance, q.agents)
    w = np.stack([src(k * dt, k, dt) for k in range(steps)])
    z0 = initial_state(d)
    t0 = time.perf_counter()
    peers = {p: build_peer(laws, dt, PEER_FLAGS[p], workdir / f"{scope}-{gain}-{p}") for p in ("strict", "fast")}
    peer_build = time.perf_counter() - t0
    runs = {"stlgen strict": [], "stlgen fast": [], "CasADi codegen loop (-O3)": [],
            "CasADi codegen loop (fast flags)": []}
    finals = {}
    for _ in range(args.repeat):
        for p in ("strict", "fast"):
            c0 = time.process_time()
            r = run_compiled(d, comp[p].built, dt=dt, t_end=steps * dt, save_every=steps)
            runs[f"stlgen {p}"].append(time.process_time() - c0)
            finals[f"stlgen {p}"] = np.concatenate([r.x[a][-1] for a in comp[p].code.layout.agents])
        for p, name in (("strict", "CasADi codegen loop (-O3)"), ("fast", "CasADi codegen loop (fast flags)")):
            sec, zf = peers[p](z0, w)
            runs[name].append(sec)
            finals[name] = zf[:comp["strict"].code.layout.n_x]
    rows = {k: stats(v, steps) for k, v in runs.items()}
    # CasADi mapaccum (interpreted), fewer repeats: it is slow
    n_ca = min(args.casadi_steps, steps)
    f = casadi_rk4(laws, dt, n_ca)
    tt = (np.arange(n_ca) * dt).reshape(1, -1)
    ww = w[:n_ca].T
    secs = []
    for _ in range(max(1, args.repeat // 3)):
        c0 = time.process_time()
        f(z0, tt, ww)
        secs.append(time.process_time() - c0)
    rows["CasADi mapaccum RK4 (interpreted)"] = stats(secs, n_ca)
    if scope == "task" and args.reference_steps > 0:
        ref = ReferenceLaws(d)
        c0 = time.process_time()
        r = run_reference(d, dt=dt, t_end=args.reference_steps * dt, progress=False, laws=ref)
        rows["reference (sympy + numpy)"] = stats([time.process_time() - c0], max(r.steps_done, 1))
    base = {p: rows[f"stlgen {p}"]["min_us"] for p in ("strict", "fast")}
    ratios = {
        "CasADi codegen loop (-O3) / stlgen strict": rows["CasADi codegen loop (-O3)"]["min_us"] / base["strict"],
        "CasADi codegen loop (fast flags) / stlgen fast":
            rows["CasADi codegen loop (fast flags)"]["min_us"] / base["fast"],
        "mapaccum / stlgen strict": rows["CasADi mapaccum RK4 (interpreted)"]["min_us"] / base["strict"],
        "mapaccum / stlgen fast": rows["CasADi mapaccum RK4 (interpreted)"]["min_us"] / base["fast"],
    }
    if "reference (sympy + numpy)" in rows:
        ratios["reference / stlgen strict"] = rows["reference (sympy + numpy)"]["min_us"] / base["strict"]
        ratios["reference / stlgen fast"] = rows["reference (sympy + numpy)"]["min_us"] / base["fast"]
    ref_final = finals["stlgen strict"]
    agreement = {k: float(np.max(np.abs(v - ref_final))) for k, v in finals.items()}
    return {"scope": scope, "gain": gain, "states": comp["strict"].code.layout.n_z, "steps": steps, "note": note,
            "us_per_step": rows, "ratios": ratios, "final_x_max_abs_diff_vs_strict": agreement,
            "peer_build_s": peer_build}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path, help="folder for case_study.json (not a tracked folder)")
    ap.add_argument("--repeat", type=int, default=7, help="runs of each compiled loop (min and median reported)")
    ap.add_argument("--steps", type=int, default=25000, help="RK4 steps of the compiled loops")
    ap.add_argument("--casadi-steps", type=int, default=5000, help="RK4 steps of the mapaccum peer")
    ap.add_argument("--reference-steps", type=int, default=1000, help="RK4 steps of the reference (0: skip)")
    ap.add_argument("--scopes", nargs="+", default=["all", "task"], choices=["all", "task"])
    ap.add_argument("--gains", nargs="+", default=["printed", "derivative"], choices=["printed", "derivative"])
    ap.add_argument("--march", default="native", help="gcc -march instead of native (x86-64-v3: AVX2 + FMA)")
    args = ap.parse_args()
    if args.march != "native":
        from stlgen.build import compile as build_compile

        for name, flags in list(build_compile.PROFILES.items()):
            build_compile.PROFILES[name] = with_march(flags, args.march)
        PEER_FLAGS["fast"] = list(with_march(PEER_FLAGS["fast"], args.march))
    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    results = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="stlgen-peer-") as tmp:
        for scope in args.scopes:
            for gain in args.gains:
                res = one_variant(problem, scope, gain, args, Path(tmp))
                results.append(res)
                print(f"\nobserver_scope {scope}, gain {gain}: {res['states']} states, RK4 dt = 1e-4")
                print(f"  {'implementation':40s} {'min us/step':>12s} {'median':>9s}")
                for k, v in res["us_per_step"].items():
                    print(f"  {k:40s} {v['min_us']:12.3f} {v['median_us']:9.3f}")
                for k, v in res["ratios"].items():
                    print(f"  {k:48s} {v:8.2f} x")
                print("  final x, max |diff| vs stlgen strict: "
                      + ", ".join(f"{k} {v:.2g}" for k, v in res["final_x_max_abs_diff_vs_strict"].items()))
    print()
    write_results(args.out_dir, "case_study", args.march, {"machine": machine(), "march": args.march,
                                                           "load_average_before": load_before, "results": results},
                  indent=2)


if __name__ == "__main__":
    main()
