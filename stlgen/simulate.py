"""Simulation results, the compiled backend, and atomic saving (``trajectory.npz``, ``report.json``).

The compiled backend calls the generated ``<name>_simulate`` once: the whole fixed-step run happens in C, Python
allocates the arrays and wraps the samples. The reference backend (:mod:`stlgen.reference`) returns the same
:class:`SimulationResult`.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .build import BuiltModule
from .closed_loop import initial_state
from .design import Design
from .errors import SimulationError
from .laws import SystemLaws, make_layout
from .semantics import signal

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
        for r in an.estimates[agent]:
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


def run_settings(design: Design, dt=None, t_end=None, save_every=None, method=None, seed=None):
    """The run's (dt, t_end, save_every, method, seed): the spec's settings unless overridden, checked."""
    sim = design.problem.simulation
    dt = sim.dt if dt is None else float(dt)
    t_end = sim.t_end if t_end is None else float(t_end)
    save_every = sim.save_every if save_every is None else int(save_every)
    method = sim.method if method is None else method
    seed = design.problem.disturbance.seed if seed is None else int(seed)
    if method not in METHODS:
        raise SimulationError(f"unknown integrator {method!r} ({', '.join(METHODS)})")
    if not (dt > 0 and t_end > 0 and save_every >= 1):
        raise SimulationError(f"need dt > 0, t_end > 0, save_every >= 1 (got {dt}, {t_end}, {save_every})")
    return dt, t_end, save_every, method, seed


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
    n_s = steps // save_every + 1
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    z0 = np.ascontiguousarray(initial_state(design), dtype=float)
    t = np.zeros(n_s)
    z = np.zeros((n_s, lay.n_z))
    u = np.zeros((n_s, lay.n_u))
    w = np.zeros((n_s, lay.n_w))
    diag = np.zeros((n_s, max(3 * len(lay.tasks), 1)))
    obs = np.zeros((n_s, max(lay.n_obs, 1)))
    work = np.zeros(lay.work)
    out = ffi.new(f"{p}_outcome *")
    obs_p = task_p = ffi.NULL
    keep = []
    if parameters is not None:
        from .laws import parameter_tables

        tables = [np.ascontiguousarray(a, dtype=float) for a in parameter_tables(parameters)]
        keep = [np.concatenate([a, [0.0]]) for a in tables]
        obs_p = ffi.cast("double *", ffi.from_buffer(keep[0]))
        task_p = ffi.cast("double *", ffi.from_buffer(keep[1]))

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
    n_s = steps // save_every + 1
    n_diag = 3 * len(lay.tasks)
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


def _atomic_write_bytes(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def trajectory_arrays(result: SimulationResult) -> dict[str, np.ndarray]:
    arrays = {"t": result.t}
    for a, v in result.x.items():
        arrays[f"x_{a}"] = v
    for a, v in result.u.items():
        arrays[f"u_{a}"] = v
    for a, v in result.w.items():
        arrays[f"w_{a}"] = v
    for (i, r), v in result.xhat.items():
        arrays[f"xhat_{i}_{r}"] = v
        arrays[f"delta_{i}_{r}"] = result.delta[(i, r)]
        arrays[f"observer_error_{i}_{r}"] = result.observer_error[(i, r)]
    for a, v in result.e.items():
        arrays[f"e_{a}"] = v
        arrays[f"robustness_estimated_{a}"] = result.robustness_estimated[a]
        if a in result.robustness_true:
            arrays[f"robustness_true_{a}"] = result.robustness_true[a]
        arrays[f"tightened_funnel_{a}"] = result.tightened_funnel[a]
    for k, v in result.extra.items():
        arrays[k] = v
    for k, v in arrays.items():
        if not np.all(np.isfinite(v)):
            raise SimulationError(f"array {k} has non-finite values; refusing to save it")
    return arrays


def save(result: SimulationResult, out_dir, report: dict | None = None) -> tuple[Path, Path]:
    """Write ``trajectory.npz`` and ``report.json`` into ``out_dir``, each atomically (temporary file + rename)."""
    out = Path(out_dir)
    arrays = trajectory_arrays(result)
    traj = out / "trajectory.npz"
    _atomic_write_bytes(traj, lambda fh: np.savez_compressed(fh, **arrays))
    rep = out / "report.json"
    body = json.dumps(report if report is not None else result.report(), indent=2, sort_keys=True, default=_json)
    _atomic_write_bytes(rep, lambda fh: fh.write((body + "\n").encode()))
    return traj, rep


def _json(obj):
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj))
