"""Robust semantics of the paper's STL fragment on sampled trajectories (Section 2.1).

The syntax tree of :mod:`stlgen.stl.syntax` is evaluated here by two semantics (RTAMT style: the tree is plain data,
each semantics is a set of functions over it):

* the **exact** robust semantics of Section 2.1 [Donze & Maler, Def. 3]: ``rho^mu = P(x)``,
  ``rho^{not mu} = -P``, conjunction = ``min``, ``F[a,b]`` = ``max`` and ``G[a,b]`` = ``min`` over the window
  ``[t+a, t+b]``, and ``F[a,b] G[c,d]`` = ``max_{t1 in [t+a,t+b]} min_{t2 in [t1+c,t1+d]}``. Continuous time
  is approximated by the samples: a window is the set of sample times inside it (closed, with a tolerance of
  ``1e-9 * max(1, sample spacing)``), and a window that is not covered by the trajectory is an error, never a
  silently shortened window;
* the **smooth** conjunction ``-(1/eta) ln sum_i exp(-eta rho_i)`` of Section 2.1 [Lindemann & Dimarogonas],
  :func:`smooth_min`, a lower bound of the exact one that the controller differentiates.

Predicates are evaluated with the *exact* norm here (no ``NORM_GUARD``): this module is the yardstick the
guarded, symbolic robustness of :mod:`stlgen.laws.kernels` is measured against.

The temporal operators on samples (the window rule, coverage, the covered witness of F and F G) are in
:mod:`stlgen.stl.temporal`.

Signals are ``states[agent]``: a ``T x n_agent`` array (a 1-D array is read as ``n_agent = 1``), sampled at the
strictly increasing ``times`` (length ``T``). Formulas are evaluated at ``t = 0``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from stlgen import stl
from stlgen.stl.forms import PredicateForm
from stlgen.stl.syntax import Conjunction, Formula, Literal, Negation, Predicate
from stlgen.stl.temporal import check_times, empty_window, temporal_robustness, window_indices, witness

__all__ = [
    "ConjunctEvaluation",
    "TaskEvaluation",
    "conjunct_values",
    "evaluate",
    "literal_values",
    "predicate_values",
    "robustness",
    "signal",
    "smooth_min",
    "smooth_signal",
]


# ----------------------------------------------------------------------------------------------------------
# Smooth conjunction
# ----------------------------------------------------------------------------------------------------------
def smooth_min(values, eta: float, axis: int = 0):
    """Smooth conjunction of Section 2.1: ``-(1/eta) ln sum_i exp(-eta v_i)`` along ``axis``.

    It is a lower bound of the minimum and at most ``ln(p)/eta`` below it (``p`` values along ``axis``):

        min_i v_i - ln(p)/eta  <=  smooth_min(v, eta)  <=  min_i v_i,

    with equality on the left when all values are equal, and it tends to the minimum as ``eta -> inf``. So
    ``smooth_min > 0`` implies the exact conjunction is satisfied. Computed with the log-sum-exp shift by the
    minimum, ``m - (1/eta) ln sum_i exp(-eta (v_i - m))`` with ``m = min_i v_i``: every exponent is ``<= 0`` and
    one is ``0``, so large arguments of either sign (``-86`` with ``eta = 2``, ``+-1e4``) neither overflow nor
    underflow to ``log(0)``. A single value is returned unchanged (``ln 1 = 0``).
    """
    eta = float(eta)
    if not (eta > 0.0 and math.isfinite(eta)):
        raise ValueError(f"smooth_min: eta must be a positive finite number, got {eta!r}")
    v = np.asarray(values, dtype=float)
    if v.ndim == 0:
        return v[()]
    if v.shape[axis] == 0:
        raise ValueError("smooth_min of no values")
    m = np.min(v, axis=axis, keepdims=True)
    finite = np.isfinite(m)
    shift = np.where(finite, m, 0.0)
    # exp of a very negative exponent underflows to 0: harmless, those terms are negligible next to exp(0) = 1
    with np.errstate(under="ignore", invalid="ignore"):
        total = np.sum(np.exp(-eta * (v - shift)), axis=axis, keepdims=True)
        out = np.where(finite, shift - np.log(total) / eta, m)
    return np.squeeze(out, axis=axis)


# ----------------------------------------------------------------------------------------------------------
# Predicates on sampled signals
# ----------------------------------------------------------------------------------------------------------
def _signal_of(states: Mapping[str, np.ndarray], agent: str, what: str) -> np.ndarray:
    try:
        x = states[agent]
    except KeyError:
        raise ValueError(f"{what}: no trajectory for agent {agent!r}") from None
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"{what}: the trajectory of agent {agent!r} must be a T x n array, got shape {x.shape}")
    return x


def predicate_values(form: PredicateForm, states: Mapping[str, np.ndarray]) -> np.ndarray:
    """``P(x(t_k))`` at every sample (length-``T`` array), with the exact norm (rho^mu of Section 2.1).

    Ball ``bound - ||x - c||^q``, Relative ``bound - ||x_a - x_o - d||^q``, Linear ``b - sum_j a_j . x_j``,
    General: the form's CasADi function, mapped over the samples (each form's ``values``, :mod:`stlgen.stl.forms`).
    """
    what = f"predicate {form.describe()}"
    signals = {a: _signal_of(states, a, what) for a in form.agents}
    lengths = {x.shape[0] for x in signals.values()}
    if len(lengths) != 1:
        raise ValueError(f"{what}: the trajectories of agents {list(signals)} have different lengths {sorted(lengths)}")
    return form.values(signals, what)


def literal_values(literal: Literal, states: Mapping[str, np.ndarray]) -> np.ndarray:
    """rho of a literal at every sample: ``P`` for a predicate, ``-P`` for its negation (Section 2.1)."""
    if isinstance(literal, Negation):
        return -predicate_values(literal.predicate.form, states)
    if isinstance(literal, Predicate):
        return predicate_values(literal.form, states)
    raise TypeError(f"{literal!r} is not a predicate or a negated predicate")


def conjunct_values(body: Conjunction, states: Mapping[str, np.ndarray]) -> np.ndarray:
    """p x T array: one row per conjunct of psi (psi = true: one row of +inf, the robustness of true). The predicates
    act sample by sample, so the states of many runs stacked along the samples give every run's rows at once."""
    if body.trivial:
        samples = next(iter(states.values()), np.zeros((0, 0)))
        return np.full((1, np.asarray(samples).shape[0]), np.inf)
    return np.vstack([literal_values(lit, states) for lit in body.literals])


