"""Design stage (Sections 2.5, 3 and 4 of the paper): observer funnels and error bounds, robustness tightening,
control-funnel tuning, and the report of every assumption the theorem needs, with the paper's numbering (1-9).

``design(problem, analysis) -> Design``. The work is split along the paper's concepts:
:mod:`stlgen.design.checks.existence` (Assumption 1), :mod:`stlgen.design.observer` (rho_r^i, delta_r; Assumption 9,
second half),
:mod:`stlgen.design.tightening` (rho^t, Assumption 5), :mod:`stlgen.design.optimum` (rho^opt),
:mod:`stlgen.design.checks.reach` (Assumption 7
(i): what an agent can reach with its own state), :mod:`stlgen.design.task` / :mod:`stlgen.design.funnel_tuning` (t*,
rho^max, r, eta, gamma) and :mod:`stlgen.design.checks.task_checks` (Assumptions 5-9 per task).

A failed assumption raises :class:`~stlgen.errors.AssumptionError` for its root cause first
(:mod:`stlgen.design.root_cause`): the dynamics (1), the
graphs (2-4), the predicates (7), the tightening (5), feasibility in the window (8), the initialisation (9); only
then the derived positivity of Gamma (6), whose failure is usually a symptom of one of the others.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Mapping

import networkx as nx
import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.analysis.graphs import Analysis, require_assumptions
from stlgen.design.checks.cluster_feasibility import check_cluster
from stlgen.design.checks.existence import RegionIndex, check_existence
from stlgen.design.checks.general_predicates import check_concavity, check_stationary, has_general
from stlgen.design.checks.reach import task_reach
from stlgen.design.checks.remark import RemarkCheck, check_controllers
from stlgen.design.funnel_region import funnel_regions
from stlgen.design.funnels import (
    ControlFunnel,
    ErrorBound,
    ObserverFunnel,
    Tightening,
    exponential,
    time_derivative,
    time_function,
)
from stlgen.design.observer import observer_design
from stlgen.design.psi_bound import PsiBound, augment
from stlgen.design.root_cause import raise_root_cause
from stlgen.design.task import AgentTaskDesign, ConjunctDesign, initial_values, task_design
from stlgen.design.tightening import tightening_for
from stlgen.errors import AssumptionError, SpecError
from stlgen.problem.options import TaskDesign
from stlgen.problem.problem import Problem
from stlgen.stl.syntax import literal_agents

__all__ = ["AgentTaskDesign", "ConjunctDesign", "ControlFunnel", "Design", "ErrorBound", "ObserverFunnel",
           "Tightening", "design", "exponential", "time_derivative", "time_function", "tightening_for"]

@dataclass(frozen=True, eq=False)
class Design:
    problem: Problem
    analysis: Analysis
    gain: str
    smoothness: float
    observer_funnels: Mapping[tuple[str, str], ObserverFunnel]
    error_bounds: Mapping[str, ErrorBound]
    tasks: Mapping[str, AgentTaskDesign]
    assumptions: tuple[AssumptionCheck, ...]
    # the remark after the proof of Theorem 1: its hypothesis, checked once here, for agents with controller "remark"
    controllers: Mapping[str, RemarkCheck]
    #: the Remark after Assumption 7's psi^Bound added per agent (:mod:`stlgen.design.psi_bound`); ``problem``
    #: carries it
    psi_bounds: Mapping[str, PsiBound] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(a.holds is not False for a in self.assumptions)

    def as_dict(self) -> dict:
        return {
            "smoothness": self.smoothness,
            "observer_gain": self.gain,
            "observers": [
                {
                    "estimator": f.estimator, "estimated": f.estimated, "rho0": f.rho0, "rho_inf": f.rho_inf,
                    "decay": f.decay, "initial_consensus_error": f.initial_consensus_error,
                }
                for f in self.observer_funnels.values()
            ],
            "error_bounds": {
                r: {"delta0": float(b.value(0.0)), "delta_inf": float(b.value(1e9)),
                    "scale": b.scale, "decay": b.decay, "custom_funnel": b.funnel is not None}
                for r, b in self.error_bounds.items()
            },
            "tasks": {
                a: {
                    "formula": td.formula_text,
                    "rho_max": td.rho_max, "rho_opt": td.rho_opt, "t_star": td.t_star, "window": list(td.window),
                    "margin": td.margin, "initial_robustness": td.initial_robustness,
                    "conjuncts": [
                        {
                            "predicate": c.text, "estimated": c.estimated, "estimated_agents": list(c.estimated_agents),
                            "tightening": c.tightening.kind, "gamma0": c.funnel.gamma0,
                            "gamma_inf": c.funnel.gamma_inf, "decay": c.funnel.decay, "rho_opt": c.rho_opt,
                            "initial_robustness": c.initial_robustness, "worst_delta": c.worst_delta,
                            "worst_tightening": c.worst_tightening,
                        }
                        for c in td.conjuncts
                    ],
                }
                for a, td in self.tasks.items()
            },
            "psi_bounds": {a: dataclasses.asdict(b) for a, b in self.psi_bounds.items()},
            "assumptions": [a.as_dict() for a in self.assumptions],
        }



def leaves_first(problem: Problem, analysis: Analysis) -> list:
    """The tasks in the order of Step A / Step B of the theorem's proof: leaf clusters of G' first."""
    rank = {c: k for k, c in enumerate(reversed(list(nx.topological_sort(analysis.cluster_graph))))}
    return sorted(problem.tasks, key=lambda t: (rank[analysis.cluster_of[t.agent]], problem.agent_index[t.agent]))


def design(problem: Problem, analysis: Analysis, *, strict: bool = True) -> Design:
    """Design observer funnels, error bounds, tightenings and control funnels; check Assumptions 1 and 5-9
    (2-4 come from the analysis).

    With ``strict`` (default) a failed assumption raises :class:`AssumptionError` for its root cause, naming the
    assumption, the agent or conjunct, the number that failed and a hint; otherwise it is only recorded.
    """
    require_assumptions(analysis)
    controllers = check_controllers(problem)  # raises RemarkHypothesisError naming the agent
    # the Remark after Assumption 7's psi^Bound, before anything is designed
    problem, psi_bounds, unbounded = augment(problem, analysis)
    funnels, bounds, obs_checks = observer_design(problem, analysis)
    checks: list[AssumptionCheck] = list(obs_checks)
    if strict:  # a user-given observer funnel that is no prescribed performance function is the root cause
        for c in obs_checks:
            if c.holds is False and "prescribed performance function" in c.title:
                raise AssumptionError(c.number, f"{c.title}: {c.detail}",
                                      hint="give a funnel that stays positive and smooth over the horizon")
    grid = np.linspace(0.0, max(problem.simulation.t_end, 1e-9), 4001)
    tasks: dict[str, AgentTaskDesign] = {}
    lines: dict[str, list[AssumptionCheck]] = {}
    budget, index = _SampleBudget(REACH_SAMPLED_TASKS), RegionIndex(problem)
    for t in leaves_first(problem, analysis):  # downstream clusters are final when an upstream task needs them
        tasks[t.agent], lines[t.agent] = _task_within_reach(problem, analysis, t, bounds, grid, tasks, budget, index)
    ordered = {t.agent: tasks[t.agent] for t in problem.tasks}
    require_horizon(ordered, problem.simulation.t_end, "simulation.t_end")
    regions = funnel_regions(problem, tasks, bounds, grid)
    checks = list(check_existence(problem, regions)) + checks
    for t in problem.tasks:
        if has_general(t.formula.body.literals):
            lines[t.agent] = _general_lines(problem, analysis, t, tasks[t.agent], bounds, grid, regions,
                                            lines[t.agent])
    checks += [c for t in problem.tasks for c in lines[t.agent]]
    sound = {a for a, ls in lines.items() if all(c.holds is not False for c in ls)}  # the joint check is derived:
    joint = (check_cluster(problem, tuple(members), tasks, bounds, problem.simulation.t_end)  # only on sound tasks
             for members in analysis.clusters if all(a in sound for a in members if a in tasks))
    checks += [c for c in joint if c is not None]
    checks += [AssumptionCheck(7, f"task of agent {a}: (iii) psi^Bound added (not well-posed as written)", True,
                               f"{b.describe()}; the task designed is {problem.required_task(a).text}")
               for a, b in psi_bounds.items()]
    checks += [AssumptionCheck(7, f"task of agent {a}: (iii) psi^Bound not added", False, why)
               for a, why in unbounded.items()]
    result = Design(
        problem=problem, analysis=analysis, gain=problem.design.observer.gain,
        smoothness=_common_smoothness(ordered), observer_funnels=funnels, error_bounds=bounds, tasks=ordered,
        assumptions=tuple(analysis.assumptions) + tuple(sorted(checks, key=lambda c: c.number)),
        controllers=controllers, psi_bounds=psi_bounds)
    if strict:
        raise_root_cause(result.assumptions)
    return result


def require_horizon(tasks: Mapping[str, AgentTaskDesign], t_end: float, label: str) -> None:
    """A SpecError naming the first task whose enforced window T_wdw ends after ``t_end``: the run could not
    decide it, and no step size would change that."""
    for a, td in tasks.items():
        if td.window[1] > t_end * (1 + 1e-12) + 1e-12:
            raise SpecError(f"task of agent {a}: {td.formula_text}: the design enforces it on T_wdw = "
                            f"[{td.window[0]:g}, {td.window[1]:g}] (t* = {td.t_star:g}), which ends after {label} = "
                            f"{t_end:g}: simulate to at least {td.window[1]:g} (or, for F and F G tasks, give an "
                            "earlier t_star)")


class _SampleBudget:
    """How many tasks may still run the sampled reach search (IPOPT over extreme points, ~20 solves per task); the
    closed-form lower bound of :func:`stlgen.design.checks.reach.reach_lower_bound` is always tried first and costs one
    solve."""

    def __init__(self, count: int):
        self.count = count

    def take(self) -> bool:
        self.count -= 1
        return self.count >= 0


#: tasks per design for which the sampled reach search runs when the closed-form lower bound does not decide
REACH_SAMPLED_TASKS = 8


def _task_within_reach(problem: Problem, analysis: Analysis, task, bounds, grid, designs, budget: _SampleBudget,
                       regions: RegionIndex):
    """Design ``task``; then Assumption 7 (i)'s gradient clause (:mod:`stlgen.design.checks.reach`): if the agent
    cannot reach
    rho^max while the agents of other clusters follow their tasks, design again with rho^max below the reach."""
    explicit = problem.design.tasks.get(task.agent, TaskDesign())
    td, lines = task_design(problem, analysis, task, bounds, grid, explicit)
    window = grid[(grid >= td.window[0]) & (grid <= td.window[1])]
    found = task_reach(problem, analysis, task, td, designs, bounds, window if window.size else grid[-1:],
                       sample=budget.take, regions=regions)
    tag = f"task of agent {task.agent}"
    if found is None:
        return td, lines + [AssumptionCheck(7, f"{tag}: (i) d rho / d x_{task.agent} = 0 only at the maximum", True,
                                            "exact: every agent of the task is in its cluster (they receive its "
                                            "terms); with concavity the clause follows")]
    if not np.isfinite(found.value):
        return td, lines + [AssumptionCheck(7, f"{tag}: (i) d rho / d x_{task.agent} = 0 only at the maximum", None,
                                            f"could not be checked: {found.detail}")]
    tightened = max(c.worst_tightening for c in td.conjuncts) + math.log(len(td.conjuncts)) / td.smoothness
    slack = math.log(len(td.conjuncts)) / td.smoothness
    floor = max(0.0, td.initial_robustness)
    if td.rho_max >= found.value and found.value <= floor:  # no rho^max in (max(0, rho(0)), reach): refuse as is
        return td, lines + [AssumptionCheck(
            7, f"{tag}: (i) d rho / d x_{task.agent} = 0 only at the maximum (what agent {task.agent} can reach)",
            False, f"reach = {found.value:.4g} <= max(0, rho(0)) = {floor:.4g}: no rho_max fits in (max(0, rho(0)), "
            f"reach); {found.detail}", margin=float(found.value - floor),
            hint=f"agents {', '.join(found.held)} of other clusters can sit where agent {task.agent} cannot raise its "
            "robustness above its start: relax the conjuncts that couple them, or give them tasks that keep them "
            "closer")]
    if td.rho_max >= found.value and explicit.rho_max is None:
        td, lines = task_design(problem, analysis, task, bounds, grid, explicit, reach_cap=found.value)
    ok = td.rho_max < found.value
    if not ok and found.value > slack and tightened >= found.value:  # reachable, but the tightening eats it (A8)
        return td, lines + [AssumptionCheck(
            8, f"{tag}: rho_max - max over T_wdw of rho^t > 0 below what agent {task.agent} can reach", False,
            f"rho_max must exceed max rho^t + ln(p)/eta = {tightened:.4g} in the window, but agent {task.agent} can "
            f"reach only {found.value:.4g}; {found.detail}", margin=float(found.value - tightened))]
    check = AssumptionCheck(
        7, f"{tag}: (i) d rho / d x_{task.agent} = 0 only at the maximum (what agent {task.agent} can reach)", ok,
        f"reach = {found.value:.4g} {'>' if ok else '<='} rho_max = {td.rho_max:.4g}; {found.detail}",
        margin=float(found.value - td.rho_max),
        hint=None if ok else f"agents {', '.join(found.held)} of other clusters can sit where agent {task.agent} "
        "cannot raise its robustness to rho_max: relax the conjuncts that couple them, or give them tasks that keep "
        "them closer")
    return td, lines + [check]


def _general_lines(problem, analysis, task, td, bounds, grid, regions, lines) -> list[AssumptionCheck]:
    """Assumption 7 (i) of a task with general predicates, numerically
    (:mod:`stlgen.design.checks.general_predicates`): the concavity line replaces the one that could only assume it,
    the gradient clause is added."""
    literals = task.formula.body.literals
    view = initial_values(problem, task.agent, task.formula, set(analysis.estimated_in_task[task.agent]))
    start = np.concatenate([view[a] for a in literal_agents(literals)])
    floor = float(np.min(td.rho_max - td.tightened_funnel(grid, bounds)))
    kept = [c for c in lines if not c.title.endswith("(i) robustness concave")]
    return kept + [check_concavity(problem, td, literals, regions, start),
                   check_stationary(problem, td, literals, regions, view, floor)]


def _common_smoothness(tasks: Mapping[str, AgentTaskDesign]) -> float:
    """eta of the report's headline: the tasks' common eta, or the largest when they differ (each task has its own)."""
    etas = {td.smoothness for td in tasks.values()}
    return max(etas) if etas else 2.0
