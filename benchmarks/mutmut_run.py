"""mutmut (automatic mutants) on chosen stlgen modules, in a temporary copy of the repository (used by
``benchmarks/mutation.py --mutmut MODULE ...``).

The copy gets a ``setup.cfg`` with a ``[mutmut]`` section: ``source_paths = stlgen/``, ``only_mutate`` = the chosen
modules, and the tests of :data:`TESTS_FOR` as the test selection. mutmut's own statistics
(``mutants/mutmut-cicd-stats.json``) and the list of surviving mutants are copied to the output folder.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: the tests that exercise each module (mutmut runs only those covering a mutated function among them)
TESTS_FOR = {
    "stlgen/verify/verdict.py": ["tests/verify/test_verify.py",
                         "tests/e2e/test_operators_e2e.py::test_verification_rejects_a_broken_observer_bound_and_a_failed_run"],
    "stlgen/stl/semantics.py": [
        "tests/stl/test_semantics.py", "tests/verify/test_verify.py", "tests/design/test_soundness.py"],
    "stlgen/stl/temporal.py": [
        "tests/stl/test_semantics.py", "tests/verify/test_verify.py", "tests/design/test_soundness.py"],
    "stlgen/stl/syntax.py": [
        "tests/stl/test_semantics.py", "tests/spec/test_parser.py", "tests/design/test_soundness.py"],
    "stlgen/analysis/graphs.py": ["tests/analysis/test_analysis.py", "tests/reference/test_design_check.py"],
    "stlgen/design/assembly.py": [
        "tests/design/test_design.py", "tests/reference/test_design_check.py", "tests/design/test_soundness.py"],
    "stlgen/laws/kernels.py": ["tests/reference/test_reference.py", "tests/codegen/test_codegen.py"],
}


def run_mutmut(root: Path, out: Path, modules: list[str], files: list[str], budget: float = 3000.0) -> int:
    unknown = [m for m in modules if m not in TESTS_FOR]
    if unknown:
        print(f"no test selection for {unknown}; known modules: {sorted(TESTS_FOR)}", file=sys.stderr)
        return 2
    tests = sorted({t for m in modules for t in TESTS_FOR[m]})
    with tempfile.TemporaryDirectory(prefix="stlgen-mutmut-") as tmp:
        copy = Path(tmp)
        for f in files:
            (copy / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / f, copy / f)
        (copy / "setup.cfg").write_text(
            "[mutmut]\nsource_paths=stlgen/\nonly_mutate=\n" + "".join(f"    {m}\n" for m in modules)
            + "pytest_add_cli_args_test_selection=\n" + "".join(f"    {t}\n" for t in tests)
            + "also_copy=\n    examples/\n    templates/\n    generated/\n    benchmarks/\n"
            + "pytest_add_cli_args=-p no:cacheprovider -n 0\n")   # one process: mutmut runs the tests itself
        env = {**os.environ, "STLGEN_CACHE": str(out / "cache")}
        start = time.perf_counter()
        try:
            proc = subprocess.run(["mutmut", "run", "--max-children", "2"], cwd=copy, env=env, capture_output=True,
                                  text=True, timeout=budget)
            tail = proc.stdout[-4000:] + proc.stderr[-4000:]
        except subprocess.TimeoutExpired as exc:
            tail = f"mutmut run exceeded {budget:g} s\n" + str(exc.stdout or "")[-2000:]
        wall = time.perf_counter() - start
        subprocess.run(["mutmut", "export-cicd-stats"], cwd=copy, env=env, capture_output=True, text=True)
        stats_file = copy / "mutants" / "mutmut-cicd-stats.json"
        stats = json.loads(stats_file.read_text()) if stats_file.is_file() else {}
        survivors = subprocess.run(["mutmut", "results"], cwd=copy, env=env, capture_output=True, text=True).stdout
    (out / "mutmut.log").write_text(tail)
    (out / "mutmut_survivors.txt").write_text(survivors)
    killed, total = stats.get("killed", 0), stats.get("total", 0)
    relevant = total - stats.get("no_tests", 0) - stats.get("skipped", 0) - stats.get("not_checked", 0)
    result = {"modules": modules, "tests": tests, "stats": stats, "wall_s": wall,
              "kill_rate_of_tested": killed / relevant if relevant else None}
    (out / "mutmut.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    print(f"survivors listed in {out / 'mutmut_survivors.txt'}")
    return 0
