"""What one lane of each elementary function costs in a vectorised loop (issue 25: the strict profile's batches and
lane kernels spend most of their time in them, docs/performance.md, fourth pass).

A C loop over 1,024 doubles, ``#pragma omp simd``, ``y[i] = f(x[i])``, built three ways from the same source:

* ``stlgen``: the strict profile's flags, so the C names map onto stlgen's own functions (``stlgen_libm.h`` of
  this tree; with ``--ref REV`` also the header of git revision REV, the same flags, as ``stlgen@REV``);
* ``libmvec``: the fast profile's flags, so gcc calls glibc's vector functions (tables and, on x86-64-v3, FMA: what
  the strict profile may not use, docs/numerics.md);
* ``glibc scalar``: the strict flags without the mapping and without the ``omp simd`` pragma: glibc's scalar calls
  (a call of a scalar function keeps the loop scalar).

Each figure is the best of ``--rounds`` runs of every build, taking turns, each the best of 20 repeats of 200
sweeps (wall clock, ns per lane). ``--march`` builds for one or more
targets instead of ``-march=native`` (x86-64-v3: AVX2 + FMA, what a machine without AVX-512 runs).

    python benchmarks/libm_lanes.py OUT_DIR [--march native x86-64-v3] [--ref cfe1988]

Writes ``libm_lanes.json`` (machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jinja2  # noqa: E402
from case_study import machine, with_march  # noqa: E402

from stlgen import __version__  # noqa: E402
from stlgen.codegen.flags import FAST_FLAGS, STRICT_FLAGS  # noqa: E402
from stlgen.codegen.libm import LIBM_HEADER, libm_header_text  # noqa: E402

#: (name, C expression of x, the sampled interval)
FUNCTIONS = (
    ("exp", "exp(x)", -5.0, 5.0),
    ("log", "log(x)", 0.01, 100.0),
    ("log1p", "log1p(x)", -0.5, 5.0),
    ("sin", "sin(x)", -10.0, 10.0),
    ("cos", "cos(x)", -10.0, 10.0),
    ("sin + cos", "sin(x) + cos(x)", -10.0, 10.0),
    ("atan", "atan(x)", -10.0, 10.0),
    ("tanh", "tanh(x)", -3.0, 3.0),
    ("1 / x", "1.0 / x", 1.0, 3.0),
)

_BENCH = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <time.h>
#include "stlgen_libm.h"
#define N 1024
static double xs[N], ys[N];
static double sweep_ns(void (*body)(void))
{
    double best = 1e30;
    for (int rep = 0; rep < 20; ++rep) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (int k = 0; k < 200; ++k) {
            __asm__ volatile("" : : "r"(xs), "r"(ys) : "memory");
            body();
            __asm__ volatile("" : : "r"(ys) : "memory");
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        double t = ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (200.0 * N);
        best = t < best ? t : best;
    }
    return best;
}
%BODIES%
int main(void)
{
%CALLS%
    return 0;
}
"""


def _source(vectorise: bool) -> str:
    pragma = '_Pragma("omp simd")' if vectorise else ""   # glibc's scalar calls keep the loop scalar anyway
    bodies, calls = [], []
    for k, (name, expr, lo, hi) in enumerate(FUNCTIONS):
        bodies.append(f"static void body{k}(void) {{ {pragma} for (int i = 0; i < N; ++i) {{ double x = xs[i]; "
                      f"ys[i] = {expr}; }} }}")
        calls.append(f"    for (int i = 0; i < N; ++i) xs[i] = {lo!r} + ({hi!r} - {lo!r}) * (i + 0.5) / N;\n"
                     f'    printf("%s\\t%.4f\\n", "{name}", sweep_ns(body{k}));')
    return _BENCH.replace("%BODIES%", "\n".join(bodies)).replace("%CALLS%", "\n".join(calls))


def _header_at(rev: str) -> str:
    template = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:templates/libm.h.j2"], capture_output=True,
                              text=True, check=True).stdout
    return jinja2.Environment(keep_trailing_newline=True).from_string(template).render(version=__version__)


def _build(work: Path, header: str, flags: tuple[str, ...], vectorise: bool) -> Path:
    work.mkdir(parents=True, exist_ok=True)
    (work / LIBM_HEADER).write_text(header)
    (work / "bench.c").write_text(_source(vectorise))
    exe = work / "bench"
    subprocess.run(["gcc", *flags, str(work / "bench.c"), "-o", str(exe), "-lm"], check=True)
    return exe


def _time(exe: Path) -> dict[str, float]:
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    return {name: float(ns) for name, ns in (line.split("\t") for line in out.splitlines())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--march", nargs="+", default=["native", "x86-64-v3"])
    ap.add_argument("--ref", default=None, help="git revision whose libm header to time as well")
    ap.add_argument("--rounds", type=int, default=3, help="runs of every build, taking turns (the best is kept)")
    args = ap.parse_args()
    plain = tuple(f for f in STRICT_FLAGS if f != "-DSTLGEN_OWN_LIBM")
    headers = {"stlgen": libm_header_text()}
    if args.ref:
        headers[f"stlgen@{args.ref}"] = _header_at(args.ref)
    results: dict[str, dict[str, dict[str, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        exes = {}
        for march in args.march:
            for tag, header in headers.items():
                exes[march, tag] = _build(Path(tmp) / march / tag, header, with_march(STRICT_FLAGS, march), True)
            exes[march, "libmvec"] = _build(Path(tmp) / march / "fast", headers["stlgen"],
                                            with_march(FAST_FLAGS, march), True)
            exes[march, "glibc scalar"] = _build(Path(tmp) / march / "scalar", headers["stlgen"],
                                                 with_march(plain, march), False)
        for _ in range(args.rounds):        # the builds take turns, so that they share the machine's state
            for (march, tag), exe in exes.items():
                row = results.setdefault(march, {}).setdefault(tag, {})
                for name, ns in _time(exe).items():
                    row[name] = min(row.get(name, float("inf")), ns)
    columns = [*headers, "libmvec", "glibc scalar"]
    for march, row in results.items():
        print(f"-march={march}, ns per lane: " + ", ".join(columns))
        for name, *_ in FUNCTIONS:
            print(f"  {name:10s} " + "  ".join(f"{row[c][name]:7.3f}" for c in columns))
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"machine": machine(), "ref": args.ref, "rounds": args.rounds, "ns_per_lane": results}
    (args.out / "libm_lanes.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out / 'libm_lanes.json'}")


if __name__ == "__main__":
    main()
