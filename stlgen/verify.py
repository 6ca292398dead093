"""Verification of a simulated trajectory against the specification: exact robust semantics (Section 2.1) of every
task and conjunct with the TRUE states, and the observer guarantee ||x_tilde_r^i|| < delta_r^i (Section 2.5)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import semantics
from .design import Design
from .simulate import SimulationResult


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


def verify(design: Design, result: SimulationResult) -> Verification:
    """Check every task with the exact semantics on the true trajectory, and the observer bounds."""
    problem = design.problem
    verdicts = []
    for task in problem.tasks:
        td = design.tasks.get(task.agent)
        text = td.formula_text if td else task.formula.text
        estimated = {c.text: c.estimated for c in td.conjuncts} if td else {}
        try:
            ev = semantics.evaluate(task.formula, result.t, result.x)
        except ValueError as exc:
            verdicts.append(TaskVerdict(task.agent, text, semantics.stl.window(task.formula), None, None, False, (),
                                        reason=str(exc)))
            continue
        conj = tuple(ConjunctVerdict(c.predicate, float(c.min_robustness), float(c.t_min),
                                     bool(estimated.get(c.predicate, False))) for c in ev.conjuncts)
        verdicts.append(TaskVerdict(task.agent, text, tuple(ev.window), float(ev.robustness), float(ev.t_min),
                                    bool(ev.satisfied), conj))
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
