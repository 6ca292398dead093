"""Monte Carlo over disturbance seeds (and, optionally, initial states and estimates), on local processes or a
dask.distributed cluster (:mod:`stlgen.cluster`), into ``runs.csv``, ``summary.json`` and ``histogram.png``.

Run ``k`` uses the disturbance seed :func:`run_seed` ``(base_seed, k)`` (SplitMix64, as the disturbance itself),
recorded in the CSV, so any run replays alone: ``stlgen simulate SPEC --seed <seed>``. With ``vary_initial > 0``
every initial state and estimate is also moved uniformly within +-vary_initial (a numpy Generator seeded with the
run's seed); each draw is a new problem that is re-checked (analysis and strict design: a draw that breaks an
assumption of the paper is recorded as ``rejected`` with the assumption's number and never run), and its laws run on
the already-built module as runtime parameters (:func:`stlgen.laws.same_structure`, no recompilation). The drawn
values are written to ``runs/run_<k>.json``; :func:`replay` runs one record again.

The work is cut into chunks of runs (:mod:`stlgen.campaign`); a worker runs a chunk with :func:`run_chunk`, from a
:class:`Job` that holds everything it needs to rebuild the problem (the spec's text and the generated C), so a
chunk can be recomputed anywhere. The unperturbed problem, its design and the built module are made once per worker
process (under a lock: a worker may run chunks in several threads), into the worker's own build cache. ``runs.csv``
grows as chunks finish; ``resume=True`` completes an interrupted campaign. Without perturbed initial values the
simulation's runs of a chunk share one design and go :data:`BATCH` per C call
(:func:`stlgen.simulate.run_compiled_batch`), each row that of the run alone.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from .disturbance import MASK, splitmix64
from .errors import AssumptionError, SimulationError, SpecError
from .montecarlo_output import (
    RunsTable,
    atomic_write,
    csv_columns,
    histogram,
    read_rows,
    summarise,
)
from .names import key_part
from .outputs import check_output_dir
from .results import ResultSet

if TYPE_CHECKING:  # the worker imports these lazily, when it first builds its base
    from .analysis import Analysis
    from .build import BuiltModule
    from .campaign import Executor
    from .codegen import GeneratedCode
    from .design import Design
    from .laws import SystemLaws
    from .model import Problem

__all__ = ["DaskMissingError", "Job", "perturbed_problem", "replay", "run_chunk", "run_montecarlo", "run_seed"]

SEED_BITS = 63  # the Disturbance model accepts seeds in [0, 2^63)


class DaskMissingError(SimulationError, ImportError):
    """``scheduler`` was given but dask.distributed is not installed."""


def run_seed(base_seed: int, k: int) -> int:
    """The disturbance seed of run ``k``: splitmix64(splitmix64(base_seed) ^ k), reduced to [0, 2^63)."""
    return splitmix64(splitmix64(int(base_seed) & MASK) ^ (int(k) & MASK)) >> (64 - SEED_BITS)


# ----------------------------------------------------------------------------------------------------------
# Perturbed problems
# ----------------------------------------------------------------------------------------------------------
def perturbed_problem(problem, analysis, seed: int, vary: float):
    """``problem`` with every initial state and every initial estimate x_hat_r^i(0) (of the estimators that run,
    ``analysis.estimator_pairs``) moved uniformly within +-vary, drawn from ``numpy.random.default_rng(seed)``
    (states in agent order, then estimates in estimator order).
    Returns ``(new_problem, record)`` where ``record`` holds the drawn values (JSON-ready) for :func:`replay`."""
    rng = np.random.default_rng(int(seed))
    states = {a.id: np.asarray(a.initial_state, dtype=float) + rng.uniform(-vary, vary, a.n) for a in problem.agents}
    estimates = {}
    for i, r in analysis.estimator_pairs:
        base = np.asarray(problem.initial_estimate(i, r), dtype=float)
        estimates[(i, r)] = base + rng.uniform(-vary, vary, base.size)
    record = {
        "initial_states": {a: v.tolist() for a, v in states.items()},
        "initial_estimates": [{"estimator": i, "estimated": r, "value": v.tolist()} for (i, r), v in estimates.items()],
    }
    return _with_initial(problem, record), record


def _with_initial(problem, record):
    """``problem`` with the initial states and estimates of a record (as :func:`perturbed_problem` writes it)."""
    states = record["initial_states"]
    agents = tuple(replace(a, initial_state=tuple(float(v) for v in states[a.id])) if a.id in states else a
                   for a in problem.agents)
    est = dict(problem.initial_estimates)
    for e in record.get("initial_estimates", ()):
        est[(str(e["estimator"]), str(e["estimated"]))] = tuple(float(v) for v in e["value"])
    return replace(problem, agents=agents, initial_estimates=est)


# ----------------------------------------------------------------------------------------------------------
# Worker side
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """Everything a worker needs to run any chunk of the campaign: the spec's text, the generated C, the settings.
    Plain data (no handle to the parent), so a lost chunk can be recomputed on any worker."""

    spec_text: str
    spec_name: str
    code: GeneratedCode
    profile: str
    cache_dir: str | None  # None: the worker's own build cache (stlgen.cache.cache_root on that machine)
    dt: float | None
    t_end: float | None
    vary_initial: float
    target: str = "sim"                  # "deploy": the deployment harness (agents' own files)
    exchange_period: float | None = None

    @property
    def digest(self) -> str:
        """Identifies the job's problem and settings (the key of the per-process base)."""
        text = json.dumps([self.spec_text, self.spec_name, self.code.content_hash, self.profile, self.cache_dir,
                           self.dt, self.t_end, self.vary_initial])
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class _Base:
    problem: Problem
    analysis: Analysis
    design: Design
    laws: SystemLaws
    built: BuiltModule


