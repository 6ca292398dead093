"""Simulation results, the compiled backend, and atomic saving (``trajectory.npz``, ``report.json``).

The compiled backend calls the generated ``<name>_simulate`` once: the whole fixed-step run happens in C, Python
allocates the arrays and wraps the samples. The reference backend (:mod:`stlgen.reference`) returns the same
:class:`SimulationResult`.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .build import BuiltModule
from .closed_loop import initial_state
from .design import Design
from .errors import ResultMismatchError, SimulationError
from .laws import SystemLaws, make_layout
from .limits import check_run_memory, check_run_settings
from .model import Problem
from .names import npz_key
from .results import ResultSet, load_results
from .semantics import signal
from .step_size import StepSizeGuard, guard_step_size
from .stl import window

METHODS = {"euler": 1, "rk2": 2, "rk4": 4}
STATUS = {0: "ok", 1: "funnel_violation", 2: "funnel_violation", 3: "not_finite", 4: "kernel_failed",
          5: "bad_argument"}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    backend: str
    dt: float
    t_end: float
    steps: int            # steps requested
    steps_done: int       # steps completed
    method: str
    seed: int
    wall_time_s: float
    t: np.ndarray
    x: Mapping[str, np.ndarray]
    u: Mapping[str, np.ndarray]
    w: Mapping[str, np.ndarray]
    xhat: Mapping[tuple[str, str], np.ndarray]
    delta: Mapping[tuple[str, str], np.ndarray]
    observer_error: Mapping[tuple[str, str], np.ndarray]
    e: Mapping[str, np.ndarray]
    robustness_estimated: Mapping[str, np.ndarray]   # smooth rho_hat^psi the controller used (estimates)
    tightened_funnel: Mapping[str, np.ndarray]
    status: str
    violation: dict | None = None
    extra: Mapping = field(default_factory=dict)
    robustness_true: Mapping[str, np.ndarray] = field(default_factory=dict)  # exact rho^psi with true states
    deployment: Mapping | None = None   # sampled-data settings of a run of the deployment harness

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def estimation_error_ratio(self) -> dict[tuple[str, str], np.ndarray]:
        """||x_tilde_r^i(t)|| / delta_r^i(t) for every estimator (must stay < 1)."""
        return {k: np.linalg.norm(v - self.x[k[1]], axis=1) / self.delta[k] for k, v in self.xhat.items()}

    def max_error_ratio(self) -> float:
        ratios = [float(np.max(r)) for r in self.estimation_error_ratio().values() if r.size]
        return max(ratios) if ratios else 0.0

    def report(self) -> dict:
        return {
            "backend": self.backend,
            "dt": self.dt,
            "t_end": self.t_end,
            "steps": self.steps,
            "steps_done": self.steps_done,
            "method": self.method,
            "seed": self.seed,
            "samples": int(self.t.size),
            "wall_time_s": self.wall_time_s,
            "status": self.status,
            "violation": self.violation,
            "observer": {"max_error_ratio": self.max_error_ratio()},
            **({"deployment": dict(self.deployment)} if self.deployment else {}),
        }


def _wrap(design: Design, backend, dt, t_end, steps, steps_done, method, seed, wall, t, z, u, w, diag, obs,
          status, violation, robustness_true=None, delta_of=None) -> SimulationResult:
    problem = design.problem
    lay = make_layout(design)
    n_of = {a.id: a.n for a in problem.agents}
    m_of = {a.id: a.m for a in problem.agents}
    x = {a: z[:, lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in lay.agents}
    uu = {a: u[:, lay.u_offset[a]:lay.u_offset[a] + m_of[a]] for a in lay.agents}
    ww = {a: w[:, lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in lay.agents}
    xhat, delta, oerr = {}, {}, {}
    for (i, r), off in lay.estimates.items():
        xhat[(i, r)] = z[:, off:off + n_of[r]]
        delta[(i, r)] = design.error_bounds[r].value(t) if delta_of is None else delta_of[r][:t.size]
        oerr[(i, r)] = obs[:, off - lay.n_x:off - lay.n_x + n_of[r]]
    e, rho, gam = {}, {}, {}
    for j, a in enumerate(lay.tasks):
        e[a], rho[a], gam[a] = diag[:, 3 * j], diag[:, 3 * j + 1], diag[:, 3 * j + 2]
    return SimulationResult(
        backend=backend, dt=dt, t_end=t_end, steps=steps, steps_done=steps_done, method=method, seed=seed,
        wall_time_s=wall, t=t, x=x, u=uu, w=ww, xhat=xhat, delta=delta, observer_error=oerr, e=e,
        robustness_estimated=rho, tightened_funnel=gam, status=status, violation=violation,
        robustness_true=(robustness_true if robustness_true is not None else
                         {t.agent: signal(t.formula.body, x) for t in problem.tasks} if t.size else {}))


def describe_violation(design: Design, status: int, t: float, agent_index: int, index: int, value: float):
    """The run's stop reason, naming the agent and the task or estimator."""
    if status == 0:
        return None
    an = design.analysis
    agents = design.problem.agent_ids
    agent = agents[agent_index] if 0 <= agent_index < len(agents) else None
    info = {"t": float(t), "agent": agent, "kind": None, "value": float(value) if math.isfinite(value) else str(value)}
    if status == 1:
        info["kind"] = "task"
        info["message"] = (f"t = {t:.6g}: funnel of agent {agent}'s task violated, e^psi = {value:.6g} "
                           "left (-1, 0)")
    elif status == 2:
        info["kind"] = "observer"
        off = 0
        for r in (an.estimates[agent] if agent is not None else ()):
            n = design.problem.agent(r).n
            if index < off + n:
                info["estimated"] = r
                info["component"] = index - off
                break
            off += n
        info["message"] = (f"t = {t:.6g}: observer funnel of agent {agent}'s estimate of agent "
                           f"{info.get('estimated')} violated, |e| = {abs(value):.6g} >= 1")
    elif status == 3:
        info["kind"] = "not_finite"
        info["message"] = f"t = {t:.6g}: a non-finite value appeared in agent {agent}'s dynamics"
    else:
        info["kind"] = STATUS.get(status, "error")
        info["message"] = f"t = {t:.6g}: simulation stopped with status {status}"
    return info


