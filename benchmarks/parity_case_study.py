"""Parity and speed of the two backends on the paper's case study (Section 5) over the full horizon.

    python benchmarks/parity_case_study.py OUT_DIR [--dt 1e-4] [--t-end 2.5] [--spec examples/zaccherini2025.yaml]

Runs the compiled C simulation (``stlgen.sim.compiled.run_compiled``) and the independent sympy/numpy reference
(``stlgen.reference.simulate.run_reference``) with the same settings, prints the maximum absolute differences over all
samples of x, x_hat and u (and of w, e^psi, the observer errors), the wall times and their ratio, and writes
``parity_case_study.json`` into OUT_DIR.

The problem is read from ``examples/zaccherini2025.yaml`` (or ``--spec``) through :func:`stlgen.spec.reader.load_spec`.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine  # noqa: E402

DEFAULT_SPEC = ROOT / "examples" / "zaccherini2025.yaml"


def load_problem(spec: Path):
    from stlgen.spec.reader import load_spec

    return load_spec(spec), str(spec.relative_to(ROOT) if spec.is_relative_to(ROOT) else spec)


def max_abs(a, b) -> float:
    return max((float(np.max(np.abs(a[k] - b[k]))) if a[k].size else 0.0 for k in a), default=0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", type=Path, default=DEFAULT_SPEC)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--t-end", type=float, default=2.5)
    ap.add_argument("--save-every", type=int, default=None)
    ap.add_argument("--method", default=None)
    ap.add_argument("out_dir", type=Path, help="folder for parity_case_study.json (not a tracked folder)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)

    from stlgen.analysis.graphs import analyse
    from stlgen.build.compile import PROFILES, build
    from stlgen.codegen.flags import STRICT_FLAGS
    from stlgen.codegen.generate import generate
    from stlgen.design.assembly import design
    from stlgen.laws.kernels import build_laws
    from stlgen.reference.simulate import ReferenceLaws, run_reference
    from stlgen.sim.compiled import run_compiled

    problem, source = load_problem(args.spec)
    d = design(problem, analyse(problem))
    t0 = time.perf_counter()
    laws = build_laws(d)
    with tempfile.TemporaryDirectory(prefix="stlgen-parity-") as cache:
        built = build(generate(laws), cache_dir=cache)
        c_prepare = time.perf_counter() - t0
        kw = dict(dt=args.dt, t_end=args.t_end, save_every=args.save_every, method=args.method)
        c = run_compiled(d, built, **kw)
        # the sensitivity run (docs/numerics.md, "Parity with the reference"): every transcendental one ulp off
        PROFILES["strict-nudged"] = STRICT_FLAGS + ("-DSTLGEN_LIBM_NUDGE",)
        nudged = run_compiled(d, build(built.code, profile="strict-nudged", cache_dir=cache), **kw)
    t0 = time.perf_counter()
    ref_laws = ReferenceLaws(d)
    r_prepare = time.perf_counter() - t0
    r = run_reference(d, progress=not args.no_progress, laws=ref_laws, **kw)

    n = min(c.t.size, r.t.size)

    def cut(m):
        return {k: v[:n] for k, v in m.items()}

    diffs = {
        "x": max_abs(cut(r.x), cut(c.x)),
        "xhat": max_abs(cut(r.xhat), cut(c.xhat)),
        "u": max_abs(cut(r.u), cut(c.u)),
        "w": max_abs(cut(r.w), cut(c.w)),
        "e": max_abs(cut(r.e), cut(c.e)),
        "observer_error": max_abs(cut(r.observer_error), cut(c.observer_error)),
        "robustness_estimated": max_abs(cut(r.robustness_estimated), cut(c.robustness_estimated)),
        "tightened_funnel": max_abs(cut(r.tightened_funnel), cut(c.tightened_funnel)),
    }
    sensitivity = {k: max_abs(getattr(nudged, k), getattr(c, k)) for k in ("x", "xhat", "u")}
    u_scale = max(float(np.max(np.abs(v))) for v in c.u.values())
    steps = max(c.steps_done, 1)
    result = {
        "problem": problem.name,
        "source": source,
        "dt": c.dt, "t_end": c.t_end, "method": c.method, "seed": c.seed, "steps": c.steps,
        "samples": int(n),
        "status": {"c": c.status, "reference": r.status},
        "steps_done": {"c": c.steps_done, "reference": r.steps_done},
        "max_abs_difference": diffs,
        "sensitivity_run_max_abs_difference": sensitivity,
        "reference_over_sensitivity": {k: diffs[k] / sensitivity[k] if sensitivity[k] else None for k in sensitivity},
        "max_abs_u": u_scale,
        "wall_time_s": {"c": c.wall_time_s, "reference": r.wall_time_s,
                        "c_prepare": c_prepare, "reference_prepare": r_prepare},
        "per_step_us": {"c": 1e6 * c.wall_time_s / steps, "reference": 1e6 * r.wall_time_s / max(r.steps_done, 1)},
        "ratio_reference_over_c": r.wall_time_s / c.wall_time_s if c.wall_time_s > 0 else None,
        "machine": {**machine(), "platform": platform.platform(), "build_flags": list(built.flags)},
        "violation": {"c": c.violation, "reference": r.violation},
    }
    print(f"case study from {source}: dt = {c.dt:g}, t_end = {c.t_end:g}, {c.steps} {c.method} steps, "
          f"{n} samples")
    print(f"status: C {c.status}, reference {r.status}")
    for k, v in diffs.items():
        print(f"  max |reference - C| {k:22s} {v:.3e}")
    print(f"  (max |u| = {u_scale:.3g})")
    for k, v in sensitivity.items():
        print(f"  sensitivity run (every transcendental 1 ulp off): max |nudged - C| {k:5s} {v:.3e}, reference / "
              f"sensitivity {diffs[k] / v if v else float('nan'):.2f}")
    print(f"wall time: C {c.wall_time_s:.4f} s ({result['per_step_us']['c']:.2f} us/step), reference "
          f"{r.wall_time_s:.2f} s ({result['per_step_us']['reference']:.0f} us/step), ratio "
          f"{result['ratio_reference_over_c']:.0f}x; preparation: C {c_prepare:.2f} s (laws + codegen + gcc), "
          f"reference {r_prepare:.2f} s (sympy)")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    out = args.out_dir / "parity_case_study.json"
    out.write_text(json.dumps(result, indent=2, sort_keys=True, default=str) + "\n")
    print(f"wrote {out}")
    return 0 if c.status == r.status else 1


if __name__ == "__main__":
    sys.exit(main())
