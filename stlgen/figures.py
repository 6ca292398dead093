"""Figures: the paper's Fig. 2 for any spec, the funnels of every task, and the design's functions of time.

Each figure is drawn from a few plain series that a ``*_series`` function returns (so tests can check the numbers
a plot shows, not only that a file exists):

- :func:`trajectory_series`: Fig. 2(a), the agents' trajectories (first two state components), the target discs of
  the ball predicates, the focus agent's estimates of the agents its task estimates and their uncertainty discs
  of radius delta_r(t) (Section 2.5);
- :func:`estimation_error_series`: Fig. 2(b), ||x_hat_r^i(t) - x_r(t)|| against delta_r(t);
- :func:`estimated_robustness_series`: Fig. 2(c), min_j rho_hat^{psi_j}(t) (estimates where the task uses them,
  true states otherwise) with the funnel rho^max - Gamma_psi(t) < . < rho^max
  (eq. (inequality on robustness to guarantee task satisfaction));
- :func:`true_robustness_series`: Fig. 2(d), every conjunct rho^{psi_j}(t) with the true states, and the task window;
- :func:`funnel_series`, :func:`design_series`: the controller's funnel and e^psi(t); gamma_j, rho^t_j, Gamma_j and
  delta_r of the design stage.

Drawing uses matplotlib's object API (``Figure`` + the Agg canvas, never ``pyplot``), so nothing global changes and
the output is deterministic: fixed figure sizes and dpi, no timestamps in the PDF metadata. Every file is written
atomically (temporary file, then rename). File names built from agent ids keep only ``[A-Za-z0-9_-]``.
"""
from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from . import semantics
from .design import Design
from .stl import Ball, Negation, form_of
from .stl import window as formula_window

__all__ = [
    "design_figures",
    "design_series",
    "estimated_robustness_series",
    "estimation_error_series",
    "focus_agent",
    "funnel_figures",
    "funnel_series",
    "paper_figures",
    "safe_name",
    "true_robustness_series",
    "trajectory_series",
]

