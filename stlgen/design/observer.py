"""Observer design (Section 2.5 of the paper): the funnels rho_r^i(t) of the k-hop PPSO (eq. (observer dynamics))
and the guaranteed error bounds delta_r(t).

Vector states: the observer runs per coordinate (the paper's Kronecker extension) and guarantees
``|xi_{r,c}^i| < rho_r^i`` for every coordinate c; then ``||x_tilde_r^i||_2 < delta_r(t) = sqrt(n_r) ||rho_r(t)||_2 /
lambda_min(M_r)`` (a bound on the Euclidean norm of the whole estimation error, the same for every estimator of r).
"""
from __future__ import annotations

import math

import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.analysis.graphs import Analysis
from stlgen.design.funnels import ErrorBound, ObserverFunnel, time_derivative, time_function
from stlgen.errors import NumericOverflowError
from stlgen.problem.options import ObserverOptions
from stlgen.problem.problem import Problem


def _initial_consensus_error(problem: Problem, analysis: Analysis, i: str, r: str) -> np.ndarray:
    """xi_r^i(0) per coordinate: sum over peers (x_hat_r^i - x_hat_r^l) + sum over relays (x_hat_r^i - x_r)."""
    inputs = analysis.estimator_inputs[(i, r)]
    own = np.array(problem.initial_estimate(i, r))
    xi = np.zeros_like(own)
    for peer in inputs.peers:
        xi += own - np.array(problem.initial_estimate(peer, r))
    for _l in inputs.relays:
        xi += own - np.array(problem.agent(r).initial_state)
    return xi


def observer_design(problem: Problem, analysis: Analysis):
    """Observer funnels rho_r^i, error bounds delta_r (Section 2.5) and the observer lines of the report: Definition 1
    for user-given funnels (needed by Assumption 5), the second half of Assumption 9, and a numerical feasibility
    check of the observer speed."""
    funnels: dict[tuple[str, str], ObserverFunnel] = {}
    bounds: dict[str, ErrorBound] = {}
    checks: list[AssumptionCheck] = []
    worst_ratio, worst_pair = 0.0, None
    horizon = np.linspace(0.0, max(10.0, 10.0 * problem.simulation.t_end), 20001)
    for r, coupling in analysis.observers.items():
        o: ObserverOptions = problem.design.observer_for(r)
        n_r = problem.agent(r).n
        starts = []
        custom = o.funnel
        if custom is not None:
            checks.append(_prescribed_performance_check(r, custom, horizon))
        for i in coupling.estimators:
            funnels[(i, r)], rho0, ratio = _observer_funnel(problem, analysis, i, r, o, horizon)
            starts.append(rho0)
            if ratio >= worst_ratio:
                worst_ratio, worst_pair = ratio, (i, r)
        if custom is not None:
            bounds[r] = ErrorBound(r, math.sqrt(n_r) * math.sqrt(len(starts)) / coupling.lambda_min,
                                   0.0, 0.0, 0.0, 0.0, funnel=custom)
            continue
        bounds[r] = _error_bound(r, n_r, coupling.lambda_min, starts, o)
    speed = _observer_speed_check(problem, analysis, funnels)
    if speed is not None:
        checks.append(speed)
    if funnels:
        checks.append(_observer_initialisation_check(worst_ratio, worst_pair))
    return funnels, bounds, checks


def _prescribed_performance_check(r: str, custom, horizon: np.ndarray) -> AssumptionCheck:
    """Definition 1 for a user-given observer funnel of agent ``r``: a prescribed performance function is C^1,
    positive, bounded, with bounded derivative (checked on ``horizon``; needed by Assumption 5)."""
    vals = time_function(custom, horizon)
    slope = time_function(time_derivative(custom), horizon)
    ok = bool(np.all(np.isfinite(vals)) and np.all(vals > 0) and np.all(np.isfinite(slope)))
    return AssumptionCheck(
        5, f"observer funnel of agent {r} is a prescribed performance function (Definition 1)", ok,
        f"on [0, {horizon[-1]:g}]: min rho = {np.nanmin(vals):.4g}, max rho = {np.nanmax(vals):.4g}, "
        f"max |rho'| = {np.nanmax(np.abs(slope)):.4g}", margin=float(np.nanmin(vals)),
        time=float(horizon[int(np.nanargmin(vals))]))


