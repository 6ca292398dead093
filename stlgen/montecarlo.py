"""Monte Carlo over disturbance seeds (and, optionally, initial states and estimates), on local processes or a
dask.distributed cluster, into ``runs.csv``, ``summary.json`` and ``histogram.png``.

The problem is compiled once, in the parent. Run ``k`` uses the disturbance seed :func:`run_seed` ``(base_seed, k)``
(SplitMix64, as the disturbance itself), recorded in the CSV, so any run replays alone:
``stlgen simulate SPEC --seed <seed>``. With ``vary_initial > 0`` every initial state and estimate is also moved
uniformly within +-vary_initial (a numpy Generator seeded with the run's seed); each draw is a new problem that is
re-checked (analysis and strict design: a draw that breaks an assumption is recorded as ``rejected`` with the
assumption's number and never run), and its laws run on the already-built module as runtime parameters
(:func:`stlgen.laws.same_structure`, no recompilation). The drawn values are written to ``runs/run_<k>.json``;
:func:`replay` runs one record again.

Workers get the generated C sources from the parent and build them into a cache once per process (locally: the
parent's cache, so it is a cache hit; on dask: a cache in each worker's local directory). Every file is written
atomically (temporary file, then rename).
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import tempfile
import time
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from .disturbance import MASK, splitmix64
from .errors import AssumptionError, SimulationError, SpecError

__all__ = ["DaskMissingError", "perturbed_problem", "replay", "run_montecarlo", "run_seed"]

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
class _Job:
    """What a worker needs, sent once per worker: the spec's text, the generated C, where to build it."""

    spec_text: str
    spec_name: str
    code: object           # stlgen.codegen.GeneratedCode
    profile: str
    cache_dir: str | None  # None: a cache in the dask worker's local directory
    dt: float | None
    t_end: float | None
    vary_initial: float


@dataclass
class _Base:
    problem: object
    analysis: object
    design: object
    laws: object
    built: object


_BASES: dict[tuple, _Base] = {}
_JOB: _Job | None = None


def _cache_dir(job: _Job) -> str:
    if job.cache_dir is not None:
        return job.cache_dir
    try:
        from distributed import get_worker

        return str(Path(get_worker().local_directory) / "stlgen-cache")
    except (ImportError, ValueError):
        return str(Path(tempfile.gettempdir()) / f"stlgen-cache-{os.getpid()}")


def _base(job: _Job) -> _Base:
    """The unperturbed problem, its design and laws, and the built module: once per worker process."""
    key = (job.code.content_hash, job.spec_text, job.profile, job.cache_dir)
    base = _BASES.get(key)
    if base is None:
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
        built = build(job.code, profile=job.profile, cache_dir=_cache_dir(job))
        base = _BASES[key] = _Base(problem, an, dz, laws, built)
    return base


def _init_local(job: _Job) -> None:
    global _JOB
    _JOB = job


def _local_run(k: int, seed: int) -> dict:
    return _run(_JOB, k, seed)


def _dask_run(job: _Job, k: int, seed: int) -> dict:
    return _run(job, k, seed)


def _run(job: _Job, k: int, seed: int) -> dict:
    """One Monte Carlo run. An error of the run itself becomes status "error"; one of the worker's set-up (the
    build, a design that does not match the code) is raised: it would fail every run the same way."""
    base = _base(job)
    start = time.perf_counter()
    row = {"run": k, "seed": seed}
    try:
        row.update(_simulate(job, base, seed))
    except Exception as exc:  # a failed run must not end the campaign: record it
        row.update(status="error", satisfied=False, violation=f"{type(exc).__name__}: {exc}")
    row["wall_time_s"] = time.perf_counter() - start
    return row


def _simulate(job: _Job, base: _Base, seed: int) -> dict:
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
            built = build(generate(laws), profile=job.profile, cache_dir=_cache_dir(job))
            out["rebuilt"] = True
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
    elif not ver.observer_ok:
        i, r = ver.observer_worst
        reasons.append(f"observer bound violated: ||x~_{r}^{i}|| / delta = {ver.observer_max_ratio:.4g}")
    for tv in ver.tasks:
        out[f"min_robustness_{tv.agent}"] = tv.min_robustness
        out[f"satisfied_{tv.agent}"] = bool(tv.satisfied)
        if not tv.satisfied and result.ok:
            reasons.append(f"task of agent {tv.agent} not satisfied: "
                           + (f"min robustness {tv.min_robustness:.4g} at t = {tv.t_min:.4g}"
                              if tv.min_robustness is not None else str(tv.reason)))
    out["violation"] = "; ".join(reasons) or None
    return out


