"""The exact robust semantics of Section 2.1 for many runs sampled at the same times (a batch's runs), at once.

:func:`stlgen.stl.semantics.evaluate` decides one task on one run; a Monte Carlo batch asks the same of every run,
on the same sample times, for the same formula. :func:`evaluate_runs` does it for all of them with one numpy
reduction per operator, for the common case: a G or F task (``G[a,b]``: the minimum, ``F[a,b]``: the maximum of
rho^psi over the window's samples) whose window the samples cover. Its results are those of ``evaluate`` run by run,
value for value (the same minima of the same numbers, the same first index of a tie); anything else (F G, psi =
true, a window the samples do not cover) returns None and is left to ``evaluate``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from stlgen import stl
from stlgen.stl.semantics import ConjunctEvaluation, TaskEvaluation
from stlgen.stl.syntax import Always, Eventually, Formula
from stlgen.stl.temporal import check_times, require_covered, window_indices

__all__ = ["evaluate_runs"]


def evaluate_runs(formula: Formula, times: np.ndarray,
                  values: Sequence[np.ndarray]) -> list[TaskEvaluation] | None:
    """``evaluate(formula, times, ., values[k])`` for every run k, or None (see the module's docstring).

    ``values[k]``: the p x T conjunct values of run k (:func:`stlgen.stl.semantics.conjunct_values`), all runs
    sampled at ``times``."""
    if not isinstance(formula, (Always, Eventually)) or formula.body.trivial or not values:
        return None
    t, tol = check_times(times, values[0].shape[1])
    try:
        require_covered(formula, t, tol)
    except ValueError:
        return None
    i0, i1 = window_indices(t, formula.a, formula.b, tol)
    if i1 <= i0 or any(v.shape != values[0].shape for v in values):
        return None
    part = np.stack([np.asarray(v, dtype=float)[:, i0:i1] for v in values])     # runs x p x window
    rho = np.min(part, axis=1)                                                     # rho^psi: runs x window
    best = np.argmin(rho, axis=1) if isinstance(formula, Always) else np.argmax(rho, axis=1)
    runs = np.arange(len(values))
    robustness = rho[runs, best]
    worst = np.argmin(part, axis=2)                                                # each conjunct's: runs x p
    minima = np.take_along_axis(part, worst[:, :, None], axis=2)[:, :, 0]
    lo, hi = stl.window(formula)
    texts = [lit.text for lit in formula.body.literals]
    return [TaskEvaluation(robustness=float(robustness[k]), window=(float(lo), float(hi)),
                           t_min=float(t[i0 + best[k]]), satisfied=bool(robustness[k] > 0.0),
                           conjuncts=tuple(ConjunctEvaluation(text, float(minima[k, j]), float(t[i0 + worst[k, j]]))
                                           for j, text in enumerate(texts)))
            for k in range(len(values))]
