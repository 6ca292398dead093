"""What a lane kernel call costs for 1, 2, ..., 32 lanes: why a single run's lane groups of a few lanes run on padded
copies of their buffers (stlgen.codegen.targets.sim.PAD_LANES, docs/performance.md).

The case study's simulation (Section 5, observer scope ``all``, gain ``printed``) is generated, its lanes file is
compiled with the strict profile's flags together with a small C driver, and the driver times each plain lane
kernel of the actuation and observer groups (the groups a single run evaluates with vectorised lane loops) at
every lane count: a loop over lanes runs whole vectors and then the remainder, lane by lane, so a remainder lane
costs about a whole vector's time.

    python benchmarks/lane_widths.py OUT_DIR [--calls 1000000] [--repeat 3]

Writes ``lane_widths.json`` (machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine, variant  # noqa: E402

from stlgen.codegen.flags import STRICT_FLAGS  # noqa: E402
from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

LANES = list(range(1, 17)) + [20, 24, 32, 128, 640]

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
void %(symbol)s(long lanes, const double *const *arg, double *const *res);
static double in[%(n_in)d][%(width)d], out[%(n_out)d][%(width)d];
int main(int argc, char **argv)
{
    const long calls = atol(argv[1]);
    const double *arg[%(n_in)d];
    double *res[%(n_out)d];
    unsigned long long s = 88172645463325252ULL;
    long k, j, r;
    for (k = 0; k < %(n_in)d; ++k) {
        for (j = 0; j < %(width)d; ++j) {   /* arguments in (0.05, 1.05): finite values in every kernel */
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            in[k][j] = 0.05 + (double)(s >> 11) / 9007199254740992.0;
        }
        arg[k] = in[k];
    }
    for (k = 0; k < %(n_out)d; ++k) res[k] = out[k];
    for (k = 2; k < argc; ++k) {
        const long lanes = atol(argv[k]);
        struct timespec a, b;
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
        for (r = 0; r < calls; ++r) {
            %(symbol)s(lanes, arg, res);
            __asm__ volatile("" ::: "memory");
        }
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
        printf("%%ld %%.3f\n", lanes, ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / (double)calls);
    }
    return 0;
}
"""


def _kernels(lanes_c: str) -> list[tuple[str, int, int]]:
    """(symbol, inputs, outputs) of every plain actuation and observer lane kernel, from the comment each has."""
    found = []
    for m in re.finditer(r"/\* (\w+_lane\d+_(?:actuation|observer)): (.*?) -> (.*?) \*/", lanes_c):
        found.append((m.group(1), len(m.group(2).split(", ")), len(m.group(3).split(", "))))
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    code = compile_problem(variant(load_spec(ROOT / "examples" / "zaccherini2025.yaml"), "all", "printed"),
                           do_build=False).code
    lanes_name = next(k for k in code.files if k.endswith("_lanes.c"))
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, text in code.files.items():
            (d / name).write_text(text)
        for symbol, n_in, n_out in _kernels(code.files[lanes_name]):
            driver = d / f"{symbol}_driver.c"
            driver.write_text(DRIVER % {"symbol": symbol, "n_in": n_in, "n_out": n_out, "width": 16 * max(LANES)})
            exe = d / symbol
            subprocess.run(["gcc", *STRICT_FLAGS, "-I", str(d), str(d / lanes_name), str(driver), "-o", str(exe),
                            "-lm"], check=True)
            best: dict[int, float] = {}
            for _ in range(args.repeat):
                run = subprocess.run([str(exe), str(args.calls), *map(str, LANES)], capture_output=True, text=True,
                                     check=True)
                for line in run.stdout.split("\n"):
                    if line:
                        lanes, ns = line.split()
                        best[int(lanes)] = min(best.get(int(lanes), float("inf")), float(ns))
            rows[symbol] = best
            print(symbol, "  ".join(f"{k}: {v:.1f}" for k, v in sorted(best.items())), "(ns per call)")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"machine": machine(), "flags": list(STRICT_FLAGS), "calls": args.calls, "repeat": args.repeat,
              "ns_per_call": {s: {str(k): v for k, v in sorted(r.items())} for s, r in rows.items()}}
    (args.out / "lane_widths.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out / 'lane_widths.json'}")


if __name__ == "__main__":
    main()
