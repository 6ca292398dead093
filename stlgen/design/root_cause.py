"""Which failed assumption to report, and how (Section 2.5 of the paper, Assumptions 1-9): the root cause first --
the dynamics (1), the graphs (2-4), the predicates (7), the tightening (5), feasibility in the window (8), the
initialisation (9) -- and only then the derived positivity of Gamma (6), whose failure is usually a symptom of one of
the others. Used by :func:`stlgen.design.assembly.design` (strict) and by the command line's report.
"""
from __future__ import annotations

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.errors import AssumptionError

#: the order in which failures are reported: root causes first, the derived Assumption 6 last
ROOT_CAUSE_ORDER = (1, 2, 3, 4, 7, 5, 8, 9, 6)

HINTS = {
    1: "give every agent an input matrix g with g g^T positive definite (at least as many independent inputs as "
       "states) and dynamics without discontinuous primitives",
    5: "give a Lipschitz constant for the predicate (spec key `lipschitz`) or use a ball/relative/linear form",
    6: "make the observer faster (design.observer.decay) or its floor smaller, or widen gamma (gamma_inf, gamma0)",
    7: "use concave predicates (balls, relative balls, half-spaces), and give each agent a task it can raise with "
       "its own state",
    8: "lower the observer floor / raise its decay so delta is smaller in the window, or raise rho_max toward rho_opt",
    9: "check the initial states and estimates (start the estimates closer to the truth or lower the observer "
       "decay), or give larger gamma0 / observer rho0",
}


def root_cause(assumptions) -> AssumptionCheck | None:
    """The failed check to report first (:data:`ROOT_CAUSE_ORDER`), or None when nothing fails."""
    failed = [c for c in assumptions if c.holds is False]
    return min(failed, key=lambda c: ROOT_CAUSE_ORDER.index(c.number)) if failed else None


def failure_message(c: AssumptionCheck, assumptions) -> str:
    """The failed check's line: title, detail, margin and time, the other failing assumptions, and a hint."""
    where = ""
    if c.margin is not None:
        where = f"; margin {c.margin:.4g}" + (f" at t = {c.time:.4g}" if c.time is not None else "")
    others = sorted({f.number for f in assumptions if f.holds is False} - {c.number})
    also = f"; also failing: Assumption {', '.join(map(str, others))}" if others else ""
    return f"{c.title}: {c.detail}{where}{also}"


def raise_root_cause(assumptions) -> None:
    """Raise an AssumptionError for the root cause among the failed checks (:func:`root_cause`)."""
    c = root_cause(assumptions)
    if c is None:
        return
    raise AssumptionError(c.number, failure_message(c, assumptions), hint=c.hint or HINTS.get(c.number))
