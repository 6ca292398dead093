"""An experiment for issue 25 ("fewer transcendental calls per stage"): does packing a single lane's independent
calls of one elementary function into one short vector make a single run's lane kernels faster?

A single run of the case study (Section 5) has one to three lanes in most lane groups, so its lane loops run one
lane at a time and every exp, log, sin, ... is a scalar call. Within one lane many calls are independent (the
smooth minimum's exps of its conjuncts, Section 2.1; the exps of the conjuncts' funnels gamma_j(t), eq.
(prescribed performance on the tasks)). ``packed_calls_body.py`` rewrites a kernel's instruction list in static
single assignment, delays the elementary functions until nothing cheap is ready and evaluates the ready calls of
one function as one ``#pragma omp simd`` loop over a small array. This script captures every lane kernel of the
case study's simulation that has such calls, writes it twice (stlgen's plain lane loop, and the packed body),
compiles both with the strict profile's flags, checks that they give the same bits and times one lane per call.

    python benchmarks/packed_calls.py OUT_DIR [--calls 2000000] [--repeat 5]

Writes ``packed_calls.json`` (machine, date, versions) into OUT_DIR. Not part of the generated code: its result
(docs/performance.md, "Strict with its own elementary functions") is why.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine  # noqa: E402
from packed_calls_body import packable, packed_statements  # noqa: E402

import stlgen.codegen.targets.sim as sim_target  # noqa: E402
from stlgen.codegen import lanes  # noqa: E402
from stlgen.codegen.flags import STRICT_FLAGS  # noqa: E402
from stlgen.codegen.libm import LIBM_HEADER, libm_header_text  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include <time.h>
void plain(long lanes, const double *const *arg, double *const *res);
void packed(long lanes, const double *const *arg, double *const *res);
static double in[%(n_in)d][%(width)d], a[%(n_out)d][%(width)d], b[%(n_out)d][%(width)d];
int main(void)
{
    const double *arg[%(n_in)d];
    double *ra[%(n_out)d], *rb[%(n_out)d];
    unsigned long long s = 88172645463325252ULL;
    long k, j, n;
    for (k = 0; k < %(n_in)d; ++k) {
        for (j = 0; j < %(width)d; ++j) {   /* arguments in (0.05, 1.05): every kernel's values finite */
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            in[k][j] = 0.05 + (double)(s >> 11) / 9007199254740992.0;
        }
        arg[k] = in[k];
    }
    for (k = 0; k < %(n_out)d; ++k) { ra[k] = a[k]; rb[k] = b[k]; }
    plain(1, arg, ra);
    packed(1, arg, rb);
    printf("%%d\n", memcmp(a, b, sizeof a) == 0);
    for (j = 0; j < 2; ++j) {
        void (*f)(long, const double *const *, double *const *) = j ? packed : plain;
        double best = 1e300;
        for (n = 0; n < %(repeat)d; ++n) {
            clock_t c = clock();
            for (k = 0; k < %(calls)d; ++k) { in[0][0] += 1e-12; f(1, arg, ra); }
            double ns = (double)(clock() - c) / CLOCKS_PER_SEC * 1e9 / %(calls)d;
            if (ns < best) best = ns;
        }
        printf("%%.3f\n", best);
    }
    return 0;
}
"""


def _kernels(problem) -> list[tuple[str, ca.Function]]:
    """The case study's lane kernels, captured while the simulation is generated."""
    seen: list[tuple[str, ca.Function]] = []
    real = sim_target.lane_kernel

    def capture(fn, symbol, gathered=frozenset(), scattered=frozenset()):
        if not gathered and not scattered:
            seen.append((symbol, fn))
        return real(fn, symbol, gathered, scattered)

    sim_target.lane_kernel = capture
    try:
        compile_problem(problem, do_build=False)
    finally:
        sim_target.lane_kernel = real
    return seen


def _packed_source(fn: ca.Function, symbol: str) -> str:
    body = lanes._lane_body(fn, symbol, frozenset(), frozenset())
    head = lanes._lane_head(fn, body, False)
    statements = packed_statements(fn, symbol, lambda k, c: f"a{k}[{c} * lanes + i]",
                                   lambda k, c: f"r{k}[{c} * lanes + i]")
    return "\n".join(["void packed(long lanes, const double *const *arg, double *const *res)", "{", *head,
                      "    for (i = 0; i < lanes; ++i) {", *statements, "    }", "}", ""])


def measure(symbol: str, fn: ca.Function, calls: int, repeat: int, work: Path) -> dict:
    plain = lanes.lane_kernel(fn, "plain")
    src = work / f"{symbol}.c"
    src.write_text('#include "stlgen_libm.h"\n#include <math.h>\n' + plain + "\n" + _packed_source(fn, symbol))
    width = max([fn.nnz_in(k) for k in range(fn.n_in())] + [fn.nnz_out(k) for k in range(fn.n_out())] + [1])
    drv = work / f"{symbol}_driver.c"
    drv.write_text(DRIVER % {"n_in": max(fn.n_in(), 1), "n_out": max(fn.n_out(), 1), "width": width,
                             "calls": calls, "repeat": repeat})
    exe = work / symbol
    subprocess.run(["gcc", *STRICT_FLAGS, f"-I{work}", str(drv), str(src), "-o", str(exe), "-lm"], check=True)
    same, plain_ns, packed_ns = subprocess.run([str(exe)], capture_output=True, text=True,
                                               check=True).stdout.split()
    calls_by_op: dict[int, int] = {}
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        if op in (ca.OP_EXP, ca.OP_LOG, ca.OP_LOG1P, ca.OP_SIN, ca.OP_COS, ca.OP_ATAN, ca.OP_TANH):
            calls_by_op[op] = calls_by_op.get(op, 0) + 1
    return {"kernel": symbol, "elementary_calls": sum(calls_by_op.values()), "same_bits": same == "1",
            "plain_ns_per_lane": float(plain_ns), "packed_ns_per_lane": float(packed_ns)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--calls", type=int, default=2_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    problem = load_spec(ROOT / "examples" / "zaccherini2025.yaml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / LIBM_HEADER).write_text(libm_header_text())
        for symbol, fn in _kernels(problem):
            if packable(fn):
                rows.append(measure(symbol, fn, args.calls, args.repeat, work))
    print(f"{'kernel':48s} {'calls':>5s} {'plain ns':>9s} {'packed ns':>9s} same bits")
    for r in rows:
        print(f"{r['kernel']:48s} {r['elementary_calls']:5d} {r['plain_ns_per_lane']:9.1f} "
              f"{r['packed_ns_per_lane']:9.1f} {r['same_bits']}")
    args.out.mkdir(parents=True, exist_ok=True)
    out = {"machine": machine(), "flags": list(STRICT_FLAGS), "calls": args.calls, "repeat": args.repeat,
           "kernels": rows}
    (args.out / "packed_calls.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out / 'packed_calls.json'}")


if __name__ == "__main__":
    main()