def run_settings(design: Design | Problem, dt=None, t_end=None, save_every=None, method=None, seed=None, *,
                 labels=None):
    """The run's (dt, t_end, save_every, method, seed): the spec's settings unless overridden, all through the one
    check of :func:`stlgen.limits.check_run_settings` (an override is named as given, e.g. "dt override").
    ``design``: a Design, or the Problem itself (to check the settings before anything is compiled); ``labels``:
    how the caller's user wrote the overrides (``{"dt": "--dt"}``)."""
    if isinstance(dt, str) and dt.strip().lower() == "auto":
        raise SimulationError("dt 'auto' is resolved before the run: stlgen.certify.resolve_dt gives the step at "
                              "which the closed loop was seen to hold (stlgen simulate --dt auto)")
    problem = design.problem if isinstance(design, Design) else design
    sim = problem.simulation
    given = {"dt": dt, "t_end": t_end, "save_every": save_every, "method": method, "seed": seed}
    names = {k: ((labels or {}).get(k, f"{k} override") if v is not None
                 else ("disturbance: seed" if k == "seed" else f"simulation: {k}")) for k, v in given.items()}
    dt, t_end, save_every, method, seed, _steps = check_run_settings(
        sim.dt if dt is None else dt, sim.t_end if t_end is None else t_end,
        sim.save_every if save_every is None else save_every, sim.method if method is None else method,
        problem.disturbance.seed if seed is None else seed, names=names)
    return dt, t_end, save_every, method, seed


def check_run(problem, dt=None, t_end=None, save_every=None, method=None, seed=None, *, labels=None):
    """Before anything is compiled: the run's settings (:func:`run_settings`) and a lower bound of the memory its
    saved arrays need (states, disturbances, inputs and task diagnostics; the estimates come on top and are
    checked exactly before the run)."""
    settings = run_settings(problem, dt, t_end, save_every, method, seed, labels=labels)
    n_x, n_u = sum(a.n for a in problem.agents), sum(a.m for a in problem.agents)
    steps = int(round(settings[1] / settings[0]))
    check_run_memory(steps, settings[2], 1 + 2 * n_x + n_u + 3 * len(problem.tasks))
    return settings