_BASES: dict[str, _Base] = {}
_BASES_LOCK = threading.Lock()


def _base(job: Job) -> _Base:
    """The unperturbed problem, its design and laws, and the built module: once per worker process."""
    key = job.digest
    with _BASES_LOCK:  # held while building: the other threads of the worker need the same base
        base = _BASES.get(key)
        if base is None:
            base = _BASES[key] = _make_base(job)
    return base


def _make_base(job: Job) -> _Base:
    from .analysis import analyse
    from .build import build
    from .design import design
    from .laws import build_laws, make_layout
    from .spec import load_spec_text

    problem = load_spec_text(job.spec_text, job.spec_name)
    an = analyse(problem)
    dz = design(problem, an)
    laws = build_laws(dz)
    if replace(make_layout(dz), work=job.code.layout.work) != job.code.layout:
        raise SimulationError(f"{job.spec_name}: the worker's design does not match the generated code "
                              "(different stlgen versions on parent and worker?)")
    built = build(job.code, target=job.target, profile=job.profile, cache_dir=job.cache_dir)
    return _Base(problem, an, dz, laws, built)


def run_chunk(job: Job, runs: Sequence[int], seeds: Sequence[int]) -> list[dict]:
    """The rows of runs ``runs`` (disturbance seeds ``seeds``), in order: the one function a worker calls. An error
    of a run itself becomes status "error"; one of the worker's set-up (the build, a design that does not match the
    code) is raised: it would fail every run the same way. Without perturbed initial values the simulation's runs
    share one design, so they go :data:`BATCH` per C call (:func:`_batched`)."""
    base = _base(job)
    pairs = [(int(k), int(s)) for k, s in zip(runs, seeds, strict=True)]
    if job.target == "sim" and job.vary_initial == 0:   # one structure, one design: the runs go in batches
        return [row for k0 in range(0, len(pairs), BATCH) for row in _batched(job, base, pairs[k0:k0 + BATCH])]
    return [_run(job, base, k, s) for k, s in pairs]


#: runs per C call of a batched chunk (the runs are the SIMD lanes of the kernels)
BATCH = 64


def _batched(job: Job, base: _Base, pairs: Sequence[tuple[int, int]]) -> list[dict]:
    """The rows of the ``(run, seed)`` pairs in ONE C call (:func:`stlgen.simulate.run_compiled_batch`), each run
    identical to its single run (same seed, same disturbance stream); ``wall_time_s`` is the call's share per
    run. Should the batch itself fail (e.g. its memory), the runs go one by one, as single runs would."""
    from .simulate import run_compiled_batch

    start = time.perf_counter()
    try:
        results = run_compiled_batch(base.design, base.built, [s for _k, s in pairs], dt=job.dt, t_end=job.t_end)
        rows = [{"run": k, "seed": s, **_verdict(base.design, r)} for (k, s), r in zip(pairs, results, strict=True)]
    except Exception:  # each run then records its own error, as a single run does
        return [_run(job, base, k, s) for k, s in pairs]
    per_run = (time.perf_counter() - start) / len(pairs)
    for row in rows:
        row["wall_time_s"] = per_run
    return rows


def _run(job: Job, base: _Base, k: int, seed: int) -> dict:
    start = time.perf_counter()
    row: dict[str, Any] = {"run": k, "seed": seed}
    try:
        row.update(_simulate(job, base, seed))
    except Exception as exc:  # a failed run must not end the campaign: record it
        row.update(status="error", satisfied=False, violation=f"{type(exc).__name__}: {exc}")
    row["wall_time_s"] = time.perf_counter() - start
    return row


