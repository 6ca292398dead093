"""Design of one agent's task (Sections 3 and 4 of the paper): window and t*, rho^max, margin r, smoothness eta and
the control funnels gamma_j of every conjunct, with the tuning rules of Lindemann & Dimarogonas cited by the paper
(docs/design-rules.md):

- t* = a for G[a,b] (T_wdw = [a,b]); t* in [a,b] for F[a,b] (default b, T_wdw = {t*}); F[a,b]G[c,d] is enforced
  as G[t*+c, t*+d] with t* in [a,b] (default b);
- 0 < rho^max < rho^opt (Assumption 7 (i), text before Assumption 8), above the initial robustness and the
  tightening in the window (Assumption 8), and below what the agent can reach (:mod:`stlgen.design.checks.reach`);
- rho^max - gamma_j(t) >= r on T_wdw for every conjunct; then rho_hat > rho^max - Gamma_psi implies
  rho_hat_j - rho^t_j > r > 0 and, by Assumption 5, rho_j > 0;
- Gamma_j = gamma_j - rho^t_j > ln(p)/eta at all times, so Gamma_psi > 0 (Assumption 6);
- -Gamma_psi(0) < rho_hat(0) - rho^max < 0 (Assumption 9).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlgen.analysis.graphs import Analysis
from stlgen.design.checks.initial_stiffness import initial_stiffness
from stlgen.design.checks.task_checks import task_checks
from stlgen.design.funnel_tuning import FunnelTargets, conjunct_funnel
from stlgen.design.funnels import ControlFunnel, ErrorBound, Tightening
from stlgen.design.optimum import literal_optimum, robustness_optimum
from stlgen.design.tightening import tightening_for
from stlgen.errors import AssumptionError, SpecError
from stlgen.problem.options import TaskDesign
from stlgen.problem.problem import Problem
from stlgen.stl.semantics import literal_values, smooth_min
from stlgen.stl.syntax import Always, Eventually, EventuallyAlways, literal_agents

#: the smooth-min slack ln(p)/eta may take at most this share of rho^max when eta is derived
SMOOTHNESS_SHARE = 0.1
#: eta is derived within these limits (a sharper min makes the closed loop stiffer)
SMOOTHNESS_RANGE = (2.0, 50.0)


def task_window(formula, explicit: TaskDesign, tag: str) -> tuple[float, tuple[float, float]]:
    """(t*, T_wdw) of a task, by the rules above; an explicit t* outside its interval is a SpecError."""
    if isinstance(formula, Always):
        t_star = formula.a if explicit.t_star is None else explicit.t_star
        if not 0 <= t_star <= formula.a:
            raise SpecError(f"{tag}: t_star {t_star:g} is outside [0, {formula.a:g}] for "
                            f"G[{formula.a:g},{formula.b:g}]")
        return t_star, (formula.a, formula.b)
    if isinstance(formula, Eventually):
        t_star = formula.b if explicit.t_star is None else explicit.t_star
        if not formula.a <= t_star <= formula.b:
            raise SpecError(f"{tag}: t_star {t_star:g} is outside F[{formula.a:g},{formula.b:g}]")
        return t_star, (t_star, t_star)
    assert isinstance(formula, EventuallyAlways)
    t1 = formula.b if explicit.t_star is None else explicit.t_star
    if not formula.a <= t1 <= formula.b:
        raise SpecError(f"{tag}: t_star {t1:g} is outside F[{formula.a:g},{formula.b:g}]")
    return t1 + formula.c, (t1 + formula.c, t1 + formula.d)


@dataclass(frozen=True, eq=False)
class TighteningProfile:
    """rho^t_j of every conjunct (rows) on the horizon grid, on the window grid, at t = 0 and at t -> inf."""

    tightenings: tuple[Tightening, ...]
    grid: np.ndarray
    on_grid: np.ndarray
    window_grid: np.ndarray
    on_window: np.ndarray
    at_zero: np.ndarray
    at_inf: np.ndarray

    @property
    def worst_in_window(self) -> np.ndarray:
        return self.on_window.max(axis=1)


def tightening_profile(tightenings, bounds, grid: np.ndarray, wdw: tuple[float, float]) -> TighteningProfile:
    in_wdw = (grid >= wdw[0] - 1e-12) & (grid <= wdw[1] + 1e-12)
    wdw_grid = grid[in_wdw] if np.any(in_wdw) else np.array([wdw[0]])
    if wdw[1] > grid[-1]:
        wdw_grid = np.concatenate([wdw_grid, np.linspace(max(wdw[0], grid[-1]), wdw[1], 200)])
    on_grid = np.array([tg.value(grid, bounds) for tg in tightenings])
    return TighteningProfile(
        tightenings=tuple(tightenings), grid=grid, on_grid=on_grid, window_grid=wdw_grid,
        on_window=np.array([tg.value(wdw_grid, bounds) for tg in tightenings]), at_zero=on_grid[:, 0],
        at_inf=np.array([tg.value(np.array([1e6]), bounds)[0] for tg in tightenings]))


def initial_values(problem: Problem, owner: str, formula, estimated: set[str]) -> dict[str, np.ndarray]:
    """The states as agent ``owner`` knows them at t = 0: true states of communicating agents, its estimates."""
    return {a: np.array(problem.initial_estimate(owner, a) if a in estimated else problem.agent(a).initial_state,
                        dtype=float) for a in formula.body.agents}


def literal_robustness(literal, values) -> float:
    """rho of one literal at one point (exact semantics; the controller's guarded norm differs by <= 1e-9)."""
    return float(literal_values(literal, {a: np.asarray(values[a], dtype=float).reshape(1, -1)
                                          for a in literal.agents})[0])


def smoothness_for(problem: Problem, literals, upper: float, rho0: float) -> float:
    """eta: the spec's, or derived so that ln(p)/eta <= SMOOTHNESS_SHARE * (the rho^max the fraction aims at)."""
    if problem.design.smoothness is not None:
        return float(problem.design.smoothness)
    p = len(literals)
    if p == 1:
        return SMOOTHNESS_RANGE[0]
    scale = problem.design.rho_max_fraction * (upper if math.isfinite(upper) else max(1.0, abs(rho0)))
    # 0.9: rho^max lands a little below fraction * upper (the smooth sup is below the closed-form bound)
    eta = math.log(p) / (SMOOTHNESS_SHARE * 0.9 * scale) if scale > 0 else SMOOTHNESS_RANGE[1]
    return float(min(max(eta, SMOOTHNESS_RANGE[0]), SMOOTHNESS_RANGE[1]))


def choose_rho_max(problem: Problem, explicit: TaskDesign, tag: str, rho0: float, rho_opt: float, need: float,
                   cap: float) -> float:
    """rho^max in (max(0, rho(0)), min(rho^opt, cap)) above ``need`` (initial robustness, tightening + slack)."""
    top = min(rho_opt, cap)
    if explicit.rho_max is not None:
        rho_max = float(explicit.rho_max)
        if not (max(0.0, rho0) < rho_max < rho_opt):
            raise AssumptionError(
                7, f"{tag}: explicit rho_max {rho_max:g} is not in (max(0, rho(0)) = {max(0.0, rho0):.4g}, "
                   f"rho_opt = {rho_opt:.4g})", hint="choose rho_max inside that interval")
        return rho_max
    if not math.isfinite(top):
        return need + max(1.0, abs(need))
    rho_max = problem.design.rho_max_fraction * top
    if rho_max <= need:  # raise rho^max toward the top (rho^max > rho(0) can fail, docs/design-rules.md)
        rho_max = need + 0.5 * (top - need) if need < top else top
    return float(rho_max)


@dataclass(frozen=True)
class ConjunctDesign:
    index: int
    text: str
    estimated: bool
    estimated_agents: tuple[str, ...]
    tightening: Tightening
    funnel: ControlFunnel
    rho_opt: float
    initial_robustness: float
    worst_delta: float        # max over T_wdw of sum_r weight_r delta_r (0 if not estimated)
    worst_tightening: float   # max over T_wdw of rho^t


@dataclass(frozen=True)
class AgentTaskDesign:
    """Everything the controller of one agent needs: rho^max, the conjuncts' gamma and rho^t (Section 3)."""

    agent: str
    formula_text: str
    smoothness: float
    rho_max: float
    rho_opt: float
    t_star: float
    window: tuple[float, float]
    margin: float
    initial_robustness: float  # smooth, with estimates
    conjuncts: tuple[ConjunctDesign, ...]
    rho_opt_method: str = ""
    # what the agent can reach with its own state (Assumption 7 (i), stlgen.design.checks.reach)
    reach: float = math.inf

    def tightened_funnels(self, t, bounds):
        """Gamma_j(t) = gamma_j(t) - rho^t_j(t) per conjunct (rows) (eq. (inequality on robustness ...))."""
        return np.array([c.funnel.value(t) - c.tightening.value(t, bounds) for c in self.conjuncts])

    def tightened_funnel(self, t, bounds):
        """Gamma_psi(t) = smooth min_j Gamma_j(t) (Section 3, after eq. (always operator properties))."""
        return smooth_min(self.tightened_funnels(t, bounds), self.smoothness)


def task_design(problem: Problem, analysis: Analysis, task, bounds: dict[str, ErrorBound], grid: np.ndarray,
                explicit: TaskDesign, reach_cap: float = math.inf):
    """The design of ``task`` and its report lines; ``reach_cap`` bounds rho^max from above (Assumption 7 (i))."""

    owner, formula = task.agent, task.formula
    literals = formula.body.literals
    p = len(literals)
    estimated = set(analysis.estimated_in_task[owner])
    tag = f"task of agent {owner}"
    values = initial_values(problem, owner, formula, estimated)
    rho0_j = np.array([literal_robustness(lit, values) for lit in literals])
    per_opt = np.array([literal_optimum(lit) for lit in literals])
    finite = per_opt[np.isfinite(per_opt)]
    eta = smoothness_for(problem, literals, float(finite.min()) if finite.size else math.inf, float(rho0_j.min()))
    slack = math.log(p) / eta
    rho0 = float(smooth_min(rho0_j, eta))
    t_star, wdw = task_window(formula, explicit, tag)
    prof = tightening_profile([tightening_for(lit, owner, estimated, problem) for lit in literals], bounds, grid, wdw)
    worst_rt = prof.worst_in_window
    start = np.concatenate([values[a] for a in literal_agents(literals)])
    optimum = robustness_optimum(problem, literals, eta, start, tag)
    rho_opt = optimum.value
    need = max(0.0, rho0, float(worst_rt.max()) + slack)
    rho_max = choose_rho_max(problem, explicit, tag, rho0, rho_opt, need, reach_cap)
    room = rho_max - np.maximum(worst_rt, prof.at_inf) - slack
    if t_star <= 0:  # the task must hold from t = 0: the start itself leaves the room
        room = np.minimum(room, rho0 - prof.at_zero - slack)
    if explicit.margin is not None:
        margin = float(explicit.margin)
        if not 0 < margin < rho_max:
            raise AssumptionError(8, f"{tag}: explicit margin {margin:g} is not in (0, rho_max = {rho_max:.4g})")
    else:
        margin = problem.design.margin_fraction * float(room.min()) if room.min() > 0 else 0.0
    if explicit.conjuncts and len(explicit.conjuncts) != p:
        raise SpecError(f"{tag}: design gives funnels for {len(explicit.conjuncts)} conjuncts, the task has {p}")
    target = FunnelTargets(rho_max, margin, t_star, slack, (rho_max - rho0) * (1.0 + problem.design.initial_slack)
                           + slack, tag)
    conj, checks = [], []
    for j, lit in enumerate(literals):
        tg = prof.tightenings[j]
        given = explicit.conjuncts[j] if explicit.conjuncts else None
        funnel, lines = conjunct_funnel(target, j, lit.text, given, prof.on_grid[j], float(prof.at_zero[j]),
                                        float(prof.at_inf[j]), grid)
        checks += lines
        delta = sum(w * bounds[a].value(prof.window_grid) for a, w in tg.weights) if tg.weights else np.zeros(1)
        conj.append(ConjunctDesign(
            index=j, text=lit.text, estimated=tg.kind != "none", estimated_agents=tuple(a for a, _ in tg.weights),
            tightening=tg, funnel=funnel, rho_opt=float(per_opt[j]) if not math.isnan(per_opt[j]) else rho_opt,
            initial_robustness=float(rho0_j[j]), worst_delta=float(max(np.max(delta), 0.0)),
            worst_tightening=float(worst_rt[j])))
    td = AgentTaskDesign(
        agent=owner, formula_text=task.text or formula.text, smoothness=eta, rho_max=float(rho_max),
        rho_opt=float(rho_opt), t_star=float(t_star), window=wdw, margin=float(margin), initial_robustness=rho0,
        conjuncts=tuple(conj), rho_opt_method=optimum.detail, reach=float(reach_cap))
    lines = checks + task_checks(problem, td, literals, prof, bounds, room)
    room_line = initial_stiffness(problem, td, literals, values, float(td.tightened_funnel(np.zeros(1), bounds)[0]))
    return td, lines + ([room_line] if room_line is not None else [])