# ----------------------------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------------------------
def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def csv_columns(tasks) -> list[str]:
    return (["run", "seed", "status", "satisfied"] + [f"min_robustness_{a}" for a in tasks]
            + [f"satisfied_{a}" for a in tasks]
            + ["observer_max_ratio", "wall_time_s", "sim_time_s", "steps_done", "assumption", "rebuilt", "violation"])


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v


def _write_csv(path: Path, rows, columns) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in sorted(rows, key=lambda r: r["run"]):
        w.writerow([_cell(row.get(c)) for c in columns])
    _atomic_write(path, buf.getvalue().encode())


def _rate(count: int, total: int):
    return count / total if total else None


def _summary(rows, tasks, *, runs, base_seed, vary_initial, meta) -> dict:
    simulated = [r for r in rows if r["status"] != "rejected"]
    rejected = [r for r in rows if r["status"] == "rejected"]
    errors = [r for r in rows if r["status"] == "error"]
    satisfied = sum(1 for r in simulated if r.get("satisfied"))
    per_task, robustness = {}, {}
    for a in tasks:
        per_task[a] = _rate(sum(1 for r in simulated if r.get(f"satisfied_{a}")), len(simulated))
        vals = [r[f"min_robustness_{a}"] for r in simulated if r.get(f"min_robustness_{a}") is not None]
        robustness[a] = ({"min": float(np.min(vals)), "mean": float(np.mean(vals)), "max": float(np.max(vals))}
                         if vals else None)
    failing = [{"run": r["run"], "seed": r["seed"], "status": r["status"], "reason": r.get("violation")}
               for r in sorted(simulated, key=lambda r: r["run"]) if not r.get("satisfied")]
    ratios = [r["observer_max_ratio"] for r in simulated if r.get("observer_max_ratio") is not None]
    return {
        **meta,
        "runs": runs,
        "completed": len(rows),
        "simulated": len(simulated),
        "rejected": len(rejected),
        "errors": len(errors),
        "satisfied": satisfied,
        "satisfaction_rate": _rate(satisfied, len(simulated)),
        "task_satisfaction_rate": per_task,
        "min_robustness": robustness,
        "observer_max_ratio": max(ratios) if ratios else None,
        "failing_runs": failing,
        "rejected_runs": [{"run": r["run"], "seed": r["seed"], "assumption": r.get("assumption"),
                           "reason": r.get("violation")} for r in sorted(rejected, key=lambda r: r["run"])],
        "base_seed": base_seed,
        "vary_initial": vary_initial,
        "all_satisfied": len(rows) == runs and bool(simulated) and satisfied == len(simulated),
    }


def _histogram(path: Path, rows, tasks) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    cols = min(3, max(len(tasks), 1))
    nrows = max(1, math.ceil(len(tasks) / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * nrows), dpi=120)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14 / nrows, top=1 - 0.16 / nrows, hspace=0.7, wspace=0.3)
    for n, a in enumerate(tasks):
        ax = fig.add_subplot(nrows, cols, n + 1)
        vals = np.array([r[f"min_robustness_{a}"] for r in rows if r.get(f"min_robustness_{a}") is not None],
                        dtype=float)
        if vals.size:
            ax.hist(vals, bins=min(30, max(5, int(math.sqrt(vals.size)) + 1)), color="tab:blue", alpha=0.8,
                    edgecolor="white", lw=0.5)
            lo, hi = float(vals.min()), float(vals.max())
            if lo <= 0.0 or lo < 0.1 * (hi - lo):  # the zero line only where it does not squash the bars
                ax.axvline(0.0, color="red", lw=1.0, label="0")
            ax.set_title(f"task of agent {a}: {int(np.sum(vals > 0))}/{vals.size} runs > 0\n"
                         f"min {lo:.4g}, max {hi:.4g}", fontsize=9)
        else:
            ax.text(0.5, 0.5, "no completed run", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(f"task of agent {a}", fontsize=9)
        ax.set_xlabel("robustness (min over the task window)", fontsize=8)
        ax.set_ylabel("runs", fontsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.tick_params(labelsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    _atomic_write(path, buf.getvalue())
    return path


# ----------------------------------------------------------------------------------------------------------
# Drivers
# ----------------------------------------------------------------------------------------------------------
def _progress(total: int, enabled: bool | None):
    from tqdm import tqdm

    return tqdm(total=total, file=sys.stderr, unit="run", desc="montecarlo", disable=enabled is False or (
        enabled is None and not sys.stderr.isatty()))


def _local(job: _Job, seeds, jobs: int | None, progress):
    """Yield rows as they finish, on a process pool ('forkserver' where available: CasADi and fork do not mix)."""
    import multiprocessing as mp

    if jobs == 1 and job.vary_initial == 0:
        yield from _batched(job, seeds)
        return
    if jobs == 1:
        _init_local(job)
        for k, s in enumerate(seeds):
            yield _local_run(k, s)
        return
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(seeds))), mp_context=mp.get_context(method),
                             initializer=_init_local, initargs=(job,)) as pool:
        futures = [pool.submit(_local_run, k, s) for k, s in enumerate(seeds)]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


