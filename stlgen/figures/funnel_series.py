"""The numbers behind the figures of :mod:`stlgen.figures.closed_loop` and :mod:`stlgen.figures.design`: the funnels
the guarantees are stated with, as plain frozen series (the Fig. 2 series are in :mod:`stlgen.figures.series`):

- :func:`funnel_series`, :func:`funnel_error_series`: the controller's funnel and e^psi(t), which must stay in
  (-1, 0) (Section 4);
- :func:`observer_ratio_series`: ||x_tilde_r^i(t)|| / delta_r^i(t) of every estimator, which must stay below 1
  (Section 2.5), with x_tilde = x_hat - x computed from the trajectory;
- :func:`design_series`: gamma_j, rho^t_j, Gamma_j and delta_r of the design stage.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from stlgen.design.assembly import Design
from stlgen.figures.series import stop_time
from stlgen.stl.syntax import window as formula_window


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
    task = design.problem.required_task(agent)
    return FunnelSeries(agent, result.t, np.asarray(result.robustness_estimated[agent]),
                        td.rho_max - np.asarray(result.tightened_funnel[agent]), float(td.rho_max),
                        np.asarray(result.e[agent]), formula_window(task.formula))


@dataclass(frozen=True)
class FunnelErrorSeries:
    """e^psi_i(t) = (rho_hat^psi_i - rho^max_i) / Gamma_psi_i of every tasked agent (Section 4), which the controller
    keeps in (-1, 0); ``stop`` is the time the run stopped at (None if it ran to the end)."""

    t: np.ndarray
    e: Mapping[str, np.ndarray]
    stop: float | None

    def worst(self) -> tuple[str, float]:
        """The agent whose e^psi came closest to the edge of (-1, 0), and that distance (negative: it left)."""
        margins = {a: float(np.min(np.minimum(v + 1.0, -v))) for a, v in self.e.items() if v.size}
        agent = min(margins, key=lambda a: margins[a])
        return agent, margins[agent]


def funnel_error_series(design: Design, result) -> FunnelErrorSeries:
    return FunnelErrorSeries(result.t, {a: np.asarray(result.e[a]) for a in design.tasks}, stop_time(result))


@dataclass(frozen=True)
class ObserverRatioSeries:
    """||x_tilde_r^i(t)|| / delta_r^i(t) for every estimator (i, r) that ran, with x_tilde_r^i = x_hat_r^i - x_r
    computed from the trajectory's states and estimates; the k-hop observer guarantees it stays below 1."""

    t: np.ndarray
    ratio: Mapping[tuple[str, str], np.ndarray]
    stop: float | None

    def maximum(self) -> float:
        return max((float(np.max(v)) for v in self.ratio.values() if v.size), default=0.0)


def observer_ratio_series(design: Design, result) -> ObserverRatioSeries:
    ratio = {}
    for (i, r), xhat in result.xhat.items():
        error = np.linalg.norm(np.asarray(xhat) - np.asarray(result.x[r]), axis=1)
        ratio[(i, r)] = error / np.asarray(result.delta[(i, r)])
    return ObserverRatioSeries(result.t, ratio, stop_time(result))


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
                        (td.window[0], td.window[1]))
