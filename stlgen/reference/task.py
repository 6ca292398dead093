"""The reference task terms of one agent (Sections 3 and 4), derived with sympy from the designed numbers.

Per conjunct j: rho_j (:func:`stlgen.reference.predicates.literal_sympy`), its gradient in the states the agent gets
from its communication neighbours (``sympy.diff``), and the tightened funnel Gamma_j = gamma_j - rho^t_j
(Assumption 5, Example 1). The smooth minima -(1/eta) ln sum exp(-eta v_j) are taken at evaluation time with the
max-shift (the gradient of the smooth minimum is the softmax-weighted sum of the gradients); then
e = (rho_hat - rho_max)/Gamma_psi, eps = ln(-(e + 1)/e) (eq. (transformed error definition)), J = -1/(e(e + 1)),
and the term of the sum in eq. (agent's input): d rho_hat/dx_j J eps / Gamma_psi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import sympy as sp

from stlgen.design.assembly import Design
from stlgen.laws.layout import task_roles
from stlgen.reference.observer import gather
from stlgen.reference.predicates import literal_sympy
from stlgen.sympy_bridge import casadi_to_sympy, lambdify_exact, number

__all__ = ["TaskLaw", "task_law"]


@dataclass(frozen=True)
class TaskLaw:
    """Agent i's task: ``function(t, x_comm, xhat_est) -> (rho_1..rho_p, Gamma_1..Gamma_p, d rho_j/d x_comm row
    by row)`` (the argument layout of ``stlgen.laws.kernels.build_task`` minus the parameter vector) and the numbers
    :meth:`combine` needs."""

    function: Callable
    p: int
    n_comm: int
    rho_max: float
    eta: float
    gather: Callable[[list], list]

    def combine(self, out):
        """(terms, e, rho_hat, Gamma_psi) from the output of :attr:`function`. Outside the funnel (e not in
        (-1, 0)) eps and J are NaN / inf as numpy gives them (callers silence warnings and test e)."""
        p, nc = self.p, self.n_comm
        if p == 1:
            rho_hat, g_psi = out[0], out[1]
            grad = out[2:2 + nc]
        else:
            eta = self.eta
            rho = np.array(out[:p], dtype=float)
            gam = np.array(out[p:2 * p], dtype=float)
            m = rho.min()
            s = np.exp(-eta * (rho - m))          # max-shifted: every exponent <= 0
            total = s.sum()
            rho_hat = float(m - np.log(total) / eta)
            # d smoothmin / d rho_j = softmax weights s_j / sum s
            grad = ((s / total) @ np.array(out[2 * p:2 * p + p * nc], dtype=float).reshape(p, nc)).tolist()
            mg = gam.min()
            g_psi = float(mg - np.log(np.exp(-eta * (gam - mg)).sum()) / eta)
        e = (rho_hat - self.rho_max) / g_psi
        if -1.0 < e < 0.0:
            eps = math.log(-(e + 1.0) / e)
            jac = -1.0 / (e * (e + 1.0))
        else:
            ee = np.float64(e)
            eps = np.log(-(ee + 1.0) / ee)
            jac = -1.0 / (ee * (ee + 1.0))
        scale = jac * eps / g_psi
        return [v * scale for v in grad], e, rho_hat, g_psi


def _tightening(design: Design, tight, t: sp.Symbol) -> sp.Expr:
    """rho^t_j(t) of Assumption 5 (Example 1) from the observer's error bounds delta_r(t)."""
    if tight.kind == "none":
        return sp.Integer(0)
    d = sp.Integer(0)
    for r, wgt in tight.weights:
        b = design.error_bounds[r]
        if b.funnel is not None:
            delta = number(b.scale) * casadi_to_sympy(b.funnel, [[t]])[0][0]
        else:
            ex = sp.exp(-number(b.decay) * t)
            delta = number(b.scale) * sp.sqrt(number(b.quadratic) * ex**2 + number(b.linear) * ex
                                              + number(b.constant))
        d += number(wgt) * delta
    radius = number(tight.radius)
    if tight.kind == "radius_squared":
        return radius**2 - sp.Max(radius - d, 0) ** 2
    if tight.kind == "radius_squared_outside":
        return 2 * radius * d + d**2
    if tight.kind == "lipschitz":
        return d
    raise NotImplementedError(f"tightening kind {tight.kind!r}")


def task_law(design: Design, i: str, lay, n_of) -> TaskLaw:
    """The conjuncts of agent ``i``'s task, their tightened funnels and gradients, lambdified."""
    td = design.tasks[i]
    task = design.problem.required_task(i)
    comm, est = task_roles(design, i)
    t = sp.Symbol("t", real=True)
    states: dict[str, list] = {}
    for a in comm:
        states[a] = [sp.Symbol(f"x_{a}_{c}", real=True) for c in range(n_of[a])]
    for a in est:
        states[a] = [sp.Symbol(f"xhat_{a}_{c}", real=True) for c in range(n_of[a])]
    # the symbols get safe names for lambdify (agent ids may be any text)
    safe: dict[sp.Symbol, sp.Symbol] = {}
    for a in (*comm, *est):
        for s in states[a]:
            safe[s] = sp.Symbol(f"s{len(safe)}", real=True)
    comm_syms = [s for a in comm for s in states[a]]
    rhos, gammas = [], []
    for lit, cd in zip(task.formula.body.literals, td.conjuncts, strict=True):
        rhos.append(literal_sympy(lit, states))
        f = cd.funnel
        gamma = (number(f.gamma0) - number(f.gamma_inf)) * sp.exp(-number(f.decay) * t) + number(f.gamma_inf)
        gammas.append(gamma - _tightening(design, cd.tightening, t))
    grads = [sp.diff(rho, s) for rho in rhos for s in comm_syms]
    exprs = [sp.sympify(e).xreplace(safe) for e in (*rhos, *gammas, *grads)]
    args = [t] + [safe[s] for a in (*comm, *est) for s in states[a]]
    idx: list[int] = []
    for a in comm:
        idx += range(lay.x_offset[a], lay.x_offset[a] + n_of[a])
    for a in est:
        o = lay.estimates[(i, a)]
        idx += range(o, o + n_of[a])
    return TaskLaw(function=lambdify_exact(args, exprs), p=len(rhos), n_comm=len(comm_syms),
                   rho_max=float(td.rho_max), eta=float(td.smoothness), gather=gather(idx))