#: runs per C call on the in-process path (the runs are the SIMD lanes of the kernels)
BATCH = 64


def _batched(job: _Job, seeds):
    """Rows of every seed, ``BATCH`` runs per C call (:func:`stlgen.simulate.run_compiled_batch`), in this process;
    each run identical to its single run (same seed, same disturbance stream)."""
    from .simulate import run_compiled_batch

    base = _base(job)
    for k0 in range(0, len(seeds), BATCH):
        chunk = list(seeds[k0:k0 + BATCH])
        start = time.perf_counter()
        try:
            results = run_compiled_batch(base.design, base.built, chunk, dt=job.dt, t_end=job.t_end)
            rows = [{"run": k0 + j, "seed": s, **_verdict(base.design, r)}
                    for j, (s, r) in enumerate(zip(chunk, results, strict=True))]
        except Exception as exc:  # a failed batch must not end the campaign: record its runs
            rows = [{"run": k0 + j, "seed": s, "status": "error", "satisfied": False,
                     "violation": f"{type(exc).__name__}: {exc}"} for j, s in enumerate(chunk)]
        per_run = (time.perf_counter() - start) / len(chunk)
        for row in rows:
            row["wall_time_s"] = per_run
            yield row


def _require_dask():
    """dask.distributed's Client and as_completed, imported lazily (an optional dependency)."""
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError as exc:
        raise DaskMissingError(
            "a dask scheduler was given but dask.distributed is not installed: pip install 'stlgen[dask]' "
            "(or pip install 'dask[distributed]')") from exc
    return Client, dask_completed


def _dask(job: _Job, seeds, scheduler):
    """Yield rows as they finish on a dask.distributed cluster (``scheduler``: an address, a cluster or a Client)."""
    Client, dask_completed = _require_dask()
    own = not isinstance(scheduler, Client)
    client = Client(getattr(scheduler, "scheduler_address", scheduler)) if own else scheduler
    try:
        shared = client.scatter(job, broadcast=True)  # the sources travel once per worker, not once per run
        campaign = uuid.uuid4().hex[:8]  # keys unique per campaign: a long-lived cluster may serve several
        futures = [client.submit(_dask_run, shared, k, s, pure=False, key=f"stlgen-{campaign}-run-{k}")
                   for k, s in enumerate(seeds)]
        try:
            for fut in dask_completed(futures):
                yield fut.result()
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if own:
            client.close()


