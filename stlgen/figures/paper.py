"""Figures: the paper's Fig. 2 for any spec, the two closed-loop checks (e^psi per agent against (-1, 0), and the
observer ratio ||x_tilde||/delta against 1), the funnel of every task, and the design's functions of time.

Every figure is written as PNG and PDF (vector), atomically and byte-for-byte deterministically
(:mod:`stlgen.figures.canvas`). The numbers a figure shows come from the ``*_series`` functions of
:mod:`stlgen.figures.series` (re-exported here), so tests check them. Every axis is labelled with its quantity and
unit: time in seconds; states, estimation errors and error bounds in the units of the state; robustness and
funnels in the units of the predicates (a squared norm for ``norm(...)^2 <= c``); e^psi and the observer ratio
are dimensionless. Agents get colours from a map sized to N (:func:`stlgen.figures.canvas.agent_colours`); an
estimate of agent r is drawn dashed in r's colour. File names built from agent ids keep only ``[A-Za-z0-9_-]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from stlgen.design.assembly import Design
from stlgen.figures import canvas as plot
from stlgen.figures.series import (
    ErrorSeries,
    EstimatedRobustnessSeries,
    TrajectorySeries,
    TrueRobustnessSeries,
    estimated_robustness_series,
    estimation_error_series,
    focus_agent,
    stop_time,
    trajectory_series,
    true_robustness_series,
)

__all__ = ["paper_figures"]

SIZE_PANEL = (6.4, 4.6)         # (b), (c), (d) alone
SIZE_TRAJECTORIES = (7.0, 7.0)  # (a) alone, legend below
SIZE_FIG2 = (13.0, 11.8)        # the 2 x 2 composite
SIZE_FUNNEL = (9.4, 6.4)
SIZE_DESIGN = (9.5, 6.2)
SIZE_CHECK = (8.6, 4.8)         # e^psi of every agent, the observer ratios
STATE = "units of the state"
PREDICATE = "units of the predicates"


# ----------------------------------------------------------------------------------------------------------
# Fig. 2 (a): trajectories, targets, estimates and their uncertainty discs
# ----------------------------------------------------------------------------------------------------------
def _rgba(colour, alpha: float):
    from matplotlib.colors import to_rgba

    return to_rgba(colour, alpha)


def _draw_targets(ax, s: TrajectorySeries, colours) -> list:
    """The ball predicates' discs in their owner's colour; targets shared by several agents drawn once, with one
    label naming them all. Returns the labels to place."""
    from matplotlib.patches import Circle

    owners: dict[tuple, list[str]] = {}
    for a, c, rad, neg in s.targets:
        owners.setdefault((tuple(c), rad, neg), []).append(a)
    labels = []
    for (c, rad, neg), agents in owners.items():
        col = colours[agents[0]] if len(agents) == 1 else "0.1"
        ax.add_patch(Circle(c, rad, facecolor=_rgba(col, 0.0 if neg else 0.07), edgecolor=_rgba(col, 0.75),
                            hatch="//" if neg else None, lw=1.0, zorder=1))
        ax.plot(*c, marker="+", color=col, ms=7, zorder=2)
        names = ", ".join(agents)
        labels.append((f"avoid ({names})" if neg else f"target of {names}", c, _rgba(col, 1.0)))
    return labels


def _draw_trajectories(ax, design: Design, s: TrajectorySeries, colours, fig=None) -> None:
    from matplotlib.patches import Circle

    labels = _draw_targets(ax, s, colours)
    for r, discs in s.discs.items():
        for d in discs:
            ax.add_patch(Circle(d.center, d.radius, facecolor=_rgba(colours[r], 0.05),
                                edgecolor=_rgba(colours[r], 0.6), lw=0.8, ls="--", zorder=3))
    many = len(s.paths) > plot.LEGEND_LIMIT
    for a, p in s.paths.items():
        ax.plot(p[:, 0], p[:, 1], color=colours[a], lw=1.5 if not many else 0.9, zorder=4,
                label=None if many else f"$x_{{{a}}}$")
        ax.plot(p[0, 0], p[0, 1], marker="x", color=colours[a], ms=7, mew=1.8, zorder=5)
        ax.plot(p[-1, 0], p[-1, 1], marker="o", color=colours[a], ms=5, zorder=5)
    for r, e in s.estimates.items():
        times = ", ".join(f"{d.t:.2g}" for d in s.discs.get(r, ()))
        ax.plot(e[:, 0], e[:, 1], color=colours[r], lw=1.3, ls="--", zorder=6,
                label=f"$\\hat x_{{{r}}}^{{{s.focus}}}$, $\\delta_{{{r}}}$ discs at t = {times}")
    ax.set_xlim(*s.limits[0])
    ax.set_ylim(*s.limits[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"$x_{{i,1}}$ ({STATE})")
    ax.set_ylabel(f"$x_{{i,2}}$ ({STATE})")
    title = "(a) trajectories (x start, o end), targets and estimates"
    if s.omitted:
        title += f"; not shown (1-D): {', '.join(s.omitted)}"
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if len(labels) <= 3 * plot.LEGEND_LIMIT:
        plot.place_labels(ax, labels)
    if many and fig is not None:
        plot.colour_bar(fig, ax, list(s.paths), colours)
    handles, names = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, names, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1),
                  ncol=min(5, len(handles)) if not s.estimates else min(4, len(handles)), frameon=False)


# ----------------------------------------------------------------------------------------------------------
# Fig. 2 (b) - (d)
# ----------------------------------------------------------------------------------------------------------
def _draw_errors(ax, s: ErrorSeries, result, colours) -> None:
    if not s.error:
        ax.text(0.5, 0.5, f"agent {s.focus} estimates no agent for its task", ha="center", va="center",
                transform=ax.transAxes)
    for r in s.error:
        ax.semilogy(s.t, np.maximum(s.error[r], 1e-12), color=colours[r], lw=1.3,
                    label=f"$\\|\\hat x_{{{r}}}^{{{s.focus}}} - x_{{{r}}}\\|$")
        ax.semilogy(s.t, s.delta[r], color=colours[r], lw=1.2, ls="--", label=f"bound $\\delta_{{{r}}}(t)$")
    plot.plain_log_ticks(ax)
    plot.mark_stop(ax, stop_time(result))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"estimation error, bound ({STATE})")
    ax.set_title(f"(b) estimation errors of agent {s.focus}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if s.error:
        ax.legend(fontsize=8, loc="upper right")


def _estimated_lines(ax, s: EstimatedRobustnessSeries, labelled: bool = True) -> None:
    ax.fill_between(s.t, s.lower, s.rho_max, color="tab:blue", alpha=0.08, lw=0)
    ax.plot(s.t, s.minimum, color="tab:blue", lw=1.6,
            label="$\\min_j \\hat\\rho^{\\psi_{%s,j}}$" % s.focus if labelled else None)
    ax.plot(s.t, s.smooth, color="tab:blue", lw=0.9, ls=":",
            label="smooth $\\hat\\rho^{\\psi_{%s}}$ (controller)" % s.focus if labelled else None)
    ax.plot(s.t, s.lower, color="k", lw=1.2, ls="--",
            label="$\\rho^{\\max} - \\Gamma_{\\psi_{%s}}(t)$" % s.focus if labelled else None)
    ax.axhline(s.rho_max, color="k", lw=1.0, ls="-.",
               label=f"$\\rho^{{\\max}}$ = {s.rho_max:.4g}" if labelled else None)
    ax.axhline(0.0, color="0.4", lw=0.8)


def _window_inset(ax, t, window, values, top, draw) -> None:
    """Zoom on the task window: the funnel's whole range at t = 0 dwarfs the margins that decide the task."""
    lo, hi = window
    span = max(hi - lo, 0.05 * max(float(t[-1]) if t.size else 1.0, 1e-9))
    mask = (t >= lo - 0.1 * span) & (t <= hi + 0.1 * span)
    if np.count_nonzero(mask) < 2:
        return
    bottom = float(min(np.min(v[mask]) for v in values))
    xlim = (lo - 0.1 * span, hi + 0.1 * span)
    plot.zoom_inset(ax, [0.5, 0.1, 0.47, 0.42], xlim, plot.padded(bottom, top, 0.15, 0.2), draw)


