"""Mutation benchmark: curated semantic mutants of the design, laws, STL, semantics, analysis and verification
modules, each applied alone to a temporary copy of the repository, then the relevant tests run there.

    python3 benchmarks/mutation.py --out /tmp/mutation [--jobs 1] [--budget 600] [--only NAME ...] [--check]
    python3 benchmarks/mutation.py --out /tmp/mutation --mutmut stlgen/verify/verdict.py   # the automatic tool

A mutant is (file, exact original snippet, replacement): a snippet that is not found exactly once makes the
mutant *not applicable* (printed as such, to be re-targeted after a refactoring). A mutant is *killed* when a test
fails (``killed`` if the first failure is an assertion, ``killed (crash)`` if it is another exception or a
collection error), *survived* when every selected test passes, *timeout* when the tests exceed the budget. Results
go to ``--out``: ``results.json`` and ``summary.md`` (never to tracked files).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from mutants import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Outcome:
    name: str
    file: str
    status: str          # killed | killed (crash) | survived | timeout | not applicable
    seconds: float
    first_failure: str   # test id and the first line of its message, or why it is not applicable


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if not f.startswith(("generated/", "docs/", "benchmarks/results/"))
            or f.startswith("generated/zaccherini2025/")]


def applicable(m: Mutant) -> str | None:
    """None if the snippet occurs exactly once in the file, else the reason."""
    text = (ROOT / m.file).read_text()
    count = text.count(m.original)
    return None if count == 1 else f"snippet found {count} times in {m.file}"


def _first_failure(junit: Path) -> tuple[str, bool]:
    """(test id and message, whether it is an assertion) of the first failed or errored test case."""
    if not junit.is_file():
        return "no test report (collection error)", False
    for case in ET.parse(junit).getroot().iter("testcase"):
        for tag in ("failure", "error"):
            node = case.find(tag)
            if node is not None:
                message = (node.get("message") or "").splitlines()[0][:200] if node.get("message") else ""
                text = (node.text or "") + message
                assertion = bool(re.search(r"AssertionError|DesignCheckError|^\s*assert |"
                                                                r"\bassert\b|Failed: DID NOT RAISE", text, re.M))
                return f"{case.get('classname')}::{case.get('name')}: {message}", assertion
    return "pytest failed without a failed test case", False


def run_mutant(m: Mutant, out: Path, budget: float, files: list[str], cache: Path) -> Outcome:
    reason = applicable(m)
    if reason is not None:
        return Outcome(m.name, m.file, "not applicable", 0.0, reason)
    with tempfile.TemporaryDirectory(prefix=f"stlgen-mutant-{m.name}-") as tmp:
        copy = Path(tmp)
        for f in files:
            (copy / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, copy / f)
        target = copy / m.file
        target.write_text(target.read_text().replace(m.original, m.replacement, 1))
        junit = copy / "junit.xml"
        env = {**os.environ, "PYTHONPATH": str(copy), "STLGEN_CACHE": str(cache), "PYTHONDONTWRITEBYTECODE": "1"}
        # --runxfail: an xfail test is run as a plain test, so a stale strict xfail that now passes (XPASS) is not
        # counted as a kill of every mutant that reaches it
        cmd = [sys.executable, "-m", "pytest", "-x", "-q", "--runxfail", "-p", "no:cacheprovider", "-n", "0",
               f"--junitxml={junit}", *m.tests]   # -n 0: one process (pyproject's addopts start a worker per core)
        start = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=budget)
        except subprocess.TimeoutExpired:
            return Outcome(m.name, m.file, "timeout", time.perf_counter() - start, f"over {budget:g} s")
        seconds = time.perf_counter() - start
        (out / "logs").mkdir(exist_ok=True)
        (out / "logs" / f"{m.name}.log").write_text(proc.stdout[-20000:] + proc.stderr[-5000:])
        if proc.returncode == 0:
            return Outcome(m.name, m.file, "survived", seconds, "")
        failure, assertion = _first_failure(junit)
        return Outcome(m.name, m.file, "killed" if assertion else "killed (crash)", seconds, failure)


def summarize(outcomes: list[Outcome]) -> tuple[str, dict]:
    counts = {s: sum(o.status == s for o in outcomes)
              for s in ("killed", "killed (crash)", "survived", "timeout", "not applicable")}
    applied = len(outcomes) - counts["not applicable"]
    killed = counts["killed"] + counts["killed (crash)"]
    rate = killed / applied if applied else 0.0
    lines = ["| mutant | file | status | s | first failure |", "|---|---|---|---|---|"]
    lines += [f"| {o.name} | {o.file} | {o.status} | {o.seconds:.1f} | {o.first_failure.replace('|', '/')} |"
              for o in outcomes]
    lines.append("")
    lines.append(f"{len(outcomes)} mutants: " + ", ".join(f"{v} {k}" for k, v in counts.items())
                 + f"; kill rate {killed}/{applied} = {100 * rate:.1f} % of the applicable ones")
    return "\n".join(lines) + "\n", {**counts, "applicable": applied, "kill_rate": rate}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for results.json, summary.md and logs")
    ap.add_argument("--jobs", type=int, default=1, help="mutants run in parallel")
    ap.add_argument("--budget", type=float, default=600.0, help="seconds of tests per mutant before a timeout")
    ap.add_argument("--only", nargs="*", default=None, help="run only these mutants (by name)")
    ap.add_argument("--check", action="store_true", help="only report which mutants apply (no tests run)")
    ap.add_argument("--mutmut", nargs="*", default=None, help="run mutmut on these modules instead (see mutmut_run)")
    args = ap.parse_args(argv)
    out = args.out.resolve()
    if out == ROOT or ROOT in out.parents:
        ap.error("--out must be outside the repository (results are never written to tracked files)")
    out.mkdir(parents=True, exist_ok=True)
    if args.mutmut is not None:
        from mutmut_run import run_mutmut

        return run_mutmut(ROOT, out, args.mutmut or ["stlgen/verify/verdict.py"], tracked_files())
    chosen = [m for m in MUTANTS if args.only is None or m.name in args.only]
    if args.check:
        for m in chosen:
            print(f"{m.name:40s} {m.file:22s} {applicable(m) or 'applicable'}")
        return 0
    files, cache = tracked_files(), out / "cache"
    cache.mkdir(exist_ok=True)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_mutant, m, out, args.budget, files, cache) for m in chosen]
        outcomes = []
        for f in futures:
            o = f.result()
            outcomes.append(o)
            print(f"{o.name:40s} {o.status:15s} {o.seconds:7.1f} s  {o.first_failure[:110]}", flush=True)
    table, totals = summarize(outcomes)
    print(table)
    (out / "summary.md").write_text(table)
    (out / "results.json").write_text(json.dumps({
        "outcomes": [asdict(o) for o in outcomes], "totals": totals, "wall_s": time.perf_counter() - start,
        "mutants": [asdict(m) for m in chosen]}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