def run_montecarlo(spec, *, runs: int, jobs: int | None = None, out_dir, base_seed: int = 0,
                   vary_initial: float = 0.0, scheduler=None, echo: Callable[[str], None] = print, cache_dir=None,
                   dt: float | None = None, t_end: float | None = None, profile: str = "strict",
                   progress: bool | None = None) -> dict:
    """Run ``runs`` closed-loop simulations of the spec file ``spec``; write ``runs.csv``, ``summary.json``,
    ``histogram.png`` (and ``runs/run_<k>.json`` with the drawn initial values when ``vary_initial > 0``) into
    ``out_dir``; return the summary (``all_satisfied``: every simulated run satisfied every task, no run failed
    to run; rejected draws are counted apart, they are outside the theorem's hypotheses).

    ``jobs``: local worker processes (default: CPU count; 1 runs in this process). ``scheduler``: a
    dask.distributed scheduler address (or cluster / Client) instead of local processes. ``dt``, ``t_end``:
    override the spec's simulation settings (as ``stlgen simulate --dt/--t-end``)."""
    from .pipeline import Timings, compile_problem
    from .spec import load_spec_text

    if scheduler is not None:
        _require_dask()  # fail before compiling anything
    if runs < 1:
        raise SimulationError(f"runs must be >= 1, got {runs}")
    if not (vary_initial >= 0 and math.isfinite(vary_initial)):
        raise SimulationError(f"vary_initial must be a finite number >= 0, got {vary_initial}")
    spec_path = Path(spec)
    try:
        text = spec_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise SpecError(f"cannot read the spec: {err}", file=str(spec_path)) from None
    problem = load_spec_text(text, str(spec_path))
    tm = Timings()
    comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir)
    tasks = [t.agent for t in problem.tasks]
    seeds = [run_seed(base_seed, k) for k in range(runs)]
    if jobs is None:
        jobs = os.cpu_count() or 1
    job = _Job(text, str(spec_path), comp.code, profile,
               None if scheduler is not None else str(comp.built.path.parent), dt, t_end, float(vary_initial))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = csv_columns(tasks)
    rows: list[dict] = []
    start = time.perf_counter()
    source = _dask(job, seeds, scheduler) if scheduler is not None else _local(job, seeds, jobs, progress)
    bar = _progress(runs, progress)
    try:
        for row in source:
            record = row.pop("initial", None)
            if record is not None:
                body = {"run": row["run"], "seed": row["seed"], "vary_initial": vary_initial, "spec": str(spec_path),
                        **record}
                _atomic_write(out / "runs" / f"run_{row['run']}.json", (json.dumps(body, indent=2) + "\n").encode())
            rows.append(row)
            bar.update(1)
            bar.set_postfix(failed=sum(1 for r in rows if not r.get("satisfied")), refresh=False)
    finally:
        bar.close()
        _write_csv(out / "runs.csv", rows, columns)  # also what finished before an interruption
    elapsed = time.perf_counter() - start
    sim = problem.simulation
    meta = {"spec": str(spec_path), "problem": problem.name, "backend": "dask" if scheduler is not None else "local",
            "jobs": None if scheduler is not None else jobs, "dt": sim.dt if dt is None else dt,
            "t_end": sim.t_end if t_end is None else t_end,
            "seeds": "run k: splitmix64(splitmix64(base_seed) ^ k) >> 1",
            "compile_s": dict(tm.stages), "wall_time_s": elapsed}
    summary = _summary(rows, tasks, runs=runs, base_seed=base_seed, vary_initial=vary_initial, meta=meta)
    _atomic_write(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    _histogram(out / "histogram.png", [r for r in rows if r["status"] != "rejected"], tasks)

    rate = summary["satisfaction_rate"]
    echo(f"montecarlo {problem.name}: {runs} runs in {elapsed:.2f} s ({summary['backend']}), "
         f"{summary['satisfied']}/{summary['simulated']} satisfied"
         + (f" ({100 * rate:.1f} %)" if rate is not None else "")
         + (f", {summary['rejected']} draws rejected" if summary["rejected"] else "")
         + (f", {summary['errors']} errors" if summary["errors"] else ""))
    echo("  per task: " + ", ".join(f"{a} {100 * r:.1f} %" if r is not None else f"{a} -"
                                    for a, r in summary["task_satisfaction_rate"].items()))
    for f in summary["failing_runs"][:5]:
        echo(f"  run {f['run']} (seed {f['seed']}): {f['status']}: {f['reason']}")
    if len(summary["failing_runs"]) > 5:
        echo(f"  ... {len(summary['failing_runs']) - 5} more failing runs in summary.json")
    echo(f"wrote {out / 'runs.csv'}, {out / 'summary.json'}, {out / 'histogram.png'}")
    return summary


def replay(spec, record: Mapping | str | os.PathLike, *, dt: float | None = None, t_end: float | None = None,
           cache_dir=None):
    """Run one Monte Carlo run again, alone: ``record`` is a ``runs/run_<k>.json`` (path or dict) or ``{"seed": s}``.
    Returns ``(design, result)``. Without initial values this is ``stlgen simulate SPEC --seed s``."""
    from .pipeline import compile_problem
    from .simulate import run_compiled
    from .spec import load_spec

    if not isinstance(record, Mapping):
        record = json.loads(Path(record).read_text(encoding="utf-8"))
    problem = load_spec(spec)
    if "initial_states" in record:
        problem = _with_initial(problem, record)
    comp = compile_problem(problem, cache_dir=cache_dir)
    return comp.design, run_compiled(comp.design, comp.built, dt=dt, t_end=t_end, seed=int(record["seed"]))

