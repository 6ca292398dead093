"""The psi^Bound augmentation of the Remark after Assumption 7, applied where Assumption 7 (iii) fails.

The Remark: each phi_i can be augmented with psi^Bound_i := (||x_bar_phi_i|| < C_i), C_i chosen large enough to keep
the task feasible; then (iii) holds. Only the states agent i knows (x_bar: its own and its communicating task
neighbours', which its controller terms move) can be bounded so: stlgen adds to a task that is not well-posed even
with the tasks it depends on (:func:`stlgen.design.checks.well_posedness.well_posed_status` is "unbounded"), for
every known agent a that moves along the unbounded direction, the conjunct

    psi^Bound_i,a := ||x_a - x_a(0)||^2 <= C_i^2     (a squared ball around the start: concave, C^1, rho^t = 0)

(each ball bounds one block of x_bar, together they bound it), with C_i derived from the problem, so that the
target set stays inside the balls with room:

- A = min(need + 2 max(1, need), (need + s) / 2), need = max(0, rho(0)), rho(0) the exact min of the task's
  conjuncts at t = 0 as agent i knows the states (its estimates for the agents it does not hear), s the smallest
  closed-form sup of the conjuncts (a ball's bound, +inf for a half-space): the level the target set is taken at,
  twice the raise above the start that the design aims at for an unbounded task
  (:func:`stlgen.design.task.choose_rho_max`), kept below what the conjuncts can reach;
- d = the distance from the starts of the agents agent i knows (itself, its communicating task neighbours) to
  {every conjunct >= A}, in their stacked states, the estimated agents at agent i's view of t = 0 (a convex
  program for the concave forms; IPOPT, its status read, the solution checked);
- C_i^2 = (d + 1)^2 + A.

At the nearest point p of that set every ball is >= (d + 1)^2 + A - d^2 > A (each block of p is within d of its
start) and every conjunct is >= A, so the augmented task still reaches A: feasibility is kept; at the start every
ball is C_i^2 > A > rho(0), so the start's robustness is the original one. A task whose unbounded direction also
moves agents i estimates is left as it is: its psi^Bound cannot bound them, and the Remark rests (iii) on their own
tasks and the observer (Theorem 1, Step B); the line says so (not checked). The design
states psi^Bound in its output, the laws, the generated code and the reference carry it as an ordinary conjunct, and
the independent design check (:mod:`stlgen.reference.design_check`) derives C_i again by its own route. A satisfied
augmented task satisfies the original (a conjunction). ``design.psi_bound: none`` turns it off: then (iii) fails
(exit 3).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from stlgen.analysis.graphs import Analysis
from stlgen.design.checks.well_posedness import estimated_movers, well_posed_status
from stlgen.design.optimum import literal_optimum
from stlgen.design.task import initial_values, literal_robustness
from stlgen.problem.problem import Problem, Task
from stlgen.stl.robustness import literal_expression
from stlgen.stl.syntax import Conjunction, ball

_IPOPT: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500,
          "error_on_fail": False}


@dataclass(frozen=True)
class PsiBound:
    """The conjuncts added to one agent's task: ||x_a - x_a(0)||^2 <= radius^2 for each bounded agent a, and the
    numbers they came from."""

    agent: str
    bounded: tuple[str, ...]
    centers: tuple[tuple[float, ...], ...]
    radius: float
    level: float       # A
    distance: float    # d
    original: str      # the task as written

    def describe(self) -> str:
        balls = " & ".join(f"||x_{a} - x_{a}(0)||^2 <= C^2" for a in self.bounded)
        return (f"psi^Bound := {balls}, C = {self.radius:.6g} (C^2 = (d + 1)^2 + A: d = {self.distance:.4g} from the "
                f"start to the target set at A = {self.level:.4g}; Remark after Assumption 7)")


def target_level(rho0: float, sup: float) -> float:
    """A = min(need + 2 max(1, need), (need + s) / 2), need = max(0, rho(0)), s the smallest closed-form sup of the
    conjuncts (a ball's bound; +inf for half-spaces): the target set is taken below what the conjuncts can reach."""
    need = max(0.0, rho0)
    return min(need + 2.0 * max(1.0, need), 0.5 * (need + sup))


def distance_to_target(problem: Problem, free, literals, view, level: float) -> float | None:
    """d: the distance from the ``free`` agents' starts to {every conjunct >= level}, the others at ``view``; None
    when IPOPT finds no such point."""
    xs = {a: ca.SX.sym(f"x_{k}", problem.agent(a).n) for k, a in enumerate(free)}
    states = {a: xs.get(a, ca.SX(ca.DM(view[a]))) for a in view}
    x = ca.vertcat(*[xs[a] for a in free])
    g = ca.vertcat(*[literal_expression(lit, states) for lit in literals])
    x0 = np.concatenate([np.array(problem.agent(a).initial_state, dtype=float) for a in free])
    solver = ca.nlpsol("psi_bound", "ipopt", {"x": x, "f": ca.sumsqr(x - x0), "g": g}, _IPOPT)
    sol = solver(x0=x0, lbg=level, ubg=np.inf)
    point = np.array(sol["x"]).ravel()
    values = np.array(ca.Function("g", [x], [g])(point)).ravel()
    if not solver.stats().get("success") or np.min(values) < level - 1e-6 * max(1.0, abs(level)):
        return None
    return float(np.linalg.norm(point - x0))


def derive_bound(problem: Problem, analysis: Analysis, task: Task, bounded) -> PsiBound | str:
    """C_i of ``task`` for the ``bounded`` agents by the rules of the module docstring, or why it cannot be
    derived."""
    owner, literals = task.agent, task.formula.body.literals
    view = initial_values(problem, owner, task.formula, set(analysis.estimated_in_task[owner]))
    rho0 = min(literal_robustness(lit, view) for lit in literals)
    sups = [literal_optimum(lit) for lit in literals]
    level = target_level(rho0, min((s for s in sups if math.isfinite(s)), default=math.inf))
    if not level > max(0.0, rho0):
        return (f"the start already has rho(0) = {rho0:.4g} at the conjuncts' sup: no target level above it for "
                "psi^Bound")
    known = [a for a in view if a == owner or a not in set(analysis.estimated_in_task[owner])]
    d = distance_to_target(problem, known, literals, view, level)
    if d is None:
        return f"no point with every conjunct >= A = {level:.4g} was found from the start (IPOPT)"
    centers = tuple(tuple(float(v) for v in problem.agent(a).initial_state) for a in bounded)
    return PsiBound(owner, tuple(bounded), centers, math.sqrt((d + 1.0) ** 2 + level), level, d,
                    task.text or task.formula.text)


def _bounded_agents(analysis: Analysis, owner: str, moving) -> tuple[str, ...]:
    """The moving agents whose states the owner knows (itself and its communicating task neighbours)."""
    estimated = set(analysis.estimated_in_task[owner])
    return tuple(a for a in moving if a == owner or a not in estimated)


def augment(problem: Problem, analysis: Analysis) -> tuple[Problem, dict[str, PsiBound], dict[str, str]]:
    """The problem with psi^Bound added to every task that is not well-posed (Assumption 7 (iii)) where a known
    agent moves along the unbounded direction, the bounds, and why a bound could not be added where it could not;
    the problem itself when none is needed or ``design.psi_bound`` is ``none``."""
    if problem.design.psi_bound != "auto":
        return problem, {}, {}
    added: dict[str, PsiBound] = {}
    refused: dict[str, str] = {}
    tasks = []
    for task in problem.tasks:
        literals = task.formula.body.literals
        status, moving, _others = well_posed_status(problem, task.agent, literals)
        if status != "unbounded":
            tasks.append(task)
            continue
        if estimated_movers(problem, task.agent, moving):  # the Remark: (iii) then rests on their own motion
            tasks.append(task)
            continue
        b = derive_bound(problem, analysis, task, _bounded_agents(analysis, task.agent, moving))
        if isinstance(b, str):
            refused[task.agent] = b
            tasks.append(task)
            continue
        added[task.agent] = b
        balls = tuple(ball(a, c, b.radius ** 2, squared=True) for a, c in zip(b.bounded, b.centers, strict=True))
        body = Conjunction((*literals, *balls), top=task.formula.body.top)
        text = " & ".join(lit.text for lit in balls)
        tasks.append(Task(task.agent, dataclasses.replace(task.formula, body=body),
                          f"{b.original} & {text} (psi^Bound)"))
    if not added:
        return problem, {}, refused
    return dataclasses.replace(problem, tasks=tuple(tasks)), added, refused
