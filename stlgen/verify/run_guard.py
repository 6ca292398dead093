"""The a-priori step-size guard of :mod:`stlgen.verify.step_size` on a run: its funnel bounds re-evaluated along the
run at the normalized errors actually reached (:func:`along_run`, with the slopes (J eps)'(e) of the control funnel
and of the observer away from their centres), and what a run warns about before it starts (:func:`run_warnings`: a
step above the guard, a horizon that ends before a task's window T_wdw).
"""
from __future__ import annotations

import numpy as np

from stlgen.design.assembly import Design
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import task_roles
from stlgen.stl.robustness import literal_numbers
from stlgen.stl.syntax import window
from stlgen.verify.step_size import (
    REAL_AXIS,
    StepSizeGuard,
    StiffnessBound,
    gain_function,
    guard_step_size,
    task_structure,
)


def task_slope(e):
    """(J eps)'(e) = J^2 + eps J' of the control funnel, J = -1/(e(1+e)), eps = ln(-(1+e)/e), e in (-1, 0)."""
    e = np.asarray(e, dtype=float)
    q = e * (1.0 + e)
    return 1.0 / q**2 + np.log(-(1.0 + e) / e) * (1.0 + 2.0 * e) / q**2


def observer_slope(e, gain: str):
    """(J eps)'(e) of the observer, eps = ln((1+e)/(1-e)), J = 2/(1-e^2) (derivative) or ln(2/(1-e^2)) (printed)."""
    e = np.asarray(e, dtype=float)
    s = 1.0 - e * e
    eps, d_eps = np.log((1.0 + e) / (1.0 - e)), 2.0 / s
    if gain == "printed":
        return (2.0 * e / s) * eps + np.log(2.0 / s) * d_eps
    return (4.0 * e / s**2) * eps + (2.0 / s) * d_eps


def _gain_along(design: Design, owner: str, result, functions: dict) -> np.ndarray:
    """sum_i ||g_i^T d rho^psi/dx_i||^2 at every sample of a run (true states of the driven agents, the owner's
    estimates of the others, as its controller uses them)."""
    driven, estimated = task_roles(design, owner)
    n = result.t.size
    x = np.hstack([result.x[b] for b in driven]).T
    xhat = np.hstack([result.xhat[(owner, b)] for b in estimated]).T if estimated else np.zeros((0, n))
    literals = design.problem.required_task(owner).formula.body.literals
    par = np.array([v for lit in literals for v in literal_numbers(lit)], dtype=float)
    key = task_structure(design, owner)
    if key not in functions:
        functions[key] = gain_function(design, owner)
    out = functions[key].map(n)(x, xhat, np.tile(par.reshape(-1, 1), (1, n)))
    return np.sum(np.array(out[2].full()), axis=0)


def along_run(design: Design, guard: StepSizeGuard, result) -> tuple[StiffnessBound, ...]:
    """The guard's funnel bounds re-evaluated along a run: (J eps)' at the normalized errors the run actually
    reached instead of the funnels' centres, the gradient gains at the run's states, the funnels' widths at the
    same times (uncoupled; lambda_max(M_r) for the observers). Tells how close the run's step was to the
    stability edge."""
    real_axis, out = REAL_AXIS[guard.method], []
    functions: dict[str, object] = {}
    for b in guard.bounds:
        if b.kind == "task" and b.agent is not None and result.e.get(b.agent) is not None and result.e[b.agent].size:
            e = np.clip(result.e[b.agent], -1 + 1e-9, -1e-9)
            gain = _gain_along(design, b.agent, result, functions)
            lam = task_slope(e) * gain / result.tightened_funnel[b.agent] ** 2
        elif b.kind == "observer":
            lam = np.zeros(result.t.size)
            for (i, r), err in result.observer_error.items():
                if r == b.agent and err.size:
                    e = np.clip(np.max(np.abs(err), axis=1), 0.0, 1 - 1e-9)
                    rho = design.observer_funnels[(i, r)].value(result.t)
                    lam = np.maximum(lam, observer_slope(e, design.gain) * b.gain / rho**2)
        else:
            continue
        if not lam.size or not float(np.max(lam)) > 0:  # no stiffness seen (e.g. a funnel of width 1e200)
            continue
        k = int(np.argmax(lam))
        what = "control funnel of agent" if b.kind == "task" else "observer funnel of the estimates of agent"
        out.append(StiffnessBound(
            f"{b.kind}_run", b.agent, float(lam[k]), real_axis / float(lam[k]), float(result.t[k]), None, b.gain,
            f"{what} {b.agent} along the run: stiffness {lam[k]:.3g} 1/s at t = {result.t[k]:.3g}"))
    return tuple(out)


def run_warnings(laws: SystemLaws, dt: float | None = None, t_end: float | None = None,
                 method: str | None = None) -> tuple[StepSizeGuard, list[str]]:
    """What ``stlgen simulate`` and ``stlgen montecarlo`` warn about before a run, and the step-size guard: a step
    above the a-priori stability guard (:func:`stlgen.verify.step_size.guard_step_size`), and a horizon that ends
    before a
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
