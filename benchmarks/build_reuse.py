"""What a worst-case member of the case study costs to compile, with the build cache's shared objects
(stlgen.build.objects) and without them, and what one template environment per process saves in ``generate``.

- build: the simulation of ``--members`` constant-disturbance members (stlgen.montecarlo.adversarial), each built
  into a cache that already holds the nominal problem's objects (only the disturbance's file is compiled), and each
  into an empty cache (every file compiled); wall time and the compiler subprocesses' CPU time, median and min;
- generate: the case study's ``generate`` with the process's one template environment, and with a new environment
  for each call (``_environment.cache_clear()`` first: every template compiled again, as before the change);
  wall time, median of ``--repeat``, the two taking turns.

    python benchmarks/build_reuse.py OUT_DIR [--members 4] [--repeat 5]

Writes ``build_reuse.json`` (machine, date, versions) into OUT_DIR.
"""
from __future__ import annotations

import argparse
import dataclasses
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine, write_results  # noqa: E402

from stlgen.analysis.graphs import analyse  # noqa: E402
from stlgen.build.compile import build  # noqa: E402
from stlgen.codegen import c_text  # noqa: E402
from stlgen.codegen.generate import generate  # noqa: E402
from stlgen.design.assembly import design  # noqa: E402
from stlgen.laws.kernels import build_laws  # noqa: E402
from stlgen.montecarlo.adversarial import constant_family  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402

SPEC = ROOT / "examples" / "zaccherini2025.yaml"


def laws_of(problem):
    return build_laws(design(problem, analyse(problem)))


def timed(fn, *args, **kwargs) -> float:
    start = time.perf_counter()
    fn(*args, **kwargs)
    return time.perf_counter() - start


def compiler_cpu(fn, *args, **kwargs) -> tuple[float, float]:
    """(wall time, CPU time of the compiler subprocesses it waited for) of ``fn(*args, **kwargs)``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = timed(fn, *args, **kwargs)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def summary(seconds: list[float]) -> dict:
    return {"median_s": statistics.median(seconds), "min_s": min(seconds), "samples": len(seconds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    problem = load_spec(SPEC)
    members = constant_family(problem)[: args.members]
    codes = [generate(laws_of(dataclasses.replace(problem, disturbance=m.disturbance))) for m in members]
    differing = sorted({f for c in codes[1:] for f in c.files if c.files[f] != codes[0].files.get(f)})
    shared, alone = [], []
    with tempfile.TemporaryDirectory() as tmp:
        nominal = timed(build, generate(laws_of(problem)), cache_dir=Path(tmp) / "shared")
        for i, code in enumerate(codes):
            shared.append(compiler_cpu(build, code, cache_dir=Path(tmp) / "shared"))
            alone.append(compiler_cpu(build, code, cache_dir=Path(tmp) / f"alone{i}"))
    laws = laws_of(problem)
    one_env, new_env = [], []
    generate(laws)                       # the environment made and every template compiled once
    for _ in range(args.repeat):
        one_env.append(timed(generate, laws))
        c_text._environment.cache_clear()
        new_env.append(timed(generate, laws))
    builds = {"shared_objects": summary([w for w, _c in shared]), "empty_cache": summary([w for w, _c in alone]),
              "shared_objects_compiler_cpu": summary([c for _w, c in shared]),
              "empty_cache_compiler_cpu": summary([c for _w, c in alone])}
    data = {
        "machine": machine(),
        "members": [m.name for m in members],
        "files_that_differ_between_members": differing,
        "build_nominal_from_nothing_s": nominal,
        **{f"build_member_{k}": v for k, v in builds.items()},
        "generate_one_environment": summary(one_env),
        "generate_new_environment_each_call": summary(new_env),
    }
    med = {k: v["median_s"] for k, v in builds.items()}
    print(f"members differ in {differing}; a member's build (median of {len(codes)}): {med['shared_objects']:.3f} s "
          f"wall, {med['shared_objects_compiler_cpu']:.3f} s compiler CPU with the shared objects; "
          f"{med['empty_cache']:.3f} s wall, {med['empty_cache_compiler_cpu']:.3f} s compiler CPU from nothing; "
          f"generate: {data['generate_one_environment']['median_s']:.3f} s with one environment, "
          f"{data['generate_new_environment_each_call']['median_s']:.3f} s with a new one")
    write_results(args.out, "build_reuse", "native", data)


if __name__ == "__main__":
    main()
