"""The controller of the remark after the proof of Theorem 1, and its hypothesis.

If g_i in eq. (agent's dynamic) is a square symmetric matrix of known sign, the input
u_i = -s_i sum_j d rho^{psi_j}(x_hat)/d x_i Gamma_j^{-1} J_j eps_j (no g_i^T), with s_i = +1 if g_i is positive
definite and s_i = -1 if it is negative definite, solves the problem as eq. (agent's input) does. An agent selects
it with ``controller: remark`` (default ``gradient``: eq. (agent's input)).

The hypothesis is checked here, once per agent that selects the remark's controller:

- square: m_i = n_i (exact);
- symmetric: g_i(x) - g_i(x)^T simplifies to 0 in sympy (exact); if sympy cannot decide, numerically on the
  region below, and the check says ``numerical``;
- definite of one sign: exactly when g_i is constant (its eigenvalues) or when sympy proves g_i or -g_i positive
  definite for every real x (``Matrix.is_positive_definite``; the margin is then the one at the initial state);
  otherwise numerically, the eigenvalues
  of g_i at the agent's initial state and at :data:`SAMPLES` points of a stated box (the bounding box of every
  agent's initial state and every centre in the tasks, widened by half its size plus 1 on each side).

A failure raises :class:`RemarkHypothesisError` naming the agent, the remark and the number that failed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from stlgen.errors import SpecError
from stlgen.problem.agent import CONTROLLERS
from stlgen.rng import uniform_draw
from stlgen.stl.forms import Ball
from stlgen.stl.robustness import form_of
from stlgen.sympy_bridge import casadi_to_sympy

__all__ = ["CONTROLLERS", "SAMPLES", "RemarkCheck", "RemarkHypothesisError", "check_remark", "check_controllers"]

SAMPLES = 2000
_REMARK = "the remark after the proof of Theorem 1 (square symmetric g_i of known sign)"


class RemarkHypothesisError(SpecError):
    """An agent selects ``controller: remark`` but its g_i is not square, symmetric and definite of one sign."""


@dataclass(frozen=True)
class RemarkCheck:
    agent: str
    sign: int                 # s_i: +1 (g_i positive definite) or -1 (negative definite)
    exact: bool               # symmetric and definite decided exactly (constant g_i or symbolic identity)
    min_abs_eigenvalue: float  # over the points checked (at the initial state when proven): the margin
    region: tuple[tuple[float, float], ...] | None  # the box sampled (None when exact)


def _region(problem, n: int) -> tuple[tuple[float, float], ...]:
    """Bounding box of the initial states and task centres of dimension n, widened by half its size plus 1."""

    points = [a.initial_state for a in problem.agents if a.n == n]
    for task in problem.tasks:
        for lit in task.formula.body.literals:
            form = form_of(lit)
            if isinstance(form, Ball) and len(form.center) == n:
                points.append(form.center)
    arr = np.array(points, dtype=float)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    pad = 0.5 * (hi - lo) + 1.0
    return tuple((float(a), float(b)) for a, b in zip(lo - pad, hi + pad, strict=True))


def _samples(x0, box) -> np.ndarray:
    lo = np.array([b[0] for b in box])
    hi = np.array([b[1] for b in box])
    draws = np.array([uniform_draw(7, h, len(box), 1.0) for h in range(SAMPLES)])
    return np.vstack([np.array(x0, dtype=float), lo + (draws + 1.0) * 0.5 * (hi - lo)])


def _definite(g: sp.Matrix) -> bool:
    """True only if sympy proves g positive definite for every real x."""
    try:
        return g.is_positive_definite is True
    except (TypeError, ValueError, NotImplementedError):  # pragma: no cover - sympy decides what it can
        return False


def check_remark(problem, agent) -> RemarkCheck:
    """The remark's hypothesis for ``agent`` (its sign s_i), or :class:`RemarkHypothesisError`."""

    who = f"agent {agent.id}: controller 'remark' needs {_REMARK}"
    if agent.m != agent.n:
        raise RemarkHypothesisError(f"{who}, but g_{agent.id} is {agent.n} x {agent.m}")
    x = [sp.Symbol(f"x{c}", real=True) for c in range(agent.n)]
    (g,) = casadi_to_sympy(agent.input_matrix, [x])
    asym = sp.simplify(g - g.T)
    symmetric_exact = asym == sp.zeros(agent.n, agent.n)
    constant = not g.free_symbols
    if symmetric_exact and not constant:  # sympy decides definiteness for some forms (e.g. sums of squares)
        for sign, mat in ((1, g), (-1, -g)):
            if _definite(mat):
                lam = np.linalg.eigvalsh(np.array(g.subs(dict(zip(x, agent.initial_state, strict=True))),
                                                  dtype=float))
                return RemarkCheck(agent.id, sign, True, float(np.min(np.abs(lam))), None)
    box = None if (constant and symmetric_exact) else _region(problem, agent.n)
    points = np.array([agent.initial_state], dtype=float) if box is None else _samples(agent.initial_state, box)
    fn = sp.lambdify(x, g, modules="numpy")
    eig_min, eig_max, margin = np.inf, -np.inf, np.inf
    for p in points:
        gp = np.array(fn(*p), dtype=float).reshape(agent.n, agent.n)
        skew = float(np.max(np.abs(gp - gp.T)))
        if not symmetric_exact and skew > 1e-12 * max(1.0, float(np.max(np.abs(gp)))):
            raise RemarkHypothesisError(f"{who}, but g_{agent.id}(x) is not symmetric at x = {p.tolist()} "
                                        f"(|g - g^T| = {skew:.3g})")
        lam = np.linalg.eigvalsh(0.5 * (gp + gp.T))
        eig_min, eig_max = min(eig_min, lam[0]), max(eig_max, lam[-1])
        margin = min(margin, float(np.min(np.abs(lam))))
    where = "" if box is None else f" over the initial state and {SAMPLES} points of the box {list(box)} (numerical)"
    if eig_min > 0:
        return RemarkCheck(agent.id, 1, box is None, float(eig_min), box)
    if eig_max < 0:
        return RemarkCheck(agent.id, -1, box is None, float(-eig_max), box)
    raise RemarkHypothesisError(f"{who}, but g_{agent.id} is not definite of one sign{where}: eigenvalues from "
                                f"{eig_min:.4g} to {eig_max:.4g}")


def check_controllers(problem) -> dict[str, RemarkCheck]:
    """:func:`check_remark` for every agent that selects the remark's controller (the design runs it once and
    keeps the result in ``Design.controllers``; :class:`~stlgen.problem.problem.Problem` checks only the name)."""
    return {a.id: check_remark(problem, a) for a in problem.agents if a.controller == "remark"}