DPI = 150
SIZE_PANEL = (6.4, 4.6)         # (b), (c), (d) alone
SIZE_TRAJECTORIES = (6.4, 5.6)  # (a) alone
SIZE_FIG2 = (13.0, 10.4)        # the 2 x 2 composite
SIZE_FUNNEL = (7.0, 6.0)
SIZE_DESIGN = (9.5, 6.2)
#: colours of the uncertainty areas, as in the paper: pink and green first
ESTIMATE_COLOURS = ("#e0529c", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b")
AGENT_COLOURS = ("#1f77b4", "#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#7f7f7f")
#: number of instants at which uncertainty discs are considered in (a)
DISC_INSTANTS = 7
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


def _stop_time(result) -> float | None:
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
        """p x (samples in the window) part of ``values`` (window closed, as in :mod:`stlgen.semantics`)."""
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


@dataclass(frozen=True)
class FunnelSeries:
    """The controller's view of one task: rho_hat^psi(t) inside (rho^max - Gamma_psi, rho^max), and
    e^psi(t) = (rho_hat^psi - rho^max) / Gamma_psi in (-1, 0)."""

    agent: str
    t: np.ndarray
    robustness: np.ndarray
    lower: np.ndarray
    rho_max: float
    e: np.ndarray
    window: tuple[float, float]


def funnel_series(design: Design, result, agent: str) -> FunnelSeries:
    td = design.tasks[agent]
    task = design.problem.task_of(agent)
    return FunnelSeries(agent, result.t, np.asarray(result.robustness_estimated[agent]),
                        td.rho_max - np.asarray(result.tightened_funnel[agent]), float(td.rho_max),
                        np.asarray(result.e[agent]), formula_window(task.formula))


@dataclass(frozen=True)
class DesignSeries:
    """The design stage's functions of time for one task: per conjunct gamma_j, rho^t_j, Gamma_j = gamma_j - rho^t_j
    (rows), Gamma_psi, and delta_r for the estimated agents."""

    agent: str
    t: np.ndarray
    labels: tuple[str, ...]
    gamma: np.ndarray
    tightening: np.ndarray
    tightened: np.ndarray
    tightened_psi: np.ndarray
    delta: Mapping[str, np.ndarray]
    rho_max: float
    t_star: float
    window: tuple[float, float]


def design_series(design: Design, agent: str, t: np.ndarray | None = None) -> DesignSeries:
    td = design.tasks[agent]
    if t is None:
        t = np.linspace(0.0, design.problem.simulation.t_end, 1001)
    t = np.asarray(t, dtype=float)
    gamma = np.array([c.funnel.value(t) for c in td.conjuncts])
    tight = np.array([c.tightening.value(t, design.error_bounds) for c in td.conjuncts])
    estimated = []
    for c in td.conjuncts:
        for r in c.estimated_agents:
            if r not in estimated:
                estimated.append(r)
    delta = {r: design.error_bounds[r].value(t) for r in estimated}
    return DesignSeries(agent, t, tuple(c.text for c in td.conjuncts), gamma, tight, gamma - tight,
                        td.tightened_funnel(t, design.error_bounds), delta, float(td.rho_max), float(td.t_star),
                        tuple(td.window))


# ----------------------------------------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------------------------------------
def _new_figure(size, **adjust):
    """A figure of fixed size with fixed margins (a layout engine would measure every text: slow, and the margins
    would depend on the data)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**{"left": 0.11, "right": 0.97, "bottom": 0.1, "top": 0.92, **adjust})
    return fig


def _plain_log_ticks(ax, axis="y") -> None:
    """Log-axis tick labels as plain text (1e-2, 0.1, 1, 10): the default labels are mathtext, costly to lay out."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def fmt(v, _pos):
        if v == 0:
            return "0"
        e = math.log10(abs(v))
        if abs(e - round(e)) > 1e-9:
            return ""
        return f"{v:g}"

    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_formatter(FuncFormatter(fmt))
    target.set_minor_formatter(NullFormatter())


def _save(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix) atomically, without timestamps."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix.lstrip(".").lower()
    metadata = {"CreationDate": None, "ModDate": None} if fmt == "pdf" else {"Software": None}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fig.savefig(fh, format=fmt, dpi=DPI, metadata=metadata)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _tell(progress: Callable[[str], None] | None, name: str) -> None:
    if progress is not None:
        progress(name)


def _save_both(fig, out: Path, stem: str) -> list[Path]:
    return [_save(fig, out / f"{stem}.png"), _save(fig, out / f"{stem}.pdf")]


def _agent_colour(design: Design, agent: str) -> str:
    return AGENT_COLOURS[design.problem.agent_ids.index(agent) % len(AGENT_COLOURS)]


def _mark_stop(ax, result) -> None:
    ts = _stop_time(result)
    if ts is not None:
        ax.axvline(ts, color="red", lw=1.0, ls=":", label=f"run stopped, t = {ts:.3g}")


def _shade_window(ax, window, label="task window") -> None:
    lo, hi = window
    if hi > lo:
        ax.axvspan(lo, hi, color="0.85", alpha=0.6, lw=0, label=f"{label} [{lo:g}, {hi:g}]", zorder=0)
    else:
        ax.axvline(lo, color="0.6", lw=6, alpha=0.5, label=f"{label} t = {lo:g}", zorder=0)


def _lower_from(t, lower, start) -> float:
    """min of the funnel's lower bound from ``start`` on (+inf if the run ended before)."""
    part = lower[t >= start]
    return float(np.min(part)) if part.size else math.inf


def _draw_trajectories(ax, design: Design, s: TrajectorySeries) -> None:
    from matplotlib.patches import Circle

    for a, c, rad, neg in s.targets:
        ax.add_patch(Circle(c, rad, facecolor="0.6" if not neg else "none", edgecolor="0.35", alpha=0.18 if not neg
                            else 0.8, hatch=None if not neg else "//", lw=1.0, zorder=1))
        ax.plot(*c, marker="+", color="0.35", ms=6, zorder=2)
        ax.annotate(f"target of {a}" if not neg else f"avoid ({a})", c, xytext=(3, 3), textcoords="offset points",
                    fontsize=7, color="0.25", zorder=2)
    for n, (r, discs) in enumerate(s.discs.items()):
        col = ESTIMATE_COLOURS[n % len(ESTIMATE_COLOURS)]
        for d in discs:
            ax.add_patch(Circle(d.center, d.radius, facecolor=col, edgecolor=col, alpha=0.15, lw=0.6, zorder=2))
    for a, p in s.paths.items():
        col = _agent_colour(design, a)
        ax.plot(p[:, 0], p[:, 1], color=col, lw=1.6, label=f"$x_{{{a}}}$", zorder=4)
        ax.plot(p[0, 0], p[0, 1], marker="x", color=col, ms=8, mew=2, zorder=5)
        ax.plot(p[-1, 0], p[-1, 1], marker="o", color=col, ms=6, zorder=5)
    for n, (r, e) in enumerate(s.estimates.items()):
        col = ESTIMATE_COLOURS[n % len(ESTIMATE_COLOURS)]
        ax.plot(e[:, 0], e[:, 1], color=col, lw=1.4, ls="--",
                label=f"$\\hat x_{{{r}}}^{{{s.focus}}}$ (+ $\\delta_{{{r}}}$ discs)",
                zorder=6)
    ax.set_xlim(*s.limits[0])
    ax.set_ylim(*s.limits[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("$x_{i,1}$")
    ax.set_ylabel("$x_{i,2}$")
    title = "(a) trajectories (x start, o end)"
    if s.omitted:
        title += f"; not shown (1-D): {', '.join(s.omitted)}"
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=2, framealpha=0.8)


def _draw_errors(ax, s: ErrorSeries, result) -> None:
    if not s.error:
        ax.text(0.5, 0.5, f"agent {s.focus} estimates no agent for its task", ha="center", va="center",
                transform=ax.transAxes)
    floor = 1e-12
    for n, r in enumerate(s.error):
        col = ESTIMATE_COLOURS[n % len(ESTIMATE_COLOURS)]
        ax.semilogy(s.t, np.maximum(s.error[r], floor), color=col, lw=1.4,
                    label=f"$\\|\\hat x_{{{r}}}^{{{s.focus}}} - x_{{{r}}}\\|$")
        ax.semilogy(s.t, s.delta[r], color=col, lw=1.2, ls="--", label=f"$\\delta_{{{r}}}$")
    _plain_log_ticks(ax)
    _mark_stop(ax, result)
    ax.set_xlabel("t [s]")
    ax.set_title(f"(b) estimation errors of agent {s.focus}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if s.error:
        ax.legend(fontsize=8, loc="best")


def _draw_estimated(ax, s: EstimatedRobustnessSeries, result) -> None:
    _shade_window(ax, s.window)
    ax.fill_between(s.t, s.lower, s.rho_max, color="tab:blue", alpha=0.08, lw=0)
    ax.plot(s.t, s.minimum, color="tab:blue", lw=1.6, label="$\\min_j \\hat\\rho^{\\psi_{%s,j}}$" % s.focus)
    ax.plot(s.t, s.smooth, color="tab:blue", lw=0.9, ls=":",
            label="smooth $\\hat\\rho^{\\psi_{%s}}$ (controller)" % s.focus)
    ax.plot(s.t, s.lower, color="k", lw=1.2, ls="--", label="$\\rho^{\\max} - \\Gamma_{\\psi_{%s}}(t)$" % s.focus)
    ax.axhline(s.rho_max, color="k", lw=1.0, ls="-.", label=f"$\\rho^{{\\max}}$ = {s.rho_max:.4g}")
    ax.axhline(0.0, color="0.4", lw=0.8)
    _mark_stop(ax, result)
    # the funnel starts far below: show the robustness, and the funnel's lower bound from the task window on
    if s.t.size:
        lo = float(min(np.min(s.minimum), np.min(s.smooth), _lower_from(s.t, s.lower, s.window[0])))
        hi = float(max(s.rho_max, np.max(s.minimum)))
        span = max(hi - lo, 1e-6)
        ax.set_ylim(lo - 0.15 * span, hi + 0.1 * span)
    ax.set_xlabel("t [s]")
    ax.set_title(f"(c) minimum estimated robustness of $\\phi_{{{s.focus}}}$", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def _draw_true(ax, s: TrueRobustnessSeries, result, verdict=None) -> None:
    _shade_window(ax, s.window)
    for j, (lab, est) in enumerate(zip(s.labels, s.estimated)):
        ax.plot(s.t, s.values[j], lw=1.4, color=AGENT_COLOURS[j % len(AGENT_COLOURS)],
                label=f"$\\rho^{{\\psi_{{{s.focus},{j + 1}}}}}$: {lab}" + (" (estimated)" if est else ""))
    ax.axhline(0.0, color="k", lw=1.0)
    _mark_stop(ax, result)
    title = f"(d) robustness of the conjuncts of $\\phi_{{{s.focus}}}$ (true states)"
    if verdict is not None and verdict.min_robustness is not None:
        title += (f"\n{'satisfied' if verdict.satisfied else 'NOT satisfied'}: "
                  f"min over window = {verdict.min_robustness:.4g}")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")


def paper_figures(design: Design, result, verification, out_dir, focus: str | None = None,
                  progress: Callable[[str], None] | None = None) -> list[Path]:
    """Fig. 2 of the paper for any spec: ``fig_a_trajectories``, ``fig_b_estimation_errors``,
    ``fig_c_estimated_robustness``, ``fig_d_true_robustness`` and the 2 x 2 ``fig2``, each as PNG and PDF.

    ``focus`` (default :func:`focus_agent`) is the agent shown in (b)-(d) and whose estimates (a) draws;
    ``progress`` is told each figure's name before it is drawn."""
    out = Path(out_dir)
    focus = focus_agent(design) if focus is None else str(focus)
    if design.problem.task_of(focus) is None:
        raise ValueError(f"focus agent {focus} has no task")
    verdict = None
    if verification is not None:
        verdict = next((tv for tv in verification.tasks if tv.agent == focus), None)
    sa = trajectory_series(design, result, focus)
    sb = estimation_error_series(design, result, focus)
    sc = estimated_robustness_series(design, result, focus)
    sd = true_robustness_series(design, result, focus)
    paths: list[Path] = []
    for stem, size, draw in (
        ("fig_a_trajectories", SIZE_TRAJECTORIES, lambda ax: _draw_trajectories(ax, design, sa)),
        ("fig_b_estimation_errors", SIZE_PANEL, lambda ax: _draw_errors(ax, sb, result)),
        ("fig_c_estimated_robustness", SIZE_PANEL, lambda ax: _draw_estimated(ax, sc, result)),
        ("fig_d_true_robustness", SIZE_PANEL, lambda ax: _draw_true(ax, sd, result, verdict)),
    ):
        _tell(progress, stem)
        fig = _new_figure(size)
        draw(fig.add_subplot(1, 1, 1))
        paths += _save_both(fig, out, stem)
    _tell(progress, "fig2")
    fig = _new_figure(SIZE_FIG2)
    axes = fig.subplots(2, 2)
    _draw_trajectories(axes[0, 0], design, sa)
    _draw_errors(axes[0, 1], sb, result)
    _draw_estimated(axes[1, 0], sc, result)
    _draw_true(axes[1, 1], sd, result, verdict)
    status = ""
    if not result.ok:
        status = f" - run stopped: {(result.violation or {}).get('message', result.status)}"
    fig.suptitle(f"{design.problem.name}: agent {focus}{status}", fontsize=11)
    paths += _save_both(fig, out, "fig2")
    return paths


def funnel_figures(design: Design, result, out_dir, progress: Callable[[str], None] | None = None) -> list[Path]:
    """One figure per tasked agent, ``funnel_<agent>.png``: rho_hat^psi(t) inside its funnel
    (rho^max - Gamma_psi(t), rho^max), and below it e^psi(t) in (-1, 0)."""
    out = Path(out_dir)
    names = _safe_names(list(design.tasks))
    paths = []
    for agent in design.tasks:
        _tell(progress, f"funnel_{names[agent]}")
        s = funnel_series(design, result, agent)
        fig = _new_figure(SIZE_FUNNEL)
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
        _shade_window(top, s.window)
        top.fill_between(s.t, s.lower, s.rho_max, color="tab:blue", alpha=0.15, lw=0,
                         label="funnel $(\\rho^{\\max} - \\Gamma_\\psi, \\rho^{\\max})$")
        top.plot(s.t, s.lower, color="k", lw=1.0, ls="--")
        top.axhline(s.rho_max, color="k", lw=1.0, ls="-.", label=f"$\\rho^{{\\max}}$ = {s.rho_max:.4g}")
        top.plot(s.t, s.robustness, color="tab:blue", lw=1.6, label="$\\hat\\rho^{\\psi}$ (smooth, estimated)")
        top.axhline(0.0, color="0.4", lw=0.8)
        _mark_stop(top, result)
        if s.t.size:
            lo = float(min(np.min(s.robustness), _lower_from(s.t, s.lower, s.window[0])))
            span = max(s.rho_max - lo, 1e-6)
            top.set_ylim(lo - 0.3 * span, s.rho_max + 0.1 * span)
        top.set_title(f"task of agent {agent}: {design.tasks[agent].formula_text}", fontsize=8, wrap=True)
        top.grid(True, alpha=0.3)
        top.legend(fontsize=8, loc="lower right")
        bottom.plot(s.t, s.e, color="tab:purple", lw=1.4, label="$e^{\\psi}(t)$")
        bottom.axhline(0.0, color="k", lw=0.8, ls="--")
        bottom.axhline(-1.0, color="k", lw=0.8, ls="--")
        _mark_stop(bottom, result)
        bottom.set_ylim(-1.1, 0.1)
        bottom.set_xlabel("t [s]")
        bottom.set_ylabel("$e^{\\psi}$ (must stay in (-1, 0))", fontsize=8)
        bottom.grid(True, alpha=0.3)
        paths.append(_save(fig, out / f"funnel_{names[agent]}.png"))
    return paths


def design_figures(design: Design, out_dir, progress: Callable[[str], None] | None = None) -> list[Path]:
    """One figure per tasked agent, ``design_<agent>.png``, over [0, t_end]: per conjunct gamma_j(t), rho^t_j(t) and
    Gamma_j(t) = gamma_j - rho^t_j (with Gamma_psi), and below it delta_r(t) of the agents the task estimates."""
    out = Path(out_dir)
    names = _safe_names(list(design.tasks))
    paths = []
    for agent in design.tasks:
        _tell(progress, f"design_{names[agent]}")
        s = design_series(design, agent)
        fig = _new_figure(SIZE_DESIGN, left=0.09, right=0.7, top=0.92)
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
        _shade_window(top, s.window, "enforced window")
        for j, lab in enumerate(s.labels):
            col = AGENT_COLOURS[j % len(AGENT_COLOURS)]
            top.plot(s.t, s.gamma[j], color=col, lw=1.5, label=f"$\\gamma_{{{j + 1}}}$  [{j + 1}] {lab}")
            if np.any(s.tightening[j] != 0):
                top.plot(s.t, s.tightening[j], color=col, lw=1.2, ls=":", label=f"$\\rho^t_{{{j + 1}}}$")
                top.plot(s.t, s.tightened[j], color=col, lw=1.2, ls="--",
                         label=f"$\\Gamma_{{{j + 1}}} = \\gamma_{{{j + 1}}} - \\rho^t_{{{j + 1}}}$")
        top.plot(s.t, s.tightened_psi, color="k", lw=1.2, label="$\\Gamma_\\psi$ (smooth min)")
        top.axhline(s.rho_max, color="0.3", lw=0.9, ls="-.", label=f"$\\rho^{{\\max}}$ = {s.rho_max:.4g}")
        top.axvline(s.t_star, color="0.3", lw=0.8, ls=":", label=f"$t^*$ = {s.t_star:g}")
        values = np.concatenate([s.gamma.ravel(), s.tightening.ravel(), s.tightened.ravel(), [s.rho_max]])
        positive = values[values > 0]
        if values.min() > 0:
            top.set_yscale("log")
            top.set_ylim(0.6 * float(positive.min()), 1.6 * float(values.max()))
        else:  # a negative Gamma_j is what this plot is for (Assumption 5 fails): keep it visible
            top.set_yscale("symlog", linthresh=0.1)
            top.set_ylim(1.5 * float(values.min()), 1.6 * float(values.max()))
        _plain_log_ticks(top)
        top.set_title(f"design of agent {agent}'s task: {design.tasks[agent].formula_text}", fontsize=8, loc="left")
        top.grid(True, alpha=0.3)
        top.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        if s.delta:
            for n, (r, d) in enumerate(s.delta.items()):
                bottom.semilogy(s.t, d, color=ESTIMATE_COLOURS[n % len(ESTIMATE_COLOURS)], lw=1.4,
                                label=f"$\\delta_{{{r}}}(t)$")
            _plain_log_ticks(bottom)
            bottom.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        else:
            bottom.text(0.5, 0.5, "no estimated agents in this task ($\\rho^t = 0$)", ha="center", va="center",
                        transform=bottom.transAxes)
        bottom.set_xlabel("t [s]")
        bottom.set_ylabel("error bounds")
        bottom.grid(True, which="both", alpha=0.3)
        paths.append(_save(fig, out / f"design_{names[agent]}.png"))
    return paths
