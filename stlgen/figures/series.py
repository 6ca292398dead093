"""The numbers behind the figures of :mod:`stlgen.figures.paper`, as plain frozen series (so tests check what a plot
shows, not only that a file exists):

- :func:`trajectory_series`: Fig. 2(a), the agents' trajectories (first two state components), the target discs of
  the ball predicates, the focus agent's estimates of the agents its task estimates and their uncertainty discs
  of radius delta_r(t) (Section 2.5);
- :func:`estimation_error_series`: Fig. 2(b), ||x_hat_r^i(t) - x_r(t)|| against delta_r(t);
- :func:`estimated_robustness_series`: Fig. 2(c), min_j rho_hat^{psi_j}(t) (estimates where the task uses them,
  true states otherwise) with the funnel rho^max - Gamma_psi(t) < . < rho^max
  (eq. (inequality on robustness to guarantee task satisfaction));
- :func:`true_robustness_series`: Fig. 2(d), every conjunct rho^{psi_j}(t) with the true states, and the task window;

and the names and choices every figure shares (the focus agent, safe file names, the stop time). The controller's
funnels, the observer ratios and the design's functions of time are in :mod:`stlgen.figures.funnel_series`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from stlgen.design.assembly import Design
from stlgen.stl import semantics
from stlgen.stl.forms import Ball
from stlgen.stl.robustness import form_of
from stlgen.stl.syntax import Negation
from stlgen.stl.syntax import window as formula_window

#: number of instants at which uncertainty discs are considered in (a)
DISC_INSTANTS = 4
#: a disc wider than this fraction of the plotted area is not drawn (delta_r(0) can be far larger than the scene)
DISC_MAX_FRACTION = 0.3


# ----------------------------------------------------------------------------------------------------------
# Names and choices
# ----------------------------------------------------------------------------------------------------------
def safe_name(agent_id: str) -> str:
    """``agent_id`` with every character outside ``[A-Za-z0-9_-]`` replaced by ``_`` (for file names)."""
    name = re.sub(r"[^A-Za-z0-9_-]", "_", str(agent_id))
    return name or "_"


def _safe_names(ids: Sequence[str]) -> dict[str, str]:
    """safe_name per id, made unique (``a.b`` and ``a_b`` would collide: the later one gets ``-2``, ...)."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for a in ids:
        base = safe_name(a)
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}-{k}"
        used.add(name)
        out[a] = name
    return out


def focus_agent(design: Design) -> str:
    """The agent Fig. 2(b)-(d) show: the one whose task uses the most estimated agents (agent 2 in the case study),
    the first tasked agent if no task uses estimates."""
    tasked = [t.agent for t in design.problem.tasks]
    if not tasked:
        raise ValueError(f"problem {design.problem.name}: no agent has a task, there is nothing to plot")
    est = design.analysis.estimated_in_task
    return max(tasked, key=lambda a: (len(est.get(a, ())), -tasked.index(a)))


def _task_literals(design: Design, agent: str):
    task = design.problem.task_of(agent)
    if task is None:
        raise ValueError(f"agent {agent} has no task")
    return task, task.formula.body.literals


def _estimated_states(design: Design, result, focus: str) -> dict[str, np.ndarray]:
    """The states as the focus agent's controller sees them: its estimates of the agents its task estimates,
    the true states of every other agent."""
    states = dict(result.x)
    for r in design.analysis.estimated_in_task.get(focus, ()):
        if (focus, r) in result.xhat:
            states[r] = result.xhat[(focus, r)]
    return states


def stop_time(result) -> float | None:
    """Time at which the run stopped early (violation), or None."""
    if result.ok or not result.violation:
        return None
    t = result.violation.get("t")
    return float(t) if t is not None else None


# ----------------------------------------------------------------------------------------------------------
# The series behind the plots
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Disc:
    t: float
    center: tuple[float, float]
    radius: float


def disc_instants(delta: np.ndarray, largest: float, smallest: float, count: int = DISC_INSTANTS) -> list[int]:
    """Sample indices at which (a) draws an uncertainty disc: the first sample at which delta_r falls below each of
    ``count`` levels spaced evenly in log between ``largest`` (discs wider than that would hide the scene) and
    ``max(smallest, final delta)``, and the last sample. So the discs show the uncertainty shrinking, not
    ``count`` dots of the asymptotic radius."""
    delta = np.asarray(delta, dtype=float)
    if delta.size == 0:
        return []
    top = min(float(delta.max()), largest)
    bottom = max(float(delta[-1]), smallest)
    picks = []
    if top > bottom:
        for level in np.geomspace(top, bottom, count):
            below = np.nonzero(delta <= level * (1 + 1e-12))[0]
            if below.size:
                picks.append(int(below[0]))
    picks.append(delta.size - 1)
    return sorted(set(k for k in picks if delta[k] <= largest))


@dataclass(frozen=True)
class TrajectorySeries:
    """Fig. 2(a). ``paths[agent]`` is T x 2 (first two state components); ``targets`` are the ball predicates'
    discs (agent, centre, radius, negated); ``estimates[r]`` the focus agent's estimate of r (T x 2) and
    ``discs[r]`` its uncertainty discs of radius delta_r at a few instants."""

    focus: str
    paths: Mapping[str, np.ndarray]
    targets: tuple[tuple[str, tuple[float, float], float, bool], ...]
    estimates: Mapping[str, np.ndarray]
    discs: Mapping[str, tuple[Disc, ...]]
    limits: tuple[tuple[float, float], tuple[float, float]]
    omitted: tuple[str, ...] = ()   # agents with fewer than two state components


