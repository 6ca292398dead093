"""Verification of a simulated trajectory against the specification: exact robust semantics (Section 2.1) of every
task and conjunct with the TRUE states, and the observer guarantee ||x_tilde_r^i|| < delta_r^i (Section 2.5)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from stlgen.design.assembly import Design
from stlgen.sim.result import SimulationResult
from stlgen.stl import semantics
from stlgen.stl.many_runs import evaluate_runs


@dataclass(frozen=True)
class ConjunctVerdict:
    predicate: str
    min_robustness: float
    t_min: float
    estimated: bool


@dataclass(frozen=True)
class TaskVerdict:
    agent: str
    formula: str
    window: tuple[float, float]
    min_robustness: float | None
    t_min: float | None
    satisfied: bool
    conjuncts: tuple[ConjunctVerdict, ...]
    reason: str | None = None
    #: the run's stop reason (t, agent, kind, value, message) when the run stopped before the window ended
    stopped_by: dict | None = None
    #: the run completed but ends before the task's window does (a shorter --t-end): the task is not decided
    past_the_run: bool = False

    def undecided_outcome(self) -> str:
        """The printed outcome of a task without a robustness number (trivially true, or never decided)."""
        if self.satisfied:
            return f"satisfied ({self.reason})"
        if self.past_the_run:
            return f"not decided ({self.reason}; simulate to t_end >= {self.window[1]:g} to decide it)"
        return f"NOT satisfied ({self.reason})" if self.reached else str(self.reason)

    @property
    def reached(self) -> bool:
        """False when the run stopped (a funnel was violated) before the task's window was over."""
        return self.stopped_by is None


@dataclass(frozen=True)
class Verification:
    satisfied: bool
    tasks: tuple[TaskVerdict, ...]
    observer_max_ratio: float
    observer_worst: tuple[str, str] | None
    observer_ok: bool
    run_ok: bool

    def as_dict(self) -> dict:
        return {
            "satisfied": self.satisfied,
            "tasks": {
                tv.agent: {
                    "formula": tv.formula,
                    "window": list(tv.window),
                    "min_robustness": tv.min_robustness,
                    "t_min": tv.t_min,
                    "satisfied": tv.satisfied,
                    "reason": tv.reason,
                    "decided": not tv.past_the_run,
                    "reached": tv.reached,
                    "conjuncts": [
                        {"predicate": c.predicate, "min_robustness": c.min_robustness, "t_min": c.t_min,
                         "estimated": c.estimated}
                        for c in tv.conjuncts
                    ],
                }
                for tv in self.tasks
            },
            "observer_check": {
                "max_error_ratio": self.observer_max_ratio,
                "worst_estimator": list(self.observer_worst) if self.observer_worst else None,
                "holds": self.observer_ok,
            },
        }


def verify_runs(design: Design, results: Sequence[SimulationResult]) -> list[Verification]:
    """:func:`verify` of every result. The runs that completed on the same sample times with their conjunct values
    (a batch's, ``SimulationResult.conjuncts_true``) have their G and F tasks decided all at once
    (:func:`stlgen.stl.many_runs.evaluate_runs`: the same values as run by run); the others run by run."""
    group = [r for r in results if r.ok and r.conjuncts_true and r.t.size]
    group = [r for r in group if r.t.shape == group[0].t.shape and np.array_equal(r.t, group[0].t)]
    decided: dict[int, dict[str, semantics.TaskEvaluation]] = {id(r): {} for r in group}
    if len(group) > 1:
        for task in design.problem.tasks:
            evs = evaluate_runs(task.formula, group[0].t, [r.conjuncts_true[task.agent] for r in group])
            for r, ev in zip(group, evs or (), strict=False):
                decided[id(r)][task.agent] = ev
    return [verify(design, r, decided.get(id(r))) for r in results]


def verify(design: Design, result: SimulationResult,
           evaluations: Mapping[str, semantics.TaskEvaluation] | None = None) -> Verification:
    """Check every task with the exact semantics on the true trajectory, and the observer bounds. ``evaluations``:
    tasks (by agent) already decided on this trajectory (:func:`verify_runs`)."""
    problem = design.problem
    evaluations = evaluations or {}
    verdicts = []
    for task in problem.tasks:
        td = design.tasks.get(task.agent)
        text = td.formula_text if td else task.formula.text
        estimated = {c.text: c.estimated for c in td.conjuncts} if td else {}
        try:
            ev = evaluations.get(task.agent) or semantics.evaluate(task.formula, result.t, result.x,
                                                                   result.conjuncts_true.get(task.agent))
        except ValueError as exc:
            window = semantics.stl.window(task.formula)
            stopped = _stopped_before(window, result)
            reason = _not_reached(window, stopped) if stopped else str(exc)
            past = stopped is None and bool(result.t.size) and float(result.t[-1]) < window[1]
            verdicts.append(TaskVerdict(task.agent, text, window, None, None, False, (), reason=reason,
                                        stopped_by=stopped, past_the_run=past))
            continue
        conj = tuple(ConjunctVerdict(c.predicate, float(c.min_robustness), float(c.t_min),
                                     bool(estimated.get(c.predicate, False))) for c in ev.conjuncts)
        verdicts.append(TaskVerdict(task.agent, text, (ev.window[0], ev.window[1]), float(ev.robustness),
                                    float(ev.t_min), bool(ev.satisfied), conj, reason=ev.note))
    for task in problem.trivial_tasks:  # psi = true: robustness +inf on any trajectory, no funnel was designed
        verdicts.append(TaskVerdict(task.agent, task.text or task.formula.text, semantics.stl.window(task.formula),
                                    None, None, True, (), reason="trivially true (psi = true, robustness +inf)"))
    worst, worst_key = 0.0, None
    for key, ratio in result.estimation_error_ratio().items():
        if ratio.size and float(np.max(ratio)) >= worst:
            worst, worst_key = float(np.max(ratio)), key
    observer_ok = worst < 1.0
    satisfied = result.ok and observer_ok and all(v.satisfied for v in verdicts)
    return Verification(satisfied=satisfied, tasks=tuple(verdicts), observer_max_ratio=worst,
                        observer_worst=worst_key, observer_ok=observer_ok, run_ok=result.ok)


def _stopped_before(window: tuple[float, float], result: SimulationResult) -> dict | None:
    """The run's violation if the run stopped before ``window`` ended (so the task was never decided), else None."""
    if result.ok:
        return None
    stop = result.violation or {"t": float(result.t[-1]) if result.t.size else 0.0, "agent": None,
                                "kind": result.status, "value": None,
                                "message": f"simulation stopped with status {result.status}"}
    return stop if float(stop["t"]) < window[1] else None


def _not_reached(window: tuple[float, float], stop: dict) -> str:
    """A task the run never reached: say so, and point to the violation (its message names time, agent, kind
    and value, see :func:`stlgen.sim.compiled.describe_violation`)."""
    when = "began" if float(stop["t"]) < window[0] else "ended"
    return f"not reached: the run stopped before the window [{window[0]:g}, {window[1]:g}] {when} ({stop['message']})"
