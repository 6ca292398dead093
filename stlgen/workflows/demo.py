"""``stlgen demo``: the paper's case study (Section 5) end to end, check -> design -> generate -> build ->
simulate (compiled) -> verify -> figures, everything written under one folder."""
from __future__ import annotations

import json
import time
from importlib import resources
from pathlib import Path
from typing import Callable

from stlgen.codegen.generate import write
from stlgen.figures.closed_loop import closed_loop_figures, funnel_figures
from stlgen.figures.paper import paper_figures
from stlgen.files.atomic import check_output_dir
from stlgen.files.lock import folder_lock
from stlgen.files.result_set import ResultSet
from stlgen.pipeline import Timings, compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.sim.trajectory import save
from stlgen.spec.reader import load_spec
from stlgen.verify.certify import certify_step_size
from stlgen.verify.diagnose import classify_violation
from stlgen.verify.verdict import verify


def example_path() -> Path:
    """examples/zaccherini2025.yaml of the source tree, or the copy installed with the package."""
    here = Path(__file__).resolve().parents[2] / "examples" / "zaccherini2025.yaml"
    if here.is_file():
        return here
    return Path(str(resources.files("stlgen.examples").joinpath("zaccherini2025.yaml")))


def run_demo(out_dir: str | Path, *, spec: str | Path | None = None, echo=print,
             progress: Callable[[str], None] | None = None, force: bool = False) -> bool:
    """Run the whole pipeline; True iff the run completed, every task is satisfied and the observer bound held.

    ``progress`` is told each stage's name as it starts, then ``figures: <name>`` for each figure. Every file is
    written atomically; ``report.json``, written last, records the run id and the SHA-256 of every other file
    (``stlgen.files.result_set.load_results`` checks them). ``force``: as ``stlgen generate --force`` for
    ``generated``."""

    out = check_output_dir(out_dir)
    with folder_lock(out):  # one writer: held from the first file to the record
        return _demo(out, spec=spec, echo=echo, progress=progress, force=force)


def _demo(out: Path, *, spec, echo, progress, force: bool) -> bool:
    tm = Timings(progress=progress)
    spec_path = Path(spec) if spec is not None else example_path()
    problem = tm.measure("load", load_spec, spec_path)
    comp = compile_problem(problem, timings=tm)
    results = ResultSet(out, "demo")
    write(comp.code, out / "generated", force=force)
    results.adopt(out / "generated" / "manifest.json", owned=False)
    cert = tm.measure("step size", certify_step_size, comp)
    dt = cert.recommended_dt  # None: the spec's dt, and the classification below says why it fails
    result = tm.measure("simulate", run_compiled, comp.design, comp.built_module, dt=dt)
    verdict = classify_violation(comp.design, result, lambda h: run_compiled(comp.design, comp.built_module, dt=h),
                                 guard_dt=cert.guard.suggested_dt)
    ver = tm.measure("verify", verify, comp.design, result)
    start = time.perf_counter()
    figure_progress = None if progress is None else (lambda name: progress(f"figures: {name}"))
    figs = paper_figures(comp.design, result, ver, out / "figures", progress=figure_progress)
    figs += closed_loop_figures(comp.design, result, out / "figures", progress=figure_progress)
    figs += funnel_figures(comp.design, result, out / "figures", progress=figure_progress)
    for f in figs:
        results.adopt(f)
    tm.stages["figures"] = time.perf_counter() - start
    results.write("timings.json", (json.dumps(tm.stages, indent=2) + "\n").encode())
    report = {**result.report(), **ver.as_dict(), "spec": str(spec_path), "timings_s": dict(tm.stages),
              "design": comp.design.as_dict(), "step_size_guard": cert.guard.as_dict(), "step_size": cert.as_dict(),
              "recommended_dt": cert.recommended_dt, "classification": verdict.as_dict() if verdict else None}
    save(result, out, report, results=results)

    echo(f"stlgen demo: {problem.name} ({len(problem.agents)} agents, k = {comp.analysis.k}, "
         f"{len(comp.laws.kernels)} kernels) -> {out}")
    echo(f"step size: {cert.message()}")
    echo("network: none: the demo runs the paper's continuous exchange (the RK4 loop); "
         + (f"the spec's {problem.network.describe()} is run by `stlgen simulate SPEC --out DIR`"
            if problem.network is not None else "a spec's `network:` section is run by `stlgen simulate`"))
    echo(f"simulation: {result.status}, {result.steps_done} RK4 steps of dt = {result.dt:g} in "
         f"{result.wall_time_s * 1e3:.1f} ms ({result.wall_time_s / max(result.steps_done, 1) * 1e6:.2f} us/step)"
         + (f"; {verdict.message}" if verdict else ""))
    if result.violation:
        echo("  " + result.violation["message"])
    held = "< 1, bound held" if ver.observer_ok else "VIOLATED"
    echo(f"observer: max ||x~||/delta = {ver.observer_max_ratio:.4f} ({held})")
    for tv in ver.tasks:
        if tv.min_robustness is None:
            echo(f"task of agent {tv.agent}: {tv.undecided_outcome()}")
            continue
        conj = ", ".join(f"{c.min_robustness:.3f}{'*' if c.estimated else ''}" for c in tv.conjuncts)
        echo(f"task of agent {tv.agent}: {'satisfied' if tv.satisfied else 'NOT satisfied'}, robustness "
             f"{tv.min_robustness:.4f} at t = {tv.t_min:.3f}; conjunct minima on [{tv.window[0]:g}, {tv.window[1]:g}]: "
             f"{conj}")
    echo("  (* = conjunct uses estimated states)")
    echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))
    echo(f"wrote {out / 'report.json'}, {out / 'trajectory.npz'}, {len(figs)} figures, "
         f"generated C in {out / 'generated'}")
    return ver.satisfied and result.ok