def _observer_funnel(problem: Problem, analysis: Analysis, i: str, r: str, o: ObserverOptions,
                     horizon: np.ndarray) -> tuple[ObserverFunnel, float, float]:
    """The funnel rho_r^i of estimator ``i`` of agent ``r`` (the user's funnel, or the exponential one started above
    the initial consensus error), its rho(0), and the ratio max_c |xi_r^i(0)| / rho_r^i(0) of Assumption 9."""
    custom = o.funnel
    xi0 = float(np.max(np.abs(_initial_consensus_error(problem, analysis, i, r))))
    if custom is not None:
        rho0 = float(custom(0.0))
        funnel = ObserverFunnel(i, r, rho0, float(custom(horizon[-1])), 0.0, xi0, funnel=custom)
    else:
        rho0 = o.rho0 if o.rho0 is not None else (1.0 + o.margin) * xi0 + o.floor
        funnel = ObserverFunnel(i, r, float(rho0), o.floor, o.decay, xi0)
    ratio = xi0 / rho0 if rho0 > 0 else math.inf
    return funnel, rho0, ratio


def _observer_speed_check(problem: Problem, analysis: Analysis,
                          funnels: dict[tuple[str, str], ObserverFunnel]) -> AssumptionCheck | None:
    """Numerical feasibility (not one of the paper's assumptions): the PPSO corrects at most about
    lambda_max(M_r) J(e) eps(e) / rho per unit time; with |e| kept below 0.99 that must beat the funnel's own
    shrinking l (rho0 - rho_inf) at t = 0, or no double-precision run can follow it (docs/numerics.md). None when no
    funnel shrinks."""
    speed_ratio, speed_pair = math.inf, None
    e_max = 0.99
    gain = math.log(2.0 / (1.0 - e_max**2)) if problem.design.observer.gain == "printed" else 2.0 / (1.0 - e_max**2)
    j_eps = gain * math.log((1.0 + e_max) / (1.0 - e_max))
    for r, coupling in analysis.observers.items():
        lam_max = float(np.max(np.linalg.eigvalsh(np.array(coupling.matrix))))
        for i in coupling.estimators:
            f = funnels[(i, r)]
            need = max(f.shrink_rate(), 0.0)
            if need <= 0:
                continue
            ratio = lam_max * j_eps / f.rho0 / need
            if ratio < speed_ratio:
                speed_ratio, speed_pair = ratio, (i, r)
    if speed_pair is None:
        return None
    i, r = speed_pair
    return AssumptionCheck(
        9, "observer can follow its funnel at t = 0 (numerical feasibility)", speed_ratio > 1.0,
        f"estimator {i} of agent {r}: correction speed lambda_max(M) J eps / rho0 at |e| = 0.99 is "
        f"{speed_ratio:.3g} x the funnel's shrink rate -rho'(0) (rho0 = {funnels[speed_pair].rho0:.4g})",
        margin=speed_ratio - 1.0, time=0.0)


def _observer_initialisation_check(worst_ratio: float, worst_pair: tuple[str, str] | None) -> AssumptionCheck:
    """The second half of Assumption 9, |xi(0)| < rho(0), at the estimator with the worst ratio."""
    assert worst_pair is not None, "every funnel has a ratio xi(0) / rho(0) >= 0, so one is the worst"
    i, r = worst_pair
    return AssumptionCheck(
        9, "observer initialisation |xi(0)| < rho(0)", worst_ratio < 1.0,
        f"worst max_c |xi_{r}^{i}(0)| / rho_{r}^{i}(0) = {worst_ratio:.4g} (estimator {i} of agent {r})",
        margin=1.0 - worst_ratio, time=0.0)


def _error_bound(r: str, n_r: int, lambda_min: float, starts: list, o) -> ErrorBound:
    """delta_r from the observer funnels' rho0 and floor; a :class:`NumericOverflowError` naming the observer
    options when its coefficients leave double precision (``floor: 1e155`` squares to inf)."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            a = np.array(starts) - o.floor
            coeffs = (float(np.sum(a * a)), float(2.0 * o.floor * np.sum(a)), float(len(starts) * o.floor**2))
    except OverflowError:  # floor**2 of a Python float raises instead of giving inf
        coeffs = (math.inf,) * 3
    if not all(math.isfinite(c) for c in coeffs):
        raise NumericOverflowError(f"design: observer of agent {r}: the error bound delta_{r} overflows double "
                                   f"precision (floor = {o.floor:g}, largest rho0 = {max(starts):g}): choose a "
                                   "smaller observer floor / rho0")
    return ErrorBound(estimated=r, scale=math.sqrt(n_r) / lambda_min, quadratic=coeffs[0], linear=coeffs[1],
                      constant=coeffs[2], decay=o.decay)