def _simulate(job: Job, base: _Base, seed: int) -> dict:
    from .simulate import run_compiled

    out: dict = {}
    design, built, parameters = base.design, base.built, None
    if job.vary_initial > 0:
        from .analysis import analyse, require_assumptions
        from .build import build
        from .codegen import generate
        from .design import design as make_design
        from .laws import build_laws, same_structure

        problem, record = perturbed_problem(base.problem, base.analysis, seed, job.vary_initial)
        out["initial"] = record
        try:
            an = analyse(problem)
            require_assumptions(an)
            design = make_design(problem, an, strict=True)
        except AssumptionError as exc:
            out.update(status="rejected", satisfied=False, assumption=exc.number, violation=str(exc))
            return out
        laws = build_laws(design)
        if same_structure(laws, base.laws):
            parameters = laws
            out["rebuilt"] = False
        else:
            built = build(generate(laws, precision=job.code.precision), target=job.target, profile=job.profile,
                          cache_dir=job.cache_dir)
            out["rebuilt"] = True
    if job.target == "deploy":
        from .simulate import run_deployment

        result = run_deployment(design, built, exchange_period=job.exchange_period, dt=job.dt, t_end=job.t_end,
                                seed=seed, parameters=parameters)
    else:
        result = run_compiled(design, built, dt=job.dt, t_end=job.t_end, seed=seed, parameters=parameters)
    out.update(_verdict(design, result))
    return out


def _verdict(design, result) -> dict:
    """The CSV row fields of one simulated run: its status and the verification of its trajectory."""
    from .verify import verify

    out: dict = {}
    ver = verify(design, result)
    out.update(status=result.status, satisfied=bool(ver.satisfied), observer_max_ratio=ver.observer_max_ratio,
               sim_time_s=result.wall_time_s, steps_done=result.steps_done)
    reasons = []
    if result.violation:
        reasons.append(result.violation["message"])
    elif not ver.observer_ok and ver.observer_worst is not None:
        i, r = ver.observer_worst
        reasons.append(f"observer bound violated: ||x~_{r}^{i}|| / delta = {ver.observer_max_ratio:.4g}")
    for tv in ver.tasks:
        out[f"min_robustness_{key_part(tv.agent)}"] = tv.min_robustness
        out[f"satisfied_{key_part(tv.agent)}"] = bool(tv.satisfied)
        if not tv.satisfied and result.ok:
            reasons.append(f"task of agent {tv.agent} not satisfied: "
                           + (f"min robustness {tv.min_robustness:.4g} at t = {tv.t_min:.4g}"
                              if tv.min_robustness is not None else str(tv.reason)))
    out["violation"] = "; ".join(reasons) or None
    return out


# ----------------------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------------------
def _require_dask():
    if importlib.util.find_spec("distributed") is None:
        raise DaskMissingError(
            "a dask scheduler was given but dask.distributed is not installed: pip install 'stlgen[dask]' "
            "(or pip install 'dask[distributed]')")


def _campaign_record(spec_path: Path, text: str, *, base_seed, vary_initial, dt, t_end, profile) -> dict:
    """What makes two campaigns the same one (``campaign.json``; ``--resume`` refuses another)."""
    return {"spec": str(spec_path), "spec_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "base_seed": int(base_seed), "vary_initial": float(vary_initial), "dt": dt, "t_end": t_end,
            "profile": profile}


