"""Monte Carlo over disturbance seeds (and, optionally, initial states and estimates), on local processes or a
dask.distributed cluster (:mod:`stlgen.montecarlo.cluster`), into ``runs.csv``, ``summary.json`` and ``histogram.png``.

Run ``k`` uses the disturbance seed :func:`run_seed` ``(base_seed, k)`` (SplitMix64, as the disturbance itself),
recorded in the CSV, so any run replays alone: ``stlgen simulate SPEC --seed <seed>``. With ``vary_initial > 0``
every initial state and estimate is also moved uniformly within +-vary_initial (a numpy Generator seeded with the
run's seed); each draw is a new problem that is re-checked (analysis and strict design: a draw that breaks an
assumption of the paper is recorded as ``rejected`` with the assumption's number and never run), and its laws run on
the already-built module as runtime parameters (:func:`stlgen.laws.kernels.same_structure`, no recompilation). The drawn
values are written to ``runs/run_<k>.json``; :func:`replay` runs one record again.

The work is cut into chunks of runs (:mod:`stlgen.montecarlo.campaign`); a worker runs a chunk with :func:`run_chunk`,
from a
:class:`Job` that holds everything it needs to rebuild the problem (the spec's text and the generated C), so a
chunk can be recomputed anywhere. The unperturbed problem, its design and the built module are made once per worker
process (under a lock: a worker may run chunks in several threads), into the worker's own build cache. ``runs.csv``
grows as chunks finish; ``resume=True`` completes an interrupted campaign. Without perturbed initial values the
simulation's runs of a chunk share one design and go in C calls of at most :data:`BATCH` runs
(:func:`stlgen.sim.compiled.run_compiled_batch`), each row that of the run alone.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping

from stlgen.errors import SimulationError
from stlgen.files.atomic import atomic_write, check_output_dir
from stlgen.files.lock import folder_lock
from stlgen.files.result_set import ResultSet
from stlgen.limits import MAX_RUNS, check_count
from stlgen.montecarlo.campaign import Progress, execute, local_executor
from stlgen.montecarlo.cluster import _require_dask, connect, dask_executor
from stlgen.montecarlo.identity import campaign_record, of_campaign, previous_campaign, resumed_rows
from stlgen.montecarlo.output import RunsTable, csv_columns, histogram, summarise
from stlgen.montecarlo.worker import Job, _with_initial, adopt_base
from stlgen.pipeline import Timings, compile_problem
from stlgen.rng import run_seed
from stlgen.sim.compiled import run_compiled
from stlgen.sim.settings import check_run
from stlgen.spec.reader import load_spec, load_spec_text, read_spec_text
from stlgen.verify.run_guard import run_warnings

if TYPE_CHECKING:  # the worker imports these lazily, when it first builds its base
    from stlgen.montecarlo.campaign import Executor

__all__ = ["replay", "run_montecarlo"]


def run_montecarlo(spec, *, runs: int, jobs: int | None = None, out_dir, base_seed: int = 0,
                   vary_initial: float = 0.0, scheduler=None, echo: Callable[[str], None] = print, cache_dir=None,
                   dt: float | None = None, t_end: float | None = None, profile: str = "strict",
                   progress: bool | None = None, connect_timeout: float = 2.0, chunk_size: int | None = None,
                   resume: bool = False, precision: str = "double", exchange_period: float | None = None) -> dict:
    """Run ``runs`` closed-loop simulations of the spec file ``spec``; write ``runs.csv``, ``summary.json``,
    ``histogram.png``, ``campaign.json`` (and ``runs/run_<k>.json`` with the drawn initial values when
    ``vary_initial > 0``) into ``out_dir``; return the summary (``all_satisfied``: every simulated run satisfied
    every task, no run failed to run; rejected draws are counted apart, they are outside the theorem's hypotheses).

    ``jobs``: local worker processes (default: CPU count; 1 runs in this process). ``scheduler``: a
    dask.distributed scheduler address (or cluster / Client) instead of local processes, checked before anything
    is computed (reachable within ``connect_timeout`` seconds, compatible workers:
    :func:`stlgen.montecarlo.cluster.connect`).
    ``chunk_size``: runs per task (default: from the measured run time). ``resume``: keep the finished rows of
    the same campaign in ``out_dir`` and run only the others. ``dt``, ``t_end``: override the spec's simulation
    settings (as ``stlgen simulate --dt/--t-end``). ``precision`` single, an ``exchange_period`` or the spec's
    ``network:`` run the deployment harness (each agent's own step, over the network; docs/network.md)."""

    if scheduler is not None:
        _require_dask()  # fail before compiling anything
    if runs < 1:
        raise SimulationError(f"runs must be >= 1, got {runs}")
    if chunk_size is not None and chunk_size < 1:
        raise SimulationError(f"chunk_size must be >= 1, got {chunk_size}")
    if not (vary_initial >= 0 and math.isfinite(vary_initial)):
        raise SimulationError(f"vary_initial must be a finite number >= 0, got {vary_initial}")
    if not (isinstance(base_seed, int) and 0 <= base_seed < 2**63):
        raise SimulationError(f"the base seed must be an integer in [0, 2^63), got {base_seed!r}")
    check_count(runs, MAX_RUNS, "runs")  # before anything is allocated for them
    out = check_output_dir(out_dir)
    spec_path = Path(spec)
    text = read_spec_text(spec_path)
    problem = load_spec_text(text, str(spec_path))
    check_run(problem, dt=dt, t_end=t_end, labels={"dt": "--dt", "t_end": "--t-end"})  # before anything is compiled
    settings = dict(base_seed=base_seed, vary_initial=vary_initial, dt=dt, t_end=t_end, profile=profile,
                    precision=precision, exchange_period=exchange_period, method=problem.simulation.method)
    if resume:  # another campaign's settings: refused before anything is compiled
        previous_campaign(out, campaign_record(spec_path, text, **settings, code_hash=None), ("code_sha256",))
    client = None
    if scheduler is not None:

        client = connect(scheduler, timeout=connect_timeout)  # before any work and before any file is written
    try:
        with folder_lock(out):  # one writer: held from the first file to the summary
            return _campaign(problem, text, spec_path, out, client, settings, runs=runs, jobs=jobs,
                             base_seed=base_seed, vary_initial=vary_initial, echo=echo, cache_dir=cache_dir, dt=dt,
                             t_end=t_end, profile=profile, progress=progress, chunk_size=chunk_size, resume=resume,
                             precision=precision, exchange_period=exchange_period)
    finally:
        if client is not None and client is not scheduler:
            client.close()


def _campaign(problem, text: str, spec_path: Path, out: Path, client, settings: dict, *, runs, jobs, base_seed,
              vary_initial, echo, cache_dir, dt, t_end, profile, progress, chunk_size, resume, precision,
              exchange_period) -> dict:

    tm = Timings()
    comp, job = _campaign_job(problem, text, spec_path, client, tm, cache_dir=cache_dir, dt=dt, t_end=t_end,
                              profile=profile, vary_initial=vary_initial, precision=precision,
                              exchange_period=exchange_period)
    tasks = [t.agent for t in problem.tasks]
    columns = csv_columns(tasks)
    record = campaign_record(spec_path, text, **settings, code_hash=comp.code.content_hash)
    rows, campaign_id = resumed_rows(out, record, columns, runs, base_seed) if resume else ([], None)
    campaign_id = campaign_id or uuid.uuid4().hex
    results = ResultSet(out, "montecarlo", campaign_id=campaign_id)
    results.begin()  # the previous complete campaign is kept until this one's summary is written
    atomic_write(out / "campaign.json", (json.dumps({**record, "campaign_id": campaign_id}, indent=2)
                                         + "\n").encode())
    start, cpu = time.perf_counter(), time.process_time()   # the driver's time: all of it from here on
    finished = {r["run"] for r in rows}
    pending = [(k, run_seed(base_seed, k)) for k in range(runs) if k not in finished]
    executor = _campaign_executor(client, job, jobs, len(pending))
    table = RunsTable(out / "runs.csv", columns, rows)
    bar = Progress(runs, rows, enabled=progress)

    def on_batch(worker: str, batch: list[dict]) -> None:
        for row in batch:
            _write_record(out, row, vary_initial, spec_path, campaign_id)
        rows.extend(batch)
        table.append(batch)
        bar.update(worker, batch)

    try:
        execute(executor, pending, chunk_size, on_batch)
    finally:
        bar.close()
        executor.close()
        table.finish()  # also what finished before an interruption, sorted
    elapsed, driver_cpu = time.perf_counter() - start, time.process_time() - cpu
    sim = problem.simulation
    meta = {"spec": str(spec_path), "problem": problem.name, "backend": "dask" if client is not None else "local",
            "jobs": None if client is not None else executor.slots, "dt": sim.dt if dt is None else dt,
            "t_end": sim.t_end if t_end is None else t_end,
            "seeds": "run k: splitmix64(splitmix64(base_seed) ^ k) >> 1",
            "compile_s": dict(tm.stages), "wall_time_s": elapsed, "resumed_runs": len(finished),
            "chunks": executor.chunks, "driver_cpu_s": driver_cpu,
            "driver_cpu_us_per_run": 1e6 * driver_cpu / len(pending) if pending else None}
    summary = summarise(rows, tasks, runs=runs, base_seed=base_seed, vary_initial=vary_initial, meta=meta)
    summary = _commit_campaign(results, out, rows, tasks, summary, vary_initial, campaign_id)
    _echo_summary(echo, problem.name, summary, runs, elapsed, out)
    return summary


def _campaign_job(problem, text: str, spec_path: Path, client, tm: Timings, *, cache_dir, dt, t_end, profile,
                  vary_initial, precision, exchange_period):
    """The campaign's compiled problem (built here unless a cluster runs it) and the :class:`Job` every worker
    rebuilds it from; the step-size warnings go to stderr."""
    networked = exchange_period is not None or problem.network is not None  # the spec's network: its deployment
    target = "deploy" if precision == "single" or networked else "sim"
    comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir, do_build=client is None,
                           precision=precision, target=target)
    for message in run_warnings(comp.laws, dt, t_end)[1]:
        print(f"warning: {message}", file=sys.stderr)
    job = Job(text, str(spec_path), comp.code, profile,
              None if client is not None else str(comp.built_module.path.parent), dt, t_end, float(vary_initial),
              target, exchange_period)
    if comp.built is not None:  # runs in this process (one local slot) use it instead of designing it again
        adopt_base(job, comp.problem, comp.analysis, comp.design, comp.laws, comp.built)
    return comp, job


def _campaign_executor(client, job: Job, jobs: int | None, n_pending: int) -> Executor:
    """The dask cluster's executor with a ``client``, else local worker processes (``jobs``, default CPU count)."""
    if client is not None:
        return dask_executor(client, job)
    return local_executor(job, jobs if jobs is not None else (os.cpu_count() or 1), n_pending)


def _commit_campaign(results: ResultSet, out: Path, rows: list[dict], tasks: list[str], summary: dict,
                     vary_initial: float, campaign_id: str) -> dict:
    """Draw the histogram, then write summary.json; returns the summary as committed."""
    histogram(out / "histogram.png", [r for r in rows if r["status"] != "rejected"], tasks)
    # summary.json, written last, binds the campaign's files by their digests and a run id (stlgen.files.result_set)
    records = [out / "runs" / f"run_{r['run']}.json" for r in sorted(rows, key=lambda r: r["run"])]
    for path in [out / "runs.csv", out / "campaign.json", out / "histogram.png",
                 *(p for p in records if vary_initial > 0 and of_campaign(p, campaign_id))]:
        results.adopt(path)
    results.commit("summary.json", summary)
    assert results.committed is not None  # set by commit
    return results.committed


def _write_record(out: Path, row: dict, vary_initial: float, spec_path: Path, campaign_id: str) -> None:
    record = row.pop("initial", None)
    if record is not None:
        body = {"run": row["run"], "seed": row["seed"], "vary_initial": vary_initial, "spec": str(spec_path),
                "campaign_id": campaign_id, **record}
        atomic_write(out / "runs" / f"run_{row['run']}.json", (json.dumps(body, indent=2) + "\n").encode())


def _echo_summary(echo, name: str, summary: dict, runs: int, elapsed: float, out: Path) -> None:
    rate = summary["satisfaction_rate"]
    echo(f"montecarlo {name}: {runs} runs in {elapsed:.2f} s ({summary['backend']}), "
         + (f"{summary['satisfied']}/{summary['simulated']} satisfied" if not summary["rejected"] else
            f"{summary['satisfied']}/{runs} draws satisfied, {summary['rejected']} rejected (an assumption fails,"
            f" not run), {summary['satisfied']}/{summary['simulated']} simulated runs satisfied")
         + (f" ({100 * rate:.1f} %)" if rate is not None else "")
         + (f", {summary['errors']} errors" if summary["errors"] else "")
         + (f" ({summary['resumed_runs']} resumed)" if summary["resumed_runs"] else ""))
    echo("  per task: " + ", ".join(f"{a} {100 * r:.1f} %" if r is not None else f"{a} -"
                                    for a, r in summary["task_satisfaction_rate"].items()))
    for f in summary["rejected_runs"][:3]:
        echo(f"  run {f['run']} (seed {f['seed']}): rejected: {f['reason']}")
    for f in summary["failing_runs"][:5]:
        echo(f"  run {f['run']} (seed {f['seed']}): {f['status']}: {f['reason']}")
    if len(summary["failing_runs"]) > 5:
        echo(f"  ... {len(summary['failing_runs']) - 5} more failing runs in summary.json")
    echo(f"wrote {out / 'runs.csv'}, {out / 'summary.json'}, {out / 'histogram.png'}")


def replay(spec, record: Mapping | str | os.PathLike, *, dt: float | None = None, t_end: float | None = None,
           cache_dir=None):
    """Run one Monte Carlo run again, alone: ``record`` is a ``runs/run_<k>.json`` (path or dict) or ``{"seed": s}``.
    Returns ``(design, result)``. Without initial values this is ``stlgen simulate SPEC --seed s``."""

    data: Mapping = record if isinstance(record, Mapping) else json.loads(Path(record).read_text(encoding="utf-8"))
    problem = load_spec(spec)
    if "initial_states" in data:
        problem = _with_initial(problem, data)
    comp = compile_problem(problem, cache_dir=cache_dir)
    return comp.design, run_compiled(comp.design, comp.built_module, dt=dt, t_end=t_end, seed=int(data["seed"]))