def run_warnings(laws: SystemLaws, dt: float | None = None, t_end: float | None = None,
                 method: str | None = None) -> tuple[StepSizeGuard, list[str]]:
    """What ``stlgen simulate`` and ``stlgen montecarlo`` warn about before a run, and the step-size guard: a step
    above the a-priori stability guard (:func:`stlgen.step_size.guard_step_size`), and a horizon that ends before a
    task's window T_wdw does (eq. (temporal formula)): such a task cannot be verified on the run."""
    sim = laws.design.problem.simulation
    horizon = sim.t_end if t_end is None else float(t_end)
    guard = guard_step_size(laws, sim.dt if dt is None else float(dt), t_end=t_end, method=method or sim.method)
    out = [] if guard.ok else [guard.message()]
    ends = {task.agent: window(task.formula)[1] for task in laws.design.problem.tasks}
    short = [(a, end) for a, end in ends.items() if end > horizon + 1e-12]
    if short:
        latest = max(end for _a, end in short)
        out.append(f"t_end = {horizon:g} ends before the window of the task of agent"
                   f"{'s' if len(short) > 1 else ''} {', '.join(a for a, _w in short)} "
                   f"(latest end {latest:g}): those tasks cannot be verified on this run; use t_end >= {latest:g}")
    return guard, out


