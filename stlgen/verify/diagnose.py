"""A step-size failure or a design failure? The classification of a run that left a funnel.

A fixed-step run can leave a funnel because the step is too large for the stiffness of a narrow funnel (the
exact closed loop of Sections 3-4 stays inside: Theorem 1 holds) or because the design does not hold (the exact
closed loop leaves it too). Re-running at dt/2, and once at dt/4, tells them apart: a run that then holds is a
step-size failure; two runs that fail in the same way (the same agent, the same kind of funnel, at nearly the same
time) are a design failure, provided the finer of them is within the a-priori guard's bound
(:mod:`stlgen.verify.step_size`): above it a run can fail early in the same way at dt and dt/2 without resolving the
dynamics at all. A violation that is not settled so is tried once more at the guard's dt when that is smaller; if
that does not settle it either, it stays undecided.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import casadi as ca
import numpy as np

from stlgen.design.assembly import Design
from stlgen.design.checks.general_predicates import _symbolic
from stlgen.sim.result import SimulationResult
from stlgen.verify.verdict import verify

#: statuses that mean the run stopped because a normalized error left its funnel (or blew up on the way)
CLASSIFIED = ("funnel_violation", "not_finite")


@dataclass(frozen=True)
class RunAt:
    dt: float
    status: str
    holds: bool                # funnels respected, every task satisfied, observer bound held
    violation: dict | None
    reason: str


@dataclass(frozen=True)
class ViolationClass:
    kind: str                  # "step_size" | "design" | "undecided"
    message: str
    runs: tuple[RunAt, ...]
    holds_at: float | None     # the dt at which the closed loop was seen to hold

    def as_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message, "holds_at": self.holds_at,
                "runs": [asdict(r) for r in self.runs]}


def _run_at(design: Design, result: SimulationResult) -> RunAt:
    if not result.ok:
        return RunAt(result.dt, result.status, False, result.violation,
                     (result.violation or {}).get("message", result.status))
    ver = verify(design, result)
    bad = [tv.agent for tv in ver.tasks if not tv.satisfied]
    if bad or not ver.observer_ok:
        why = f"task of agent {bad[0]} not satisfied" if bad else "observer bound exceeded"
        return RunAt(result.dt, result.status, False, None, why)
    return RunAt(result.dt, result.status, True, None, "holds")


def _coupled(design: Design | None, i: str, j: str) -> bool:
    """Whether the task of one of the agents involves the other (their funnels fail together)."""
    if design is None:
        return False
    tasks = [design.problem.task_of(i), design.problem.task_of(j)]
    return bool(tasks[0] and j in tasks[0].formula.body.agents) or bool(tasks[1] and i in tasks[1].formula.body.agents)


#: a failure within this many steps of the coarser run resolves nothing: it never counts as the same failure
RESOLVED_STEPS = 50


def same_way(a: RunAt, b: RunAt, design: Design | None = None) -> bool:
    """Both left a funnel of the same kind, at times within 2 % (or 20 of the coarser steps) and after at least
    :data:`RESOLVED_STEPS` coarse steps: the same agent (and estimated agent), or, given the design, two task
    funnels of agents one of whose tasks involves the other."""
    va, vb = a.violation, b.violation
    if not va or not vb or va.get("kind") != vb.get("kind") or va.get("estimated") != vb.get("estimated"):
        return False
    if min(va["t"], vb["t"]) < RESOLVED_STEPS * max(a.dt, b.dt):
        return False
    if va.get("agent") != vb.get("agent") and not (va["kind"] == "task" and _coupled(design, va["agent"], vb["agent"])):
        return False
    return abs(va["t"] - vb["t"]) <= max(0.02 * max(va["t"], vb["t"]), 20.0 * max(a.dt, b.dt))


def _where(r: RunAt) -> str:
    v = r.violation or {}
    what = f"{v.get('kind')} funnel of agent {v.get('agent')}"
    if v.get("estimated") is not None:
        what += f" (estimate of agent {v['estimated']})"
    return f"{what} at t = {v.get('t', float('nan')):.4g}"


def classify_violation(design: Design, result: SimulationResult, rerun: Callable[[float], SimulationResult], *,
                       guard_dt: float | None = None) -> ViolationClass | None:
    """Classify the failed ``result`` by ``rerun(dt)`` (the same run at another step); None if it did not fail
    by leaving a funnel. ``guard_dt``: the a-priori guard's suggested dt (a run above it never proves a design
    failure)."""
    if result.status not in CLASSIFIED:
        return None
    first = _run_at(design, result)
    left_at = (first.violation or {}).get("t", float("nan"))  # a classified status always names its time
    runs = [first]
    trials = [result.dt / 2, result.dt / 4]
    if guard_dt is not None and guard_dt < result.dt / 4 * (1 - 1e-9):
        trials.append(guard_dt)
    for h in trials:
        prev, now = runs[-1], _run_at(design, rerun(h))
        runs.append(now)
        if now.holds:
            return ViolationClass("step_size", f"step-size failure: funnel left at t = {left_at:.4g} "
                                  f"with dt = {first.dt:g}; holds at dt = {h:g} — use --dt auto or dt <= {h:g}",
                                  tuple(runs), h)
        if now.status == "ok":
            return ViolationClass("design", f"design failure: the funnels hold at dt = {h:g} but {now.reason}",
                                  tuple(runs), None)
        trusted = guard_dt is None or h <= guard_dt * (1 + 1e-9)  # above the stability bound nothing is resolved
        if trusted and same_way(prev, now, design):
            return ViolationClass("design", f"design failure: fails at dt = {prev.dt:g} and dt = {h:g} in the same "
                                  f"way ({_where(prev)}; {_where(now)})", tuple(runs), None)
    moves = "; ".join(f"dt = {r.dt:g}: {_where(r)}" for r in runs)
    return ViolationClass("undecided", f"not classified: no run held and no two failed in the same way ({moves}); "
                          "try --dt auto", tuple(runs), None)


#: at the state where the run left its funnel: lambda_min(g g^T) / ||g||^2 below this reads as a singular g
SINGULAR_RATIO = 1e-3
#: ||d rho / d x_i|| below this share of its value at t = 0 reads as a stationary point
STATIONARY_SHARE = 1e-2


@dataclass(frozen=True)
class Diagnosis:
    """The assumption a design failure (the same failure at dt and dt/2) points to, with the evidence."""

    number: int
    message: str

    def as_dict(self) -> dict:
        return asdict(self)


def _stall_agent(result: SimulationResult) -> tuple[str | None, int]:
    v = result.violation or {}
    return v.get("agent"), max(0, int(result.t.size) - 1)


def diagnose_failure(design: Design, result: SimulationResult, agent: str | None = None) -> Diagnosis | None:
    """Which assumption the failed ``result`` shows broken: non-finite -> 7 (iii); at the last sample of the agent
    whose task funnel was left (or ``agent``), a singular g -> 1 (ii), a vanishing gradient -> 7 (i); else None."""


    if result.status == "not_finite":
        v = result.violation or {}
        return Diagnosis(7, f"(iii) well-posed: the run became non-finite at t = {v.get('t', float('nan')):.4g} "
                         f"(agent {v.get('agent')}) at dt and dt/2: a state escapes while the robustness stays "
                         "bounded below (add a bounding ball, the Remark's psi^Bound)")
    stalled, k = _stall_agent(result)
    stalled = agent or stalled
    if stalled is None or design.problem.task_of(stalled) is None or k == 0:
        return None
    where = ", ".join(f"{v:.4g}" for v in result.x[stalled][k])
    ag = design.problem.agent(stalled)
    lam = np.linalg.eigvalsh(np.array(ca.mtimes(ag.input_matrix(result.x[stalled][k]),
                                                ag.input_matrix(result.x[stalled][k]).T)))
    ratio = float(lam[0] / lam[-1]) if lam[-1] > 0 else 0.0
    if ratio < SINGULAR_RATIO:
        return Diagnosis(1, f"(ii) g g^T positive definite: agent {stalled} stalled at x = ({where}) at dt and "
                         f"dt/2, where lambda_min(g g^T) / ||g||^2 = {ratio:.3g}: the input matrix is singular there")
    task = design.problem.required_task(stalled)
    agents, xs, rho = _symbolic(design.problem, task.formula.body.literals, design.tasks[stalled].smoothness)
    grad = ca.Function("grad", [xs[a] for a in agents], [ca.gradient(rho, xs[stalled])])
    now = float(np.linalg.norm(np.array(grad(*[result.x[a][k] for a in agents]))))
    first = float(np.linalg.norm(np.array(grad(*[result.x[a][0] for a in agents]))))
    if now <= STATIONARY_SHARE * first:
        return Diagnosis(7, f"(i) d rho / d x_{stalled} = 0 only at the maximum: agent {stalled} stalled at x = "
                         f"({where}) at dt and dt/2, where ||d rho / d x_{stalled}|| = {now:.3g} ({now / first:.2g} of "
                         "its value at t = 0): a stationary point below rho_max")
    return None