def _resumed_rows(out: Path, record: dict, columns: list[str], runs: int, base_seed: int) -> list[dict]:
    """The finished rows of the campaign in ``out`` (for ``resume``): same campaign, seeds as derived."""
    csv_path, rec_path = out / "runs.csv", out / "campaign.json"
    if not csv_path.exists():
        return []
    try:
        before = json.loads(rec_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise SimulationError(f"cannot resume in {out}: it has runs.csv but no readable campaign.json") from None
    changed = sorted(k for k in record if before.get(k) != record[k])
    if changed:
        raise SimulationError(f"cannot resume in {out}: it holds another campaign (different "
                              + ", ".join(f"{k}: {before.get(k)!r} there, {record[k]!r} now" for k in changed) + ")")
    try:
        rows = read_rows(csv_path, columns)
    except (OSError, ValueError) as exc:
        raise SimulationError(f"cannot resume from {csv_path}: {exc}") from None
    done = {}
    for r in rows:
        if 0 <= r["run"] < runs and r["seed"] == run_seed(base_seed, r["run"]):
            done[r["run"]] = r
    return [done[k] for k in sorted(done)]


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
    is computed (reachable within ``connect_timeout`` seconds, compatible workers: :func:`stlgen.cluster.connect`).
    ``chunk_size``: runs per task (default: from the measured run time). ``resume``: keep the finished rows of
    the same campaign in ``out_dir`` and run only the others. ``dt``, ``t_end``: override the spec's simulation
    settings (as ``stlgen simulate --dt/--t-end``). ``precision`` single or an ``exchange_period`` run the
    deployment harness (each agent's own step, messages held between exchanges)."""
    from .campaign import Progress, execute, local_executor
    from .pipeline import Timings, compile_problem
    from .simulate import check_run, run_warnings
    from .spec import load_spec_text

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
    out = check_output_dir(out_dir)
    spec_path = Path(spec)
    try:
        text = spec_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise SpecError(f"cannot read the spec: {err}", file=str(spec_path)) from None
    problem = load_spec_text(text, str(spec_path))
    check_run(problem, dt=dt, t_end=t_end, labels={"dt": "--dt", "t_end": "--t-end"})  # before anything is compiled
    client = None
    if scheduler is not None:
        from .cluster import connect

        client = connect(scheduler, timeout=connect_timeout)  # before any work and before any file is written
    try:
        tm = Timings()
        target = "deploy" if precision == "single" or exchange_period is not None else "sim"
        comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir, do_build=client is None,
                               precision=precision, target=target)
        for message in run_warnings(comp.laws, dt, t_end)[1]:
            print(f"warning: {message}", file=sys.stderr)
        job = Job(text, str(spec_path), comp.code, profile,
                  None if client is not None else str(comp.built_module.path.parent), dt, t_end, float(vary_initial),
                  target, exchange_period)
        tasks = [t.agent for t in problem.tasks]
        columns = csv_columns(tasks)
        record = _campaign_record(spec_path, text, base_seed=base_seed, vary_initial=vary_initial, dt=dt,
                                  t_end=t_end, profile=profile)
        rows = _resumed_rows(out, record, columns, runs, base_seed) if resume else []
        atomic_write(out / "campaign.json", (json.dumps(record, indent=2) + "\n").encode())
        start, cpu = time.perf_counter(), time.process_time()   # the driver's time: all of it from here on
        finished = {r["run"] for r in rows}
        pending = [(k, run_seed(base_seed, k)) for k in range(runs) if k not in finished]
        executor: Executor
        if client is not None:
            from .cluster import dask_executor

            executor = dask_executor(client, job)
        else:
            executor = local_executor(job, jobs if jobs is not None else (os.cpu_count() or 1), len(pending))
        table = RunsTable(out / "runs.csv", columns, rows)
        bar = Progress(runs, rows, enabled=progress)

        def on_batch(worker: str, batch: list[dict]) -> None:
            for row in batch:
                _write_record(out, row, vary_initial, spec_path)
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
    finally:
        if client is not None and client is not scheduler:
            client.close()
    sim = problem.simulation
    meta = {"spec": str(spec_path), "problem": problem.name, "backend": "dask" if client is not None else "local",
            "jobs": None if client is not None else executor.slots, "dt": sim.dt if dt is None else dt,
            "t_end": sim.t_end if t_end is None else t_end,
            "seeds": "run k: splitmix64(splitmix64(base_seed) ^ k) >> 1",
            "compile_s": dict(tm.stages), "wall_time_s": elapsed, "resumed_runs": len(finished),
            "chunks": executor.chunks, "driver_cpu_s": driver_cpu,
            "driver_cpu_us_per_run": 1e6 * driver_cpu / len(pending) if pending else None}
    summary = summarise(rows, tasks, runs=runs, base_seed=base_seed, vary_initial=vary_initial, meta=meta)
    histogram(out / "histogram.png", [r for r in rows if r["status"] != "rejected"], tasks)
    # summary.json, written last, binds the campaign's files by their digests and a run id (stlgen.results)
    results = ResultSet(out, "montecarlo")
    for path in [out / "runs.csv", out / "campaign.json", out / "histogram.png",
                 *sorted((out / "runs").glob("run_*.json"))]:
        if path.is_file():
            results.adopt(path)
    results.commit("summary.json", summary)
    assert results.committed is not None  # set by commit
    summary = results.committed
    _echo_summary(echo, problem.name, summary, runs, elapsed, out)
    return summary


def _write_record(out: Path, row: dict, vary_initial: float, spec_path: Path) -> None:
    record = row.pop("initial", None)
    if record is not None:
        body = {"run": row["run"], "seed": row["seed"], "vary_initial": vary_initial, "spec": str(spec_path), **record}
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
    from .pipeline import compile_problem
    from .simulate import run_compiled
    from .spec import load_spec

    data: Mapping = record if isinstance(record, Mapping) else json.loads(Path(record).read_text(encoding="utf-8"))
    problem = load_spec(spec)
    if "initial_states" in data:
        problem = _with_initial(problem, data)
    comp = compile_problem(problem, cache_dir=cache_dir)
    return comp.design, run_compiled(comp.design, comp.built_module, dt=dt, t_end=t_end, seed=int(data["seed"]))