def run_compiled(design: Design, built: BuiltModule, *, dt: float | None = None, t_end: float | None = None,
                 save_every: int | None = None, method: str | None = None, seed: int | None = None,
                 parameters: "SystemLaws | None" = None) -> SimulationResult:
    """Run the generated simulation in one C call (classic RK4 by default).

    ``parameters``: the laws of another design of the same structure (e.g. other initial states); their numbers
    are passed to the compiled code instead of the built-in tables, so nothing is recompiled. ``design`` must then
    be that other design (its initial states and bounds are used)."""
    dt, t_end, save_every, method, seed = run_settings(design, dt, t_end, save_every, method, seed)
    steps = int(round(t_end / dt))
    lay = built.code.layout
    check_run_memory(steps, save_every, 1 + lay.n_z + lay.n_u + lay.n_w + 3 * len(lay.tasks) + lay.n_obs)
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    z0 = np.ascontiguousarray(initial_state(design), dtype=float)
    t, z, u, w, diag, obs = _saved_arrays(lay, steps // save_every + 1)
    work = np.zeros(lay.work)
    out = ffi.new(f"{p}_outcome *")
    keep = _parameter_rows(parameters)  # kept alive over the call
    obs_p, task_p = (ffi.cast("double *", ffi.from_buffer(a)) if a is not None else ffi.NULL for a in keep)

    def ptr(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    start = time.perf_counter()
    getattr(lib, f"{p}_simulate")(dt, steps, save_every, METHODS[method], seed % (1 << 64), ptr(z0), ptr(t), ptr(z),
                                  ptr(u), ptr(w), ptr(diag), ptr(obs), obs_p, task_p, ptr(work), out)
    wall = time.perf_counter() - start
    saved = int(out.saved)
    status = int(out.status)
    violation = describe_violation(design, status, out.t, out.agent, out.index, out.value)
    return _wrap(design, "c", dt, t_end, steps, int(out.step), method, seed, wall, t[:saved], z[:saved], u[:saved],
                 w[:saved], diag[:saved, :3 * len(lay.tasks)], obs[:saved, :lay.n_obs],
                 STATUS.get(status, "error"), violation)


def _saved_arrays(lay, n_saved: int) -> tuple[np.ndarray, ...]:
    """The arrays a compiled run writes its saved samples into: t, z, u, w, task diagnostics, observer errors."""
    return (np.zeros(n_saved), np.zeros((n_saved, lay.n_z)), np.zeros((n_saved, lay.n_u)),
            np.zeros((n_saved, lay.n_w)), np.zeros((n_saved, max(3 * len(lay.tasks), 1))),
            np.zeros((n_saved, max(lay.n_obs, 1))))


def _parameter_rows(parameters: "SystemLaws | None") -> tuple[np.ndarray | None, np.ndarray | None]:
    """The OBSERVER_P and TASK_P tables of another design of the same structure, each padded by one number so
    that an empty table still has an address; (None, None): the compiled-in tables."""
    if parameters is None:
        return None, None
    from .laws import parameter_tables

    obs, task = (np.concatenate([np.ascontiguousarray(a, dtype=float), [0.0]]) for a in parameter_tables(parameters))
    return obs, task


def run_compiled_batch(design: Design, built: BuiltModule, seeds, *, initial_states=None,
                       parameters: "Sequence[SystemLaws] | None" = None, dt: float | None = None,
                       t_end: float | None = None, save_every: int | None = None,
                       method: str | None = None) -> list[SimulationResult]:
    """Run ``len(seeds)`` runs of one structure in ONE C call, the runs being the SIMD lanes of every kernel
    (``<name>_simulate_batch``). Run b uses disturbance seed ``seeds[b]``, so its disturbance stream is exactly
    the single run's (``stlgen simulate --seed``; in the strict profile the whole run is bit-for-bit the single
    run). ``parameters``: per run, the laws of a design of the same structure (other initial states or funnels):
    its numbers go to the C code as that run's tables and its design is that run's (initial state, bounds).
    ``initial_states``: per run z(0) (runs x n_z), overriding the designs'. Each result's ``wall_time_s`` is the
    call's wall time divided by the number of runs. Every run stops alone at its first violation."""
    from .laws import parameter_tables, same_structure

    seeds = [int(s) for s in seeds]
    runs = len(seeds)
    if runs < 1:
        raise SimulationError("run_compiled_batch needs at least one seed")
    dt, t_end, save_every, method, _ = run_settings(design, dt, t_end, save_every, method, seeds[0])
    designs = [design] * runs
    lay = built.code.layout
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    obs_p = task_p = ffi.NULL
    keep = []
    if parameters is not None:
        parameters = list(parameters)
        if len(parameters) != runs:
            raise SimulationError(f"{len(parameters)} parameter sets for {runs} seeds")
        ref = parameters[0]
        for k, laws in enumerate(parameters):
            if not same_structure(laws, ref) or make_layout(laws.design) != dataclasses.replace(lay, work=0):
                raise SimulationError(f"run {k}: its design does not have the built code's structure")
        designs = [laws.design for laws in parameters]
        tabs = [parameter_tables(laws) for laws in parameters]
        keep = [np.ascontiguousarray(np.concatenate([np.stack([t[j] for t in tabs]).reshape(-1), [0.0]]))
                for j in (0, 1)]
        obs_p = ffi.cast("double *", ffi.from_buffer(keep[0]))
        task_p = ffi.cast("double *", ffi.from_buffer(keep[1]))
    if initial_states is None:
        z0 = np.stack([initial_state(d) for d in designs])
    else:
        z0 = np.array(initial_states, dtype=float).reshape(runs, -1)
        if z0.shape[1] != lay.n_z:
            raise SimulationError(f"initial_states: {z0.shape[1]} values per run, the closed loop has {lay.n_z}")
    z0 = np.ascontiguousarray(z0)
    steps = int(round(t_end / dt))
    n_diag = 3 * len(lay.tasks)
    check_run_memory(steps, save_every, runs * (1 + lay.n_z + lay.n_u + lay.n_w + n_diag + lay.n_obs),
                     f"the batch of {runs} runs")
    n_s = steps // save_every + 1
    t = np.zeros(n_s)
    z = np.zeros((runs, n_s, lay.n_z))
    u = np.zeros((runs, n_s, lay.n_u))
    w = np.zeros((runs, n_s, lay.n_w))
    diag = np.zeros((runs, n_s, max(n_diag, 1)))
    obs = np.zeros((runs, n_s, max(lay.n_obs, 1)))
    work = np.zeros(int(getattr(lib, f"{p}_batch_work_size")(runs)))
    seed_arr = ffi.new("unsigned long long[]", [s % (1 << 64) for s in seeds])
    outs = ffi.new(f"{p}_outcome[]", runs)

    def ptr(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    start = time.perf_counter()
    getattr(lib, f"{p}_simulate_batch")(runs, dt, steps, save_every, METHODS[method], seed_arr, ptr(z0), ptr(t),
                                        ptr(z), ptr(u), ptr(w), ptr(diag), ptr(obs), obs_p, task_p, ptr(work), outs)
    wall = (time.perf_counter() - start) / runs
    # exact robustness with true states (Section 2.1) of every run at once: the predicates act sample by sample
    problem = design.problem
    n_of = {a.id: a.n for a in problem.agents}
    stacked = {a: z[:, :, lay.x_offset[a]:lay.x_offset[a] + n_of[a]].reshape(runs * n_s, n_of[a]) for a in lay.agents}
    true_rho = {task.agent: signal(task.formula.body, stacked).reshape(runs, n_s) for task in problem.tasks}
    same_bounds = parameters is None
    delta_of = {r: design.error_bounds[r].value(t) for r in {r for (_i, r) in lay.estimates}} if same_bounds else None
    results = []
    for b in range(runs):
        out = outs[b]
        saved, status = int(out.saved), int(out.status)
        violation = describe_violation(designs[b], status, out.t, out.agent, out.index, out.value)
        zb, db, ob = z[b, :saved], diag[b, :saved, :n_diag], obs[b, :saved, :lay.n_obs]
        if n_diag == 0:
            db = np.zeros((saved, 0))
        if lay.n_obs == 0:
            ob = np.zeros((saved, 0))
        results.append(_wrap(designs[b], "c", dt, t_end, steps, int(out.step), method, seeds[b], wall, t[:saved],
                             zb, u[b, :saved], w[b, :saved], db, ob, STATUS.get(status, "error"), violation,
                             {a: v[b, :saved] for a, v in true_rho.items()} if saved else {}, delta_of))
    return results


def run_deployment(design: Design, built: BuiltModule, *, exchange_period: float | None = None,
                   dt: float | None = None, t_end: float | None = None, save_every: int | None = None,
                   seed: int | None = None, parameters: "SystemLaws | None" = None) -> SimulationResult:
    """Sampled-data run of the deployment: every agent's own ``_step`` once per exchange period T (default: dt),
    messages held between exchanges, u held over a period, plants integrated by RK4 with step dt (the harness of
    :mod:`stlgen.harness`, compiled in the code's precision). ``save_every`` counts plant steps, as in
    :func:`run_compiled`, and is rounded to whole periods."""
    dt, t_end, save_every, _method, seed = run_settings(design, dt, t_end, save_every, None, seed)
    period = dt if exchange_period is None else float(exchange_period)
    period_steps = int(round(period / dt))
    if not (period > 0 and period_steps >= 1 and abs(period_steps * dt - period) <= 1e-9 * period):
        raise SimulationError(f"exchange period {period:g} s must be a positive whole multiple of dt = {dt:g} s")
    periods = int(round(t_end / period))
    save_periods = max(1, int(round(save_every / period_steps)))
    lay = built.code.layout
    check_run_memory(periods * period_steps, save_periods * period_steps,
                     1 + lay.n_z + lay.n_u + lay.n_w + 3 * len(lay.tasks) + lay.n_obs)
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    z0 = np.ascontiguousarray(initial_state(design), dtype=float)
    t, z, u, w, diag, obs = _saved_arrays(lay, periods // save_periods + 1)
    out = ffi.new(f"{p}_deploy_outcome *")
    keep = _parameter_rows(parameters)  # kept alive over the call
    obs_p, task_p = (ffi.cast("double *", ffi.from_buffer(a)) if a is not None else ffi.NULL for a in keep)

    def ptr(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    start = time.perf_counter()
    getattr(lib, f"{p}_deploy")(dt, periods, period_steps, save_periods, seed % (1 << 64), ptr(z0), obs_p, task_p,
                                ptr(t), ptr(z), ptr(u), ptr(w), ptr(diag), ptr(obs), out)
    wall = time.perf_counter() - start
    saved = int(out.saved)
    status = int(out.status)
    violation = describe_violation(design, status, out.t, out.agent, out.index, out.value)
    result = _wrap(design, f"deploy-{built.code.precision}", dt, t_end, periods * period_steps, int(out.step),
                   "rk4", seed, wall, t[:saved], z[:saved], u[:saved], w[:saved], diag[:saved, :3 * len(lay.tasks)],
                   obs[:saved, :lay.n_obs], STATUS.get(status, "error"), violation)
    return dataclasses.replace(result, extra={**result.extra}, deployment={
        "exchange_period": period, "plant_integrator": "rk4", "plant_dt": dt,
        "observer_integrator": "euler (each agent, over the period)", "precision": built.code.precision,
        "message_rounds_per_period": 1})


#: trajectory.npz: each kind of array and how many agent ids its key carries (``xhat_<i>_<r>``: 2)
TRAJECTORY_KINDS = {"t": 0, "run_id": 0, "x": 1, "u": 1, "w": 1, "xhat": 2, "delta": 2, "estimation_error": 2,
                    "observer_normalized_error": 2, "e": 1, "robustness_estimated": 1, "robustness_true": 1,
                    "tightened_funnel": 1}


def trajectory_arrays(result: SimulationResult) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz``, keyed by :func:`stlgen.names.npz_key` (ids of letters and digits as they
    are: ``x_1``, ``xhat_2_4``; any other id reversibly escaped, so no two arrays share a key).

    ``estimation_error_<i>_<r>`` is x_tilde_r^i = x_hat_r^i - x_r; ``observer_normalized_error_<i>_<r>`` is the
    observer's normalized consensus error xi_r^i / rho_r^i (Section 2.5, the quantity its funnel bounds by 1;
    called ``observer_error_<i>_<r>`` before)."""
    arrays = {"t": result.t}
    for kind, group in (("x", result.x), ("u", result.u), ("w", result.w)):
        for a, v in group.items():
            arrays[npz_key(kind, a)] = v
    for (i, r), v in result.xhat.items():
        arrays[npz_key("xhat", i, r)] = v
        arrays[npz_key("delta", i, r)] = result.delta[(i, r)]
        arrays[npz_key("estimation_error", i, r)] = v - result.x[r]
        arrays[npz_key("observer_normalized_error", i, r)] = result.observer_error[(i, r)]
    for a, v in result.e.items():
        arrays[npz_key("e", a)] = v
        arrays[npz_key("robustness_estimated", a)] = result.robustness_estimated[a]
        if a in result.robustness_true:
            arrays[npz_key("robustness_true", a)] = result.robustness_true[a]
        arrays[npz_key("tightened_funnel", a)] = result.tightened_funnel[a]
    for k, v in result.extra.items():
        if k in arrays:
            raise SimulationError(f"extra array {k!r} would replace a trajectory array of the same key")
        arrays[k] = v
    for k, v in arrays.items():
        if not np.all(np.isfinite(v)):
            raise SimulationError(f"array {k} has non-finite values; refusing to save it")
    return arrays


def save(result: SimulationResult, out_dir, report: dict | None = None, *, results=None) -> tuple[Path, Path]:
    """Write ``trajectory.npz`` and then ``report.json`` into ``out_dir``, each atomically; the report carries the
    run id (also stored in the npz as ``run_id``, its 16 bytes as uint8) and the SHA-256 of every file of the run, so
    :func:`load_trajectory` never pairs a trajectory with the report of another run. ``results``: the
    :class:`stlgen.results.ResultSet` of a larger run (``demo``) whose other files the report also binds."""
    rs = results if results is not None else ResultSet(out_dir, "simulate")
    arrays = trajectory_arrays(result)
    arrays["run_id"] = np.frombuffer(bytes.fromhex(rs.run_id), dtype=np.uint8)  # 16 bytes, numeric like the rest
    payload: dict[str, Any] = arrays  # numpy's stubs would read a ``**`` of arrays as allow_pickle
    traj = rs.write("trajectory.npz", lambda fh: np.savez_compressed(fh, **payload))
    rep = rs.commit("report.json", report if report is not None else result.report(), default=_json)
    return traj, rep


def load_trajectory(out_dir) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, report)`` of a result folder, after checking that ``trajectory.npz`` is the one the report
    records (:class:`~stlgen.errors.ResultMismatchError` otherwise)."""
    report = load_results(out_dir, "report.json")
    with np.load(Path(out_dir) / "trajectory.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    stored = bytes(arrays["run_id"].astype(np.uint8)).hex() if "run_id" in arrays else None
    if stored != report["run_id"]:
        raise ResultMismatchError(f"{Path(out_dir) / 'trajectory.npz'} carries run id {stored}, "
                                  f"the report {report['run_id']}")
    return arrays, report


def _json(obj):
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj))
