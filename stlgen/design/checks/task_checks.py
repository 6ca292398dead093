"""The report lines of one task's design, with the paper's numbering: Assumption 5 (a tightening exists),
6 (Gamma_psi > 0), 7 (i) concavity, 8 (rho^max above the tightening in the window, room for r) and the first half
of 9 (-Gamma_psi(0) < rho_hat(0) - rho^max < 0)."""
from __future__ import annotations

import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.design.checks.initial_stiffness import initial_error
from stlgen.design.checks.well_posedness import check_well_posed
from stlgen.problem.problem import Problem
from stlgen.stl.forms import Ball, Linear, Relative
from stlgen.stl.robustness import form_of
from stlgen.stl.semantics import smooth_min
from stlgen.stl.syntax import Negation


def _gamma_positive(problem: Problem, td, literals, bounds) -> list[AssumptionCheck]:
    """Assumption 6 on the horizon grid and, separately, asymptotically (t -> inf), each with its worst point."""
    tag = f"task of agent {td.agent}"
    horizon = problem.simulation.t_end
    grid = np.linspace(0.0, max(horizon, 1e-9), 4001)
    lines = []
    for label, times in ((f"on [0, {horizon:g}]", grid),
                         ("asymptotically (t = 10 T + 10 and t = 1e6, beyond the horizon)",
                          np.array([10.0 * horizon + 10.0, 1e6]))):
        gam = td.tightened_funnels(times, bounds)
        gpsi = smooth_min(gam, td.smoothness)
        worst = int(np.argmin(gpsi))
        j = int(np.argmin(gam[:, worst]))
        which = f" (narrowest: conjunct {j + 1}, {literals[j].text!r})" if len(literals) > 1 else ""
        lines.append(AssumptionCheck(
            6, f"{tag}: Gamma_psi(t) = smooth min_j (gamma_j - rho^t_j) > 0 {label}", bool(np.all(gpsi > 0)),
            f"min Gamma_psi = {gpsi[worst]:.4g} at t = {times[worst]:.4g}{which}", margin=float(gpsi[worst]),
            time=float(times[worst]) if times is grid else None))
    return lines


def _concavity(td, literals) -> AssumptionCheck:
    kinds: list[str] = []
    concave: bool | None = True  # None: a general predicate, concavity assumed
    for lit in literals:
        form = form_of(lit)
        if isinstance(form, Linear):
            kinds.append("half-space (concave)")
        elif isinstance(form, (Ball, Relative)) and not isinstance(lit, Negation):
            kinds.append("norm ball (concave)")
        elif isinstance(form, (Ball, Relative)):
            kinds.append(f"negated norm ball {lit.text!r} (convex, not concave)")
            concave = False
        else:
            kinds.append(f"general {lit.text!r} (concavity assumed, not checked)")
            concave = None if concave is not False else False
    verdict = {True: "exact: every conjunct is concave, so is their smooth min",
               False: "exact: a conjunct is not concave", None: "assumed for general predicates"}[concave]
    return AssumptionCheck(7, f"task of agent {td.agent}: (i) robustness concave", concave,
                           f"{verdict}: " + "; ".join(kinds))


def task_checks(problem: Problem, td, literals, prof, bounds, room: np.ndarray) -> list[AssumptionCheck]:
    tag = f"task of agent {td.agent}"
    worst_rt = prof.worst_in_window
    checks = [AssumptionCheck(
        8, f"{tag}: rho_max - max over T_wdw of rho^t > 0", bool(np.all(td.rho_max - worst_rt > 0)),
        f"rho_max = {td.rho_max:.4g}, max rho^t over [{td.window[0]:g}, {td.window[1]:g}] = {worst_rt.max():.4g} "
        f"(conjunct {int(np.argmax(worst_rt)) + 1})", margin=float(td.rho_max - worst_rt.max()),
        time=float(prof.window_grid[int(np.argmax(prof.on_window.max(axis=0)))]))]
    for c, lit in zip(td.conjuncts, literals, strict=True):
        j = c.index
        reach = td.rho_max - c.funnel.value(td.t_star)
        if td.margin > 0:
            checks.append(AssumptionCheck(
                8, f"{tag}, conjunct {j + 1}: rho_max - gamma(t*) >= r", bool(reach >= td.margin - 1e-12),
                f"rho_max - gamma(t* = {td.t_star:g}) = {float(reach):.4g}, r = {td.margin:.4g}",
                margin=float(reach - td.margin), time=td.t_star))
        elif room[j] <= 0:
            start = " and rho_hat(0) - rho^t(0) - ln(p)/eta (the task must hold at t* = 0)" if td.t_star <= 0 else ""
            checks.append(AssumptionCheck(
                8, f"{tag}, conjunct {j + 1} ({lit.text!r}): room for a margin r > 0", False,
                f"rho_max - max(rho^t over T_wdw, rho^t(inf)) - ln(p)/eta{start} = {float(room[j]):.4g}, "
                "not > 0", margin=float(room[j]), time=td.t_star))
    checks += _gamma_positive(problem, td, literals, bounds)
    checks.append(_concavity(td, literals))
    checks.append(check_well_posed(problem, td.agent, literals))
    g0 = float(td.tightened_funnel(np.array([0.0]), bounds)[0])
    e0 = initial_error(td, g0)
    at_top = td.initial_robustness >= td.rho_opt - 1e-9 * max(1.0, abs(td.rho_opt))
    checks.append(AssumptionCheck(
        9, f"{tag}: -Gamma_psi(0) < rho(0) - rho_max < 0", bool(-1.0 < e0 < 0.0),
        f"e(0) = (rho(0) - rho_max) / Gamma_psi(0) = ({td.initial_robustness:.4g} - {td.rho_max:.4g}) / "
        f"{g0:.4g} = {e0:.4g}, must lie in (-1, 0)", margin=float(min(e0 + 1.0, -e0)), time=0.0,
        hint="the initial state already maximises the robustness (rho(0) = rho_opt), so no rho_max lies in "
             "(rho(0), rho_opt): move the start or the target" if at_top else None))
    checks.append(AssumptionCheck(
        5, f"{tag}: tightening rho^t exists for every estimated conjunct", True,
        ", ".join(f"conjunct {c.index + 1}: {c.tightening.kind}" for c in td.conjuncts)))
    return checks