def _draw_estimated(ax, s: EstimatedRobustnessSeries, result) -> None:
    plot.shade_window(ax, s.window)
    _estimated_lines(ax, s)
    plot.mark_stop(ax, stop_time(result))
    if s.t.size:  # the whole funnel, from its lower edge at t = 0 up to rho_max
        ax.set_ylim(*plot.padded(float(min(np.min(s.lower), np.min(s.minimum), np.min(s.smooth))),
                                 float(max(s.rho_max, np.max(s.minimum))), 0.04, 0.08))
        def draw_inset(ins):
            plot.shade_window(ins, s.window, label=None)
            _estimated_lines(ins, s, False)

        _window_inset(ax, s.t, s.window, (s.lower, s.minimum, s.smooth), s.rho_max, draw_inset)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"estimated robustness ({PREDICATE})")
    ax.set_title(f"(c) minimum estimated robustness of $\\phi_{{{s.focus}}}$ in its funnel", fontsize=10)
    ax.grid(True, alpha=0.3)
    # below the curve, right of the funnel's start and left of the inset: the empty part of the panel
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.09, 0.02), framealpha=0.9)


def _conjunct_colours(design: Design, focus: str, colours) -> list:
    """Each conjunct of the focus agent's task in the colour of the other agent it involves (x_4 in ||x_2 - x_4||),
    or of the focus agent for a conjunct of its own state only: the same colours as panels (a) and (b)."""
    literals = design.problem.required_task(focus).formula.body.literals
    return [colours[next((a for a in reversed(lit.agents) if a != focus), focus)] for lit in literals]