def _targets(design: Design):
    out, seen = [], set()
    for task in design.problem.tasks:
        for lit in task.formula.body.literals:
            form = form_of(lit)
            if isinstance(form, Ball) and len(form.center) >= 2:
                key = (form.agent, tuple(form.center[:2]), form.radius, isinstance(lit, Negation))
                if key not in seen:
                    seen.add(key)
                    out.append(key)
    return tuple(out)


def trajectory_series(design: Design, result, focus: str | None = None) -> TrajectorySeries:
    focus = focus_agent(design) if focus is None else str(focus)
    paths, omitted = {}, []
    for a in design.problem.agent_ids:
        x = np.asarray(result.x[a])
        if x.ndim == 2 and x.shape[1] >= 2:
            paths[a] = x[:, :2]
        else:
            omitted.append(a)
    estimates = {}
    for r in design.analysis.estimated_in_task.get(focus, ()):
        xh = result.xhat.get((focus, r))
        if xh is not None and xh.shape[1] >= 2:
            estimates[r] = xh[:, :2]
    targets = _targets(design)
    pts = [p for p in paths.values()] + [e for e in estimates.values()]
    for _a, c, rad, _neg in targets:
        pts.append(np.array([[c[0] - rad, c[1] - rad], [c[0] + rad, c[1] + rad]]))
    if pts:
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
    else:
        lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6))
    pad = 0.06 * span
    limits = ((float(lo[0] - pad), float(hi[0] + pad)), (float(lo[1] - pad), float(hi[1] + pad)))
    discs = {}
    for r, xy in estimates.items():
        delta = np.asarray(result.delta[(focus, r)])
        discs[r] = tuple(Disc(float(result.t[k]), (float(xy[k, 0]), float(xy[k, 1])), float(delta[k]))
                         for k in disc_instants(delta, DISC_MAX_FRACTION * span, 0.01 * span))
    return TrajectorySeries(focus, paths, targets, estimates, discs, limits, tuple(omitted))


@dataclass(frozen=True)
class ErrorSeries:
    """Fig. 2(b): per estimated agent r, ||x_hat_r^focus - x_r|| and delta_r over ``t``."""

    focus: str
    t: np.ndarray
    error: Mapping[str, np.ndarray]
    delta: Mapping[str, np.ndarray]


def estimation_error_series(design: Design, result, focus: str | None = None) -> ErrorSeries:
    focus = focus_agent(design) if focus is None else str(focus)
    err, dl = {}, {}
    for r in design.analysis.estimated_in_task.get(focus, ()):
        if (focus, r) in result.xhat:
            err[r] = np.linalg.norm(result.xhat[(focus, r)] - result.x[r], axis=1)
            dl[r] = np.asarray(result.delta[(focus, r)])
    return ErrorSeries(focus, result.t, err, dl)


@dataclass(frozen=True)
class EstimatedRobustnessSeries:
    """Fig. 2(c): ``minimum`` = min_j rho_hat^{psi_j}(t) (exact, per conjunct), ``smooth`` = the controller's smooth
    rho_hat^psi(t), ``lower`` = rho^max - Gamma_psi(t), ``rho_max``."""

    focus: str
    t: np.ndarray
    conjuncts: np.ndarray   # p x T, rho_hat^{psi_j}
    minimum: np.ndarray
    smooth: np.ndarray
    lower: np.ndarray
    rho_max: float
    window: tuple[float, float]


def estimated_robustness_series(design: Design, result, focus: str | None = None) -> EstimatedRobustnessSeries:
    focus = focus_agent(design) if focus is None else str(focus)
    task, literals = _task_literals(design, focus)
    states = _estimated_states(design, result, focus)
    rows = np.vstack([semantics.literal_values(lit, states) for lit in literals])
    td = design.tasks[focus]
    return EstimatedRobustnessSeries(
        focus=focus, t=result.t, conjuncts=rows, minimum=rows.min(axis=0),
        smooth=np.asarray(result.robustness_estimated[focus]),
        lower=td.rho_max - np.asarray(result.tightened_funnel[focus]), rho_max=float(td.rho_max),
        window=formula_window(task.formula))


@dataclass(frozen=True)
class TrueRobustnessSeries:
    """Fig. 2(d): every conjunct rho^{psi_j}(t) with the true states (``labels`` their predicates)."""

    focus: str
    t: np.ndarray
    labels: tuple[str, ...]
    estimated: tuple[bool, ...]
    values: np.ndarray   # p x T
    window: tuple[float, float]

    def in_window(self) -> np.ndarray:
        """p x (samples in the window) part of ``values`` (window closed, as in :mod:`stlgen.stl.semantics`)."""
        lo, hi = self.window
        tol = 1e-9 * max(1.0, float(np.max(np.diff(self.t))) if self.t.size > 1 else 1.0)
        mask = (self.t >= lo - tol) & (self.t <= hi + tol)
        return self.values[:, mask]


def true_robustness_series(design: Design, result, focus: str | None = None) -> TrueRobustnessSeries:
    focus = focus_agent(design) if focus is None else str(focus)
    task, literals = _task_literals(design, focus)
    td = design.tasks.get(focus)
    est = {c.text: c.estimated for c in td.conjuncts} if td else {}
    rows = np.vstack([semantics.literal_values(lit, result.x) for lit in literals])
    return TrueRobustnessSeries(focus, result.t, tuple(lit.text for lit in literals),
                                tuple(bool(est.get(lit.text, False)) for lit in literals), rows,
                                formula_window(task.formula))
