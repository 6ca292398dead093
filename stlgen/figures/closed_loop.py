"""Figures of a closed-loop run beyond Fig. 2: e^psi(t) of every agent against (-1, 0), ||x_tilde_r^i|| / delta_r^i of
every estimator against 1, and each task's robustness in its funnel."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from stlgen.design.assembly import Design
from stlgen.figures import canvas as plot
from stlgen.figures.funnel_series import (
    FunnelErrorSeries,
    FunnelSeries,
    ObserverRatioSeries,
    funnel_error_series,
    funnel_series,
    observer_ratio_series,
)
from stlgen.figures.paper import PREDICATE, SIZE_CHECK, SIZE_FUNNEL, _window_inset
from stlgen.figures.series import _safe_names, stop_time


# ----------------------------------------------------------------------------------------------------------
# Closed-loop checks: e^psi of every agent, the observer ratios
# ----------------------------------------------------------------------------------------------------------
def _draw_funnel_errors(ax, s: FunnelErrorSeries, colours, fig) -> None:
    ax.axhspan(-1.0, 0.0, color="tab:green", alpha=0.07, lw=0, label="(-1, 0): inside the funnel")
    many = len(s.e) > plot.LEGEND_LIMIT
    for a, e in s.e.items():
        ax.plot(s.t, e, color=colours[a], lw=1.2 if not many else 0.7, label=None if many else f"agent {a}")
    for edge in (-1.0, 0.0):
        ax.axhline(edge, color="k", lw=0.9, ls="--")
    plot.mark_stop(ax, s.stop)
    values = [v for v in s.e.values() if v.size]
    lo = min([-1.0] + [float(np.min(v)) for v in values])
    hi = max([0.0] + [float(np.max(v)) for v in values])
    ax.set_ylim(max(lo, -3.0) - 0.1, min(hi, 2.0) + 0.1)
    if s.e:
        agent, margin = s.worst()
        ax.set_title(f"funnel errors $e^{{\\psi_i}}(t)$, which must stay in (-1, 0): closest to an edge is agent "
                     f"{agent} (distance {margin:.3g})", fontsize=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$e^{\\psi_i} = (\\hat\\rho^{\\psi_i} - \\rho^{\\max}_i) / \\Gamma_{\\psi_i}$ (dimensionless)",
                  fontsize=8)
    ax.grid(True, alpha=0.3)
    if many:
        plot.colour_bar(fig, ax, list(s.e), colours)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)


def _draw_observer_ratios(ax, s: ObserverRatioSeries, colours) -> None:
    many = len(s.ratio) > plot.LEGEND_LIMIT
    styles = ("-", "--", ":", "-.")
    by_target: dict[str, int] = {}
    for (i, r), ratio in s.ratio.items():
        k = by_target.get(r, 0)
        by_target[r] = k + 1
        ax.semilogy(s.t, np.maximum(ratio, 1e-8), color=colours[r] if not many else "0.6", lw=1.1 if not many else 0.5,
                    ls=styles[k % len(styles)] if not many else "-",
                    label=None if many else f"$\\|\\tilde x_{{{r}}}^{{{i}}}\\| / \\delta_{{{r}}}$")
    if many and s.ratio:
        ax.semilogy(s.t, np.maximum(np.max(np.vstack(list(s.ratio.values())), axis=0), 1e-8), color="k", lw=1.2,
                    label=f"max over the {len(s.ratio)} estimators")
    ax.axhline(1.0, color="k", lw=1.4, ls="--", label="guarantee: below 1")
    plot.mark_stop(ax, s.stop)
    plot.plain_log_ticks(ax)
    ax.set_title(f"observer: $\\|\\tilde x_r^i\\| / \\delta_r^i$ per estimator i of agent r, "
                 f"max = {s.maximum():.3g}", fontsize=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$\\|\\hat x_r^i - x_r\\| / \\delta_r^i$ (dimensionless)", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)


def closed_loop_figures(design: Design, result, out_dir, progress: Callable[[str], None] | None = None) -> list[Path]:
    """``funnel_errors``: e^psi(t) of every tasked agent against (-1, 0); ``observer_ratios``: ||x_tilde_r^i||/delta_r^i
    of every estimator against 1 (x_tilde from the trajectory's x_hat - x). PNG and PDF each."""
    out = Path(out_dir)
    colours = plot.agent_colours(design.problem.agent_ids)
    plot.tell(progress, "funnel_errors")
    fig = plot.new_figure(SIZE_CHECK, left=0.1, right=0.78, bottom=0.12, top=0.9)
    _draw_funnel_errors(fig.add_subplot(1, 1, 1), funnel_error_series(design, result), colours, fig)
    paths = plot.save_all(fig, out, "funnel_errors")
    plot.tell(progress, "observer_ratios")
    fig = plot.new_figure(SIZE_CHECK, left=0.1, right=0.78, bottom=0.12, top=0.9)
    _draw_observer_ratios(fig.add_subplot(1, 1, 1), observer_ratio_series(design, result), colours)
    return paths + plot.save_all(fig, out, "observer_ratios")


# ----------------------------------------------------------------------------------------------------------
# One task's funnel; one task's design
# ----------------------------------------------------------------------------------------------------------
def _funnel_lines(ax, s: FunnelSeries, labelled: bool = True) -> None:
    ax.fill_between(s.t, s.lower, s.rho_max, color="tab:blue", alpha=0.15, lw=0,
                    label="funnel $(\\rho^{\\max} - \\Gamma_\\psi(t), \\rho^{\\max})$" if labelled else None)
    ax.plot(s.t, s.lower, color="k", lw=1.0, ls="--",
            label="lower edge $\\rho^{\\max} - \\Gamma_\\psi(t)$" if labelled else None)
    ax.axhline(s.rho_max, color="k", lw=1.0, ls="-.",
               label=f"$\\rho^{{\\max}}$ = {s.rho_max:.4g}" if labelled else None)
    ax.plot(s.t, s.robustness, color="tab:blue", lw=1.6,
            label="$\\hat\\rho^{\\psi}$ (smooth, estimated)" if labelled else None)
    ax.axhline(0.0, color="0.4", lw=0.8)


def _draw_funnel(fig, design: Design, s: FunnelSeries, result) -> None:
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    plot.shade_window(top, s.window)
    _funnel_lines(top, s)
    plot.mark_stop(top, stop_time(result))
    if s.t.size:  # the whole funnel: its lower edge at t = 0 is not clipped
        top.set_ylim(*plot.padded(float(min(np.min(s.lower), np.min(s.robustness))), s.rho_max, 0.04, 0.08))
        def draw_inset(ins):
            plot.shade_window(ins, s.window, label=None)
            _funnel_lines(ins, s, False)

        _window_inset(top, s.t, s.window, (s.lower, s.robustness), s.rho_max, draw_inset)
    top.set_title(f"task of agent {s.agent}: {design.tasks[s.agent].formula_text}", fontsize=8, loc="left",
                  wrap=True)
    top.set_ylabel(f"robustness ({PREDICATE})", fontsize=9)
    top.grid(True, alpha=0.3)
    top.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)
    bottom.axhspan(-1.0, 0.0, color="tab:green", alpha=0.07, lw=0, label="(-1, 0): inside the funnel")
    bottom.plot(s.t, s.e, color="tab:purple", lw=1.4, label="$e^{\\psi}(t)$")
    for edge in (-1.0, 0.0):
        bottom.axhline(edge, color="k", lw=0.8, ls="--")
    plot.mark_stop(bottom, stop_time(result))
    lo = min(-1.0, float(np.min(s.e))) if s.e.size else -1.0
    bottom.set_ylim(max(lo, -3.0) - 0.1, 0.1)
    bottom.set_xlabel("t [s]")
    bottom.set_ylabel("$e^{\\psi}$ (dimensionless)", fontsize=9)
    bottom.grid(True, alpha=0.3)
    bottom.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)


def funnel_figures(design: Design, result, out_dir, progress: Callable[[str], None] | None = None) -> list[Path]:
    """One figure per tasked agent, ``funnel_<agent>`` (PNG and PDF): rho_hat^psi(t) inside its funnel
    (rho^max - Gamma_psi(t), rho^max) with the task window zoomed in, and below it e^psi(t) in (-1, 0)."""
    out = Path(out_dir)
    names = _safe_names(list(design.tasks))
    paths = []
    for agent in design.tasks:
        plot.tell(progress, f"funnel_{names[agent]}")
        fig = plot.new_figure(SIZE_FUNNEL, left=0.1, right=0.72, top=0.9)
        _draw_funnel(fig, design, funnel_series(design, result, agent), result)
        paths += plot.save_all(fig, out, f"funnel_{names[agent]}")
    return paths
