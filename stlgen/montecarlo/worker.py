"""What a Monte Carlo worker runs: a chunk of runs of one job (the spec, the run settings and the seeds), each run
simulated and verified. Local processes (:mod:`stlgen.montecarlo.campaign`) and dask workers
(:mod:`stlgen.montecarlo.cluster`) import it; the driver (:mod:`stlgen.montecarlo.driver`) cuts the work into chunks."""
from __future__ import annotations

import hashlib
import itertools
import json
import threading
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from stlgen.analysis.graphs import analyse, require_assumptions
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.design.assembly import design as make_design
from stlgen.errors import AssumptionError, SimulationError
from stlgen.laws.kernels import build_laws, same_structure
from stlgen.laws.layout import make_layout
from stlgen.names import key_part
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.sim.deployment import run_deployment
from stlgen.spec.reader import load_spec_text
from stlgen.verify.verdict import verify, verify_runs

if TYPE_CHECKING:
    from stlgen.analysis.graphs import Analysis
    from stlgen.build.compile import BuiltModule
    from stlgen.codegen.generate import GeneratedCode
    from stlgen.design.assembly import Design
    from stlgen.laws.kernels import SystemLaws
    from stlgen.problem.problem import Problem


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
    cache_dir: str | None  # None: the worker's own build cache (stlgen.build.cache.cache_root on that machine)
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


def adopt_base(job: Job, problem: Problem, analysis: Analysis, design: Design, laws: SystemLaws,
               built: BuiltModule) -> None:
    """Register the campaign's own compiled problem as this process's base of ``job``: the runs of a campaign in
    this process (one local slot) then start without designing and building again what the driver just did."""
    with _BASES_LOCK:
        _BASES.setdefault(job.digest, _Base(problem, analysis, design, laws, built))


def _make_base(job: Job) -> _Base:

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
    share one design, so they go in C calls of at most :data:`BATCH` runs (:func:`_batched`)."""
    base = _base(job)
    pairs = [(int(k), int(s)) for k, s in zip(runs, seeds, strict=True)]
    if job.target == "sim" and job.vary_initial == 0:   # one structure, one design: the runs go in batches
        calls = max(1, -(-len(pairs) // BATCH))           # as few C calls as BATCH allows, of equal sizes
        cuts = [len(pairs) * c // calls for c in range(calls + 1)]
        return [row for a, b in itertools.pairwise(cuts) if b > a for row in _batched(job, base, pairs[a:b])]
    return [_run(job, base, k, s) for k, s in pairs]


#: the most runs per C call of a batched chunk (the runs are the SIMD lanes of the kernels; a chunk of more goes in
#: calls of equal sizes, so that no call is a short remainder)
BATCH = 128


def _batched(job: Job, base: _Base, pairs: Sequence[tuple[int, int]]) -> list[dict]:
    """The rows of the ``(run, seed)`` pairs in ONE C call (:func:`stlgen.sim.compiled.run_compiled_batch`), each run
    identical to its single run (same seed, same disturbance stream); ``wall_time_s`` is the call's share per
    run. Should the batch itself fail (e.g. its memory), the runs go one by one, as single runs would."""

    start = time.perf_counter()
    try:
        results = run_compiled_batch(base.design, base.built, [s for _k, s in pairs], dt=job.dt, t_end=job.t_end,
                                     signals="states")   # what the verdict reads
        verdicts = verify_runs(base.design, results)
        rows = [{"run": k, "seed": s, **_verdict(base.design, r, v)}
                for (k, s), r, v in zip(pairs, results, verdicts, strict=True)]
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

    out: dict = {}
    design, built, parameters = base.design, base.built, None
    if job.vary_initial > 0:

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

        result = run_deployment(design, built, exchange_period=job.exchange_period, dt=job.dt, t_end=job.t_end,
                                seed=seed, parameters=parameters)
    else:
        result = run_compiled(design, built, dt=job.dt, t_end=job.t_end, seed=seed, parameters=parameters)
    out.update(_verdict(design, result))
    return out


def _verdict(design, result, ver=None) -> dict:
    """The CSV row fields of one simulated run: its status and the verification of its trajectory (``ver``, when
    the caller verified it already)."""

    out: dict = {}
    ver = ver if ver is not None else verify(design, result)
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
