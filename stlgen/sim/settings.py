"""The settings of one run, resolved once: None means the spec's value, every override checked (stlgen.limits) and
named as the user wrote it; and the memory a run will need, checked before anything is compiled."""
from __future__ import annotations

from stlgen.design.assembly import Design
from stlgen.errors import LimitError, SimulationError
from stlgen.limits import MAX_STEPS, check_run_memory, check_run_settings
from stlgen.problem.problem import Problem


def run_settings(design: Design | Problem, dt=None, t_end=None, save_every=None, method=None, seed=None, *,
                 labels=None):
    """The run's (dt, t_end, save_every, method, seed): the spec's settings unless overridden, all through the one
    check of :func:`stlgen.limits.check_run_settings` (an override is named as given, e.g. "dt override").
    ``design``: a Design, or the Problem itself (to check the settings before anything is compiled); ``labels``:
    how the caller's user wrote the overrides (``{"dt": "--dt"}``)."""
    if isinstance(dt, str) and dt.strip().lower() == "auto":
        raise SimulationError("dt 'auto' is resolved before the run: stlgen.verify.certify.resolve_dt gives the step "
                              "at which the closed loop was seen to hold (stlgen simulate --dt auto)")
    problem = design.problem if isinstance(design, Design) else design
    sim = problem.simulation
    given = {"dt": dt, "t_end": t_end, "save_every": save_every, "method": method, "seed": seed}
    names = {k: ((labels or {}).get(k, f"{k} override") if v is not None
                 else ("disturbance: seed" if k == "seed" else f"simulation: {k}")) for k, v in given.items()}
    dt, t_end, save_every, method, seed, _steps = check_run_settings(
        sim.dt if dt is None else dt, sim.t_end if t_end is None else t_end,
        sim.save_every if save_every is None else save_every, sim.method if method is None else method,
        problem.disturbance.seed if seed is None else seed, names=names)
    hold = problem.disturbance.hold
    if hold is not None and not t_end / hold <= MAX_STEPS:  # the knot index t / hold must stay an integer
        raise LimitError(f"disturbance: hold = {hold:g} gives {t_end / hold:.3g} hold intervals over {names['t_end']}"
                         f" = {t_end:g}, more than the limit of {MAX_STEPS:.0e}")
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
