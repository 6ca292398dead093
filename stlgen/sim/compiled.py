"""Simulation results, the compiled backend, and atomic saving (``trajectory.npz``, ``report.json``).

The compiled backend calls the generated ``<name>_simulate`` once: the whole fixed-step run happens in C, Python
allocates the arrays and wraps the samples. The reference backend (:mod:`stlgen.reference.simulate`) returns the same
:class:`SimulationResult`.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Sequence

import numpy as np

from stlgen.build.compile import BuiltModule
from stlgen.design.assembly import Design
from stlgen.errors import SimulationError
from stlgen.laws.kernels import SystemLaws, parameter_tables, same_structure
from stlgen.laws.layout import initial_state, make_layout
from stlgen.limits import check_run_memory
from stlgen.problem.settings import INTEGRATORS
from stlgen.sim.result import STATUS, SimulationResult, describe_violation, wrap_result
from stlgen.sim.settings import run_settings
from stlgen.stl.semantics import conjunct_values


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
    t, z, u, w, diag, obs = _saved_arrays(lay, steps // save_every + 1, signal_major=True)
    work = np.zeros(lay.work)
    out = ffi.new(f"{p}_outcome *")
    keep = _parameter_rows(parameters)  # kept alive over the call
    obs_p, task_p = (ffi.cast("double *", ffi.from_buffer(a)) if a is not None else ffi.NULL for a in keep)

    def ptr(a):
        return ffi.cast("double *", ffi.from_buffer(a))

    start = time.perf_counter()
    getattr(lib, f"{p}_simulate")(dt, steps, save_every, INTEGRATORS[method].code, seed % (1 << 64), ptr(z0), ptr(t),
                                  ptr(z), ptr(u), ptr(w), ptr(diag), ptr(obs), obs_p, task_p, ptr(work), out)
    wall = time.perf_counter() - start
    saved = int(out.saved)
    status = int(out.status)
    violation = describe_violation(design, status, out.t, out.agent, out.index, out.value)
    return wrap_result(design, "c", dt, t_end, steps, int(out.step), method, seed, wall, t[:saved], z.T[:saved],
                       u.T[:saved], w.T[:saved], diag.T[:saved, :3 * len(lay.tasks)], obs.T[:saved, :lay.n_obs],
                       STATUS.get(status, "error"), violation)


def _saved_arrays(lay, n_saved: int, signal_major: bool = False) -> tuple[np.ndarray, ...]:
    """The arrays a compiled run writes its saved samples into: t, z, u, w, task diagnostics, observer errors, each
    samples x signals, or ``signal_major`` (a row per signal, as the simulation's C writes them; the results see
    them transposed). The deployment harness writes samples x signals."""
    sizes = (lay.n_z, lay.n_u, lay.n_w, max(3 * len(lay.tasks), 1), max(lay.n_obs, 1))
    return (np.zeros(n_saved), *(np.zeros((n, n_saved) if signal_major else (n_saved, n)) for n in sizes))


def _parameter_rows(parameters: "SystemLaws | None") -> tuple[np.ndarray | None, np.ndarray | None]:
    """The OBSERVER_P and TASK_P tables of another design of the same structure, each padded by one number so
    that an empty table still has an address; (None, None): the compiled-in tables."""
    if parameters is None:
        return None, None

    obs, task = (np.concatenate([np.ascontiguousarray(a, dtype=float), [0.0]]) for a in parameter_tables(parameters))
    return obs, task


def run_compiled_batch(design: Design, built: BuiltModule, seeds, *, initial_states=None,
                       parameters: "Sequence[SystemLaws] | None" = None, dt: float | None = None,
                       t_end: float | None = None, save_every: int | None = None,
                       method: str | None = None, signals: str = "all") -> list[SimulationResult]:
    """Run ``len(seeds)`` runs of one structure in ONE C call, the runs being the SIMD lanes of every kernel
    (``<name>_simulate_batch``). Run b uses disturbance seed ``seeds[b]``, so its disturbance stream is exactly
    the single run's (``stlgen simulate --seed``; in the strict profile the whole run is bit-for-bit the single
    run). ``parameters``: per run, the laws of a design of the same structure (other initial states or funnels):
    its numbers go to the C code as that run's tables and its design is that run's (initial state, bounds).
    ``initial_states``: per run z(0) (runs x n_z), overriding the designs'. Each result's ``wall_time_s`` is the
    call's wall time divided by the number of runs. Every run stops alone at its first violation.
    ``signals``: "all" saves every signal; "states" saves z alone (true states and estimates: what verification reads),
    and the results' u, w, observer errors and task diagnostics are empty (a Monte Carlo's batches: the other
    signals are 60 % of the case study's saved values, and saving them cost 6 % of its batch of 128,
    ``benchmarks/batch_split.py``)."""
    if signals not in ("all", "states"):
        raise SimulationError(f"signals must be 'all' or 'states', not {signals!r}")

    seeds = [int(s) for s in seeds]
    runs = len(seeds)
    if runs < 1:
        raise SimulationError("run_compiled_batch needs at least one seed")
    dt, t_end, save_every, method, _ = run_settings(design, dt, t_end, save_every, method, seeds[0])
    lay = built.code.layout
    ffi, lib = built.ffi, built.lib
    p = built.code.cname
    designs, keep = _batch_parameters(design, parameters, runs, lay)  # keep: alive over the call
    obs_p, task_p = (ffi.cast("double *", ffi.from_buffer(a)) for a in keep) if keep else (ffi.NULL, ffi.NULL)
    z0 = _batch_initial_states(designs, initial_states, runs, lay.n_z)
    steps = int(round(t_end / dt))
    n_diag = 3 * len(lay.tasks)
    others = lay.n_u + lay.n_w + n_diag + lay.n_obs if signals == "all" else 0
    check_run_memory(steps, save_every, runs * (1 + lay.n_z + others), f"the batch of {runs} runs")
    n_s = steps // save_every + 1
    t, z, u, w, diag, obs = _batch_arrays(lay, runs, n_s, signals == "all")
    work = np.zeros(int(getattr(lib, f"{p}_batch_work_size")(runs)))
    seed_arr = ffi.new("unsigned long long[]", [s % (1 << 64) for s in seeds])
    outs = ffi.new(f"{p}_outcome[]", runs)

    def ptr(a):
        return ffi.cast("double *", ffi.from_buffer(a)) if a is not None else ffi.NULL

    start = time.perf_counter()
    getattr(lib, f"{p}_simulate_batch")(runs, dt, steps, save_every, INTEGRATORS[method].code, seed_arr, ptr(z0),
                                        ptr(t), ptr(z), ptr(u), ptr(w), ptr(diag), ptr(obs), obs_p, task_p, ptr(work),
                                        outs)
    wall = (time.perf_counter() - start) / runs
    n_of = {a.id: a.n for a in design.problem.agents}
    same_bounds = parameters is None
    delta_of = {r: design.error_bounds[r].value(t) for r in {r for (_i, r) in lay.estimates}} if same_bounds else None
    results = []
    for b in range(runs):
        out = outs[b]
        saved, status = int(out.saved), int(out.status)
        violation = describe_violation(designs[b], status, out.t, out.agent, out.index, out.value)
        zb = z[b].T[:saved]   # samples x signals, views of the signal-major rows
        db = ob = ub = wb = None
        if u is not None and w is not None and diag is not None and obs is not None:   # signals == "all"
            db = diag[b].T[:saved, :n_diag] if n_diag else np.zeros((saved, 0))
            ob = obs[b].T[:saved, :lay.n_obs] if lay.n_obs else np.zeros((saved, 0))
            ub, wb = u[b].T[:saved], w[b].T[:saved]
        x = {a: zb[:, lay.x_offset[a]:lay.x_offset[a] + n_of[a]] for a in lay.agents}
        values = {task.agent: conjunct_values(task.formula.body, x) for task in design.problem.tasks} if saved else {}
        results.append(wrap_result(designs[b], "c", dt, t_end, steps, int(out.step), method, seeds[b], wall, t[:saved],
                                   zb, ub, wb, db, ob, STATUS.get(status, "error"), violation,
                                   {a: np.min(v, axis=0) for a, v in values.items()}, delta_of, values))
    return results


def _batch_parameters(design: Design, parameters: "Sequence[SystemLaws] | None", runs: int,
                      lay) -> tuple[list[Design], list[np.ndarray]]:
    """Each run's design, and the OBSERVER_P and TASK_P tables of all runs, run-major, each padded by one number
    (empty: the compiled-in tables). Every run's laws must have the built code's structure."""
    if parameters is None:
        return [design] * runs, []
    parameters = list(parameters)
    if len(parameters) != runs:
        raise SimulationError(f"{len(parameters)} parameter sets for {runs} seeds")
    ref = parameters[0]
    for k, laws in enumerate(parameters):
        if not same_structure(laws, ref) or make_layout(laws.design) != dataclasses.replace(lay, work=0):
            raise SimulationError(f"run {k}: its design does not have the built code's structure")
    tabs = [parameter_tables(laws) for laws in parameters]
    keep = [np.ascontiguousarray(np.concatenate([np.stack([t[j] for t in tabs]).reshape(-1), [0.0]]))
            for j in (0, 1)]
    return [laws.design for laws in parameters], keep


def _batch_initial_states(designs: list[Design], initial_states, runs: int, n_z: int) -> np.ndarray:
    """z(0) of every run (runs x n_z): the given ``initial_states``, else each run's design's."""
    if initial_states is None:
        z0 = np.stack([initial_state(d) for d in designs])
    else:
        z0 = np.array(initial_states, dtype=float).reshape(runs, -1)
        if z0.shape[1] != n_z:
            raise SimulationError(f"initial_states: {z0.shape[1]} values per run, the closed loop has {n_z}")
    return np.ascontiguousarray(z0)


_Maybe = np.ndarray | None


def _batch_arrays(lay, runs: int, n_s: int, every: bool) -> tuple[np.ndarray, np.ndarray, _Maybe, _Maybe, _Maybe,
                                                                  _Maybe]:
    """The arrays a batch writes its saved samples into, signal-major per run (runs x signals x samples): t
    (shared), and z, u, w, task diagnostics, observer errors (those after z None unless ``every``)."""
    n_diag = 3 * len(lay.tasks)
    if not every:
        return np.zeros(n_s), np.zeros((runs, lay.n_z, n_s)), None, None, None, None
    return (np.zeros(n_s), np.zeros((runs, lay.n_z, n_s)), np.zeros((runs, lay.n_u, n_s)),
            np.zeros((runs, lay.n_w, n_s)), np.zeros((runs, max(n_diag, 1), n_s)),
            np.zeros((runs, max(lay.n_obs, 1), n_s)))
