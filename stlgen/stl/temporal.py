"""The temporal operators of the paper's fragment on sampled signals (Section 2.1), for :mod:`stlgen.stl.semantics`:
``G[a,b]`` = ``min`` and ``F[a,b]`` = ``max`` of rho^psi over the window ``[t+a, t+b]``, and ``F[a,b] G[c,d]`` =
``max_{t1 in [t+a,t+b]} min_{t2 in [t1+c,t1+d]}``, evaluated at ``t = 0``.

A window is the set of sample times inside it (closed, with a tolerance of ``1e-9 * max(1, sample spacing)``); a
window the trajectory does not cover is an error naming the formula and its window, never a silently shortened one.
On a trajectory that ends inside the horizon of an F or F G task, :func:`witness` gives the best witness among the
covered times.
"""
from __future__ import annotations

import numpy as np

from stlgen import stl
from stlgen.stl.syntax import Always, Eventually, EventuallyAlways, Formula


def check_times(times: np.ndarray, length: int | None = None) -> tuple[np.ndarray, float]:
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times must be finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise ValueError(f"times must be strictly increasing (t[{k}] = {t[k]:g}, t[{k + 1}] = {t[k + 1]:g})")
    if length is not None and length != t.size:
        raise ValueError(f"the signals have {length} samples but there are {t.size} times")
    spacing = float(steps.max()) if steps.size else 0.0
    return t, 1e-9 * max(1.0, spacing)


def window_indices(times: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, tol: float):
    """Index range [i0, i1) of the samples t_k with lo - tol <= t_k <= hi + tol (vectorised in lo, hi)."""
    i0 = np.searchsorted(times, np.asarray(lo) - tol, side="left")
    i1 = np.searchsorted(times, np.asarray(hi) + tol, side="right")
    return i0, i1


def require_covered(formula: Formula, times: np.ndarray, tol: float) -> None:
    lo, hi = stl.window(formula)
    if times[0] > lo + tol:
        raise ValueError(
            f"{formula.text}: window [{lo:g}, {hi:g}] starts before the first sample (t = {times[0]:g})"
        )
    if times[-1] < hi - tol:
        raise ValueError(
            f"{formula.text}: window [{lo:g}, {hi:g}] runs past the end of the trajectory "
            f"(last sample at t = {times[-1]:g})"
        )


def empty_window(formula: Formula, lo: float, hi: float) -> ValueError:
    return ValueError(f"{formula.text}: window [{lo:g}, {hi:g}] contains no sample time")


def _range_min(values: np.ndarray, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
    """min(values[i0[k]:i1[k]]) for every k (all ranges non-empty), in one ``np.minimum.reduceat``."""
    extended = np.append(values, np.inf)  # so that i1 == len(values) is a valid reduceat index
    bounds = np.column_stack([i0, i1]).ravel()
    return np.minimum.reduceat(extended, bounds)[::2]


def witness(formula: Formula, times: np.ndarray, rho: np.ndarray, tol: float) -> tuple[float, float] | None:
    """For F and F G on a trajectory that ends inside the formula's horizon: the best witness among the times the
    samples cover (F[a,b]: t1 in [a, min(b, T)]; F[a,b] G[c,d]: t1 in [a, min(b, T - d)]), a lower bound of
    rho^phi(x, 0); None for G or when no witness time is covered."""
    end = float(times[-1])
    if isinstance(formula, Eventually) and end >= formula.a - tol:
        i0, i1 = window_indices(times, formula.a, min(formula.b, end), tol)
        if i1 > i0:
            k = int(np.argmax(rho[i0:i1]))
            return float(rho[i0 + k]), float(times[i0 + k])
    if isinstance(formula, EventuallyAlways) and end - formula.d >= formula.a - tol:
        j0, j1 = window_indices(times, formula.a, min(formula.b, end - formula.d), tol)
        if j1 > j0:
            i0, i1 = window_indices(times, times[j0:j1] + formula.c, times[j0:j1] + formula.d, tol)
            if np.all(i1 > i0):
                return _best_inner(times, rho, i0, i1)
    return None


def _best_inner(times: np.ndarray, rho: np.ndarray, i0: np.ndarray, i1: np.ndarray) -> tuple[float, float]:
    """max over t1 of min over the inner window [i0, i1) of t1: (value, time of the inner argmin)."""
    inner = _range_min(rho, i0, i1)
    best = int(np.argmax(inner))
    lo, hi = int(i0[best]), int(i1[best])
    k = lo + int(np.argmin(rho[lo:hi]))
    return float(inner[best]), float(times[k])


def temporal_robustness(formula: Formula, times: np.ndarray, rho: np.ndarray, tol: float) -> tuple[float, float]:
    """(rho^phi(x, 0), time of the decisive sample) from rho^psi on the samples."""
    require_covered(formula, times, tol)
    if isinstance(formula, (Always, Eventually)):
        i0, i1 = window_indices(times, formula.a, formula.b, tol)
        if i1 <= i0:
            raise empty_window(formula, formula.a, formula.b)
        part = rho[i0:i1]
        k = int(np.argmin(part) if isinstance(formula, Always) else np.argmax(part))
        return float(part[k]), float(times[i0 + k])
    if isinstance(formula, EventuallyAlways):
        j0, j1 = window_indices(times, formula.a, formula.b, tol)
        if j1 <= j0:
            raise empty_window(formula, formula.a, formula.b)
        t1 = times[j0:j1]
        i0, i1 = window_indices(times, t1 + formula.c, t1 + formula.d, tol)
        if np.any(i1 <= i0):
            k = int(np.argmax(i1 <= i0))
            raise empty_window(formula, t1[k] + formula.c, t1[k] + formula.d)
        return _best_inner(times, rho, i0, i1)
    raise TypeError(f"{formula!r} is not a formula of the fragment G / F / FG")