def _draw_true(ax, s: TrueRobustnessSeries, result, colours, verdict=None) -> None:
    plot.shade_window(ax, s.window)
    for j, (lab, est) in enumerate(zip(s.labels, s.estimated, strict=True)):
        ax.plot(s.t, s.values[j], lw=1.4, color=colours[j],
                label=f"$\\rho^{{\\psi_{{{s.focus},{j + 1}}}}}$: {lab}" + (" (estimated)" if est else ""))
    ax.axhline(0.0, color="k", lw=1.0)
    plot.mark_stop(ax, stop_time(result))
    title = f"(d) robustness of the conjuncts of $\\phi_{{{s.focus}}}$ (true states)"
    if verdict is not None and verdict.min_robustness is not None:
        title += (f"\n{'satisfied' if verdict.satisfied else 'NOT satisfied'}: "
                  f"min over window = {verdict.min_robustness:.4g}")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"robustness ({PREDICATE})")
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
    colours = plot.agent_colours(design.problem.agent_ids)
    sa = trajectory_series(design, result, focus)
    sb = estimation_error_series(design, result, focus)
    sc = estimated_robustness_series(design, result, focus)
    sd = true_robustness_series(design, result, focus)
    conjunct_colours = _conjunct_colours(design, focus, colours)
    paths: list[Path] = []
    for stem, size, adjust, draw in (
        ("fig_a_trajectories", SIZE_TRAJECTORIES, {"bottom": 0.2, "top": 0.94},
         lambda fig, ax: _draw_trajectories(ax, design, sa, colours, fig)),
        ("fig_b_estimation_errors", SIZE_PANEL, {}, lambda fig, ax: _draw_errors(ax, sb, result, colours)),
        ("fig_c_estimated_robustness", SIZE_PANEL, {}, lambda fig, ax: _draw_estimated(ax, sc, result)),
        ("fig_d_true_robustness", SIZE_PANEL, {"top": 0.88},
         lambda fig, ax: _draw_true(ax, sd, result, conjunct_colours, verdict)),
    ):
        plot.tell(progress, stem)
        fig = plot.new_figure(size, **adjust)
        draw(fig, fig.add_subplot(1, 1, 1))
        paths += plot.save_all(fig, out, stem)
    plot.tell(progress, "fig2")
    fig = plot.new_figure(SIZE_FIG2, left=0.07, right=0.98, bottom=0.05, top=0.93, hspace=0.42, wspace=0.22)
    axes = fig.subplots(2, 2, height_ratios=[1.15, 1])
    _draw_trajectories(axes[0, 0], design, sa, colours, fig)
    _draw_errors(axes[0, 1], sb, result, colours)
    _draw_estimated(axes[1, 0], sc, result)
    _draw_true(axes[1, 1], sd, result, conjunct_colours, verdict)
    status = ""
    if not result.ok:
        status = f" - run stopped: {(result.violation or {}).get('message', result.status)}"
    fig.suptitle(f"{design.problem.name}: agent {focus}{status}", fontsize=11)
    paths += plot.save_all(fig, out, "fig2")
    return paths
