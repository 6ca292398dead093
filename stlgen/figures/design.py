"""Figures of a design (stlgen design --plot): per task gamma_j, rho^t_j and Gamma_j = gamma_j - rho^t_j, and delta_r
of every estimated agent."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from stlgen.design.assembly import Design
from stlgen.figures import canvas as plot
from stlgen.figures.funnel_series import DesignSeries, design_series
from stlgen.figures.paper import PREDICATE, SIZE_DESIGN, STATE
from stlgen.figures.series import _safe_names


def _draw_design_top(top, s: DesignSeries, design: Design) -> None:
    from matplotlib import colormaps

    plot.shade_window(top, s.window, "enforced window")
    for j, lab in enumerate(s.labels):
        col = colormaps["tab10"](j % 10)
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
    else:  # a negative Gamma_j is what this plot is for (Assumption 6 fails): keep it visible
        top.set_yscale("symlog", linthresh=0.1)
        top.set_ylim(1.5 * float(values.min()), 1.6 * float(values.max()))
    plot.plain_log_ticks(top)
    top.set_title(f"design of agent {s.agent}'s task: {design.tasks[s.agent].formula_text}", fontsize=8, loc="left")
    top.set_ylabel(f"funnel widths ({PREDICATE})", fontsize=9)
    top.grid(True, alpha=0.3)
    top.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


def design_figures(design: Design, out_dir, progress: Callable[[str], None] | None = None) -> list[Path]:
    """One figure per tasked agent, ``design_<agent>`` (PNG and PDF), over [0, t_end]: per conjunct gamma_j(t),
    rho^t_j(t) and Gamma_j(t) = gamma_j - rho^t_j (with Gamma_psi), and below it delta_r(t) of the agents the task
    estimates."""
    out = Path(out_dir)
    names = _safe_names(list(design.tasks))
    colours = plot.agent_colours(design.problem.agent_ids)
    paths = []
    for agent in design.tasks:
        plot.tell(progress, f"design_{names[agent]}")
        s = design_series(design, agent)
        fig = plot.new_figure(SIZE_DESIGN, left=0.09, right=0.7, top=0.92)
        top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
        _draw_design_top(top, s, design)
        if s.delta:
            for r, d in s.delta.items():
                bottom.semilogy(s.t, d, color=colours[r], lw=1.4, label=f"$\\delta_{{{r}}}(t)$")
            plot.plain_log_ticks(bottom)
            bottom.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        else:
            bottom.text(0.5, 0.5, "no estimated agents in this task ($\\rho^t = 0$)", ha="center", va="center",
                        transform=bottom.transAxes)
        bottom.set_xlabel("t [s]")
        bottom.set_ylabel(f"error bounds ({STATE})", fontsize=9)
        bottom.grid(True, which="both", alpha=0.3)
        paths += plot.save_all(fig, out, f"design_{names[agent]}")
    return paths