def signal(body: Conjunction, states: Mapping[str, np.ndarray]) -> np.ndarray:
    """Exact rho^psi at every sample: the minimum over the conjuncts (Section 2.1)."""
    return np.min(conjunct_values(body, states), axis=0)


def smooth_signal(body: Conjunction, states: Mapping[str, np.ndarray], eta: float) -> np.ndarray:
    """Smooth rho-bar^psi at every sample: :func:`smooth_min` of the conjuncts (Section 2.1), ``<= signal``."""
    return smooth_min(conjunct_values(body, states), eta, axis=0)


# ----------------------------------------------------------------------------------------------------------
# Robustness of a formula (the temporal operators are in stlgen.stl.temporal)
# ----------------------------------------------------------------------------------------------------------
def robustness(formula: Formula, times: np.ndarray, states: Mapping[str, np.ndarray]) -> float:
    """Exact rho^phi(x, 0) of a sampled trajectory (Section 2.1), continuous time approximated by the samples.

    Raises ``ValueError`` naming the formula and its window T_wdw when the trajectory does not cover it.
    """
    rho = signal(formula.body, states)
    t, tol = check_times(times, rho.size)
    return temporal_robustness(formula, t, rho, tol)[0]


# ----------------------------------------------------------------------------------------------------------
# Reports
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConjunctEvaluation:
    """One conjunct of psi over the formula's window T_wdw: its smallest robustness and where it occurs."""

    predicate: str
    min_robustness: float
    t_min: float


@dataclass(frozen=True)
class TaskEvaluation:
    """The exact robustness of a task at t = 0 and what decided it.

    ``t_min`` is the time of the decisive sample: the argmin for G, the argmax for F, and for F G the argmin
    inside the best inner G window. ``conjuncts`` are the per-conjunct minima over T_wdw = ``window``.
    """

    robustness: float
    window: tuple[float, float]
    t_min: float
    satisfied: bool
    conjuncts: tuple[ConjunctEvaluation, ...]
    #: set when the trajectory ends inside the horizon and a witness among the covered times decided it
    note: str | None = None


def evaluate(formula: Formula, times: np.ndarray, states: Mapping[str, np.ndarray],
             values: np.ndarray | None = None) -> TaskEvaluation:
    """:func:`robustness` with the decisive time and the per-conjunct minima over T_wdw (Assumption 7). A trajectory
    that ends inside the horizon of an F or F G task is decided by a covered witness when one has positive
    robustness (:func:`~stlgen.stl.temporal.witness`; the robustness is then the witness's, a lower bound, and
    ``note`` says so). ``values``: :func:`conjunct_values` of the same states when the caller has them already (a
    batch's runs, computed at once); None computes them here."""
    values = conjunct_values(formula.body, states) if values is None else np.asarray(values, dtype=float)
    t, tol = check_times(times, values.shape[1])
    try:
        rho, t_star = temporal_robustness(formula, t, np.min(values, axis=0), tol)
    except ValueError:  # a trajectory that ends inside the horizon: a covered witness may still decide F, F G
        seen = witness(formula, t, np.min(values, axis=0), tol) if t[0] <= tol else None
        if seen is None or not seen[0] > 0:
            raise
        rho, t_star = seen
    lo, hi = stl.window(formula)
    note = None
    if t[-1] < hi - tol:  # decided by a witness among the covered times (temporal_robustness raised otherwise)
        hi = float(t[-1])
        note = (f"decided by the witness at t = {t_star:.4g} inside the simulated range (the horizon "
                f"{stl.window(formula)[1]:g} runs past the last sample, t = {hi:g}); robustness >= {rho:.4g}")
    i0, i1 = window_indices(t, lo, hi, tol)
    if i1 <= i0:
        raise empty_window(formula, lo, hi)
    conjuncts = []
    # psi = true has no literal and one row of +inf (no conjunct to report), so the lengths differ there
    for lit, row in zip(formula.body.literals, values, strict=not formula.body.trivial):
        part = row[i0:i1]
        k = int(np.argmin(part))
        conjuncts.append(ConjunctEvaluation(lit.text, float(part[k]), float(t[i0 + k])))
    return TaskEvaluation(
        robustness=rho,
        window=(float(lo), float(hi)),
        t_min=t_star,
        satisfied=bool(rho > 0.0),
        conjuncts=tuple(conjuncts),
        note=note,
    )
