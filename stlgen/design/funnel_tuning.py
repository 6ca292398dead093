"""Control-funnel tuning of one conjunct: gamma_j(t) = (gamma0 - gamma_inf) e^{-l t} + gamma_inf (eq. (prescribed
performance on the tasks)) for the rules of :mod:`stlgen.design.task`.

- gamma_inf between rho^t_j(inf) + ln(p)/eta and rho^max - r (capped at the initial width when the task starts
  close to rho^max, else e(0) would sit at the funnel's upper edge);
- gamma0 so that every conjunct starts with the same tightened width: Gamma_psi(0) = (1 + initial_slack)
  (rho^max - rho(0)), i.e. e(0) = -1 / (1 + initial_slack); when t* = 0 (a G[0,b] task must hold from the start)
  gamma0 = rho^max - r instead, constant width;
- the decay reaches rho^max - r at t* with 10 % slack:
  l = 1.1 ln((gamma0 - gamma_inf) / (rho^max - r - gamma_inf)) / t*;
- gamma0 is widened until gamma_j stays above rho^t_j + ln(p)/eta at all times (the saturated tightening needs it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.design.funnels import ControlFunnel, exponential


@dataclass(frozen=True)
class FunnelTargets:
    """What the funnels of one task must meet: rho^max, r, t*, the smooth-min slack and the common initial width."""

    rho_max: float
    margin: float
    t_star: float
    slack: float
    width0: float
    tag: str


def _decay(target: FunnelTargets, g0: float, g_inf: float, given) -> float:
    if given is not None and given.decay is not None:
        return float(given.decay)
    upper = target.rho_max - target.margin
    if target.rho_max - g0 >= target.margin:
        return 1.0
    if target.t_star <= 0 or upper <= g_inf:
        return math.inf
    return 1.1 * math.log((g0 - g_inf) / (upper - g_inf)) / target.t_star


def conjunct_funnel(target: FunnelTargets, j: int, text: str, given, rt_grid: np.ndarray, rt_zero: float,
                    rt_inf: float, grid: np.ndarray) -> tuple[ControlFunnel, list[AssumptionCheck]]:
    """gamma_j of conjunct j (0-based) from the targets; ``given`` holds explicit numbers (any may be None)."""
    checks: list[AssumptionCheck] = []
    lower_inf = rt_inf + target.slack
    upper = target.rho_max - target.margin
    start = target.width0 + rt_zero
    g_inf = given.gamma_inf if given is not None and given.gamma_inf is not None else (
        lower_inf + 0.5 * (upper - lower_inf) if upper > lower_inf else upper)
    if (given is None or given.gamma_inf is None) and g_inf > start:
        g_inf = max(start, min(lower_inf * (1 + 1e-3) + 1e-9, upper))
    if given is not None and given.gamma0 is not None:
        g0 = float(given.gamma0)
    elif target.t_star <= 0:
        g0 = max(upper, g_inf)
        g_inf = min(g_inf, g0)
    else:
        g0 = max(start, g_inf)
    decay = _decay(target, g0, g_inf, given)
    if (given is None or given.gamma0 is None) and target.t_star > 0:
        for _ in range(80):
            if not math.isfinite(decay):
                break
            width = exponential(grid, g0, g_inf, decay) - rt_grid
            if width.min() > target.slack + 1e-3 * max(1.0, abs(target.rho_max)):
                break
            g0 *= 1.25
            decay = _decay(target, g0, g_inf, given)
    if not math.isfinite(decay):
        checks.append(AssumptionCheck(
            8, f"{target.tag}, conjunct {j + 1} ({text!r}): gamma can reach rho_max - r by t*", False,
            f"t* = {target.t_star:g}, gamma_inf = {g_inf:.4g} >= rho_max - r = {upper:.4g}: no decay reaches "
            "the target", margin=float(upper - g_inf), time=target.t_star))
        decay = 1.0
    return ControlFunnel(float(g0), float(g_inf), float(decay)), checks
