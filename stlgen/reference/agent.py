"""The reference input law and plant of one agent, derived with sympy from the problem's dynamics.

- input, eq. (agent's input): u_i = -g_i(x_i)^T sum of the task terms agent i receives; for an agent with
  ``controller: remark`` (the remark after the proof of Theorem 1: g_i square, symmetric, of known sign)
  u_i = -s_i sum of the terms, with s_i derived here again: g_i - g_i^T must simplify to 0 and s_i is the sign
  of the eigenvalues of g_i at the agent's initial state (:mod:`stlgen.design.checks.remark` checks the whole
  hypothesis);
- plant, eq. (agent's dynamic): x_i' = f_i(x_i) + g_i(x_i) u_i + w_i.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import sympy as sp

from stlgen.sympy_bridge import casadi_to_sympy, lambdify_exact

__all__ = ["AgentLaws", "agent_laws"]


@dataclass(frozen=True)
class AgentLaws:
    """``input(x, terms) -> u`` (the ``stlgen.laws.kernels.build_input`` layout: the received terms, n entries per
    source) and ``plant(x, u, w) -> x'`` (``build_plant``)."""

    input: Callable
    plant: Callable
    n_sources: int


def _remark_sign(agent, g: sp.Matrix, x) -> int:
    """s_i of the remark: +1 if g_i is positive definite, -1 if negative definite (at the initial state)."""
    if g.shape[0] != g.shape[1] or sp.simplify(g - g.T) != sp.zeros(*g.shape):
        raise ValueError(f"agent {agent.id}: controller 'remark' needs a square symmetric g, got {g}")
    g0 = np.array(g.subs(dict(zip(x, agent.initial_state, strict=True))).evalf(), dtype=float)
    lam = np.linalg.eigvalsh(g0)
    if not (lam[0] > 0 or lam[-1] < 0):
        raise ValueError(f"agent {agent.id}: controller 'remark' needs a definite g, eigenvalues {lam.tolist()}")
    return 1 if lam[0] > 0 else -1


def agent_laws(agent, k: int, n_sources: int) -> AgentLaws:
    """The laws of ``agent`` (index ``k`` in the layout, used for symbol names) receiving ``n_sources`` terms."""
    n, m = agent.n, agent.m
    x = [sp.Symbol(f"x{k}_{c}", real=True) for c in range(n)]
    f_expr, = casadi_to_sympy(agent.drift, [x])
    g_expr, = casadi_to_sympy(agent.input_matrix, [x])
    if f_expr.shape != (n, 1) or g_expr.shape != (n, m):
        raise ValueError(f"agent {agent.id}: drift {f_expr.shape} / input matrix {g_expr.shape} have the wrong shape")
    terms = [sp.Symbol(f"terms{k}_{s}_{c}", real=True) for s in range(n_sources) for c in range(n)]
    total = sp.Matrix([sp.Add(*[terms[s * n + c] for s in range(n_sources)]) for c in range(n)])
    u_expr = -(g_expr.T * total) if agent.controller != "remark" else -_remark_sign(agent, g_expr, x) * total
    u = [sp.Symbol(f"u{k}_{c}", real=True) for c in range(m)]
    w = [sp.Symbol(f"w{k}_{c}", real=True) for c in range(n)]
    xdot = f_expr + g_expr * sp.Matrix(u) + sp.Matrix(w)
    return AgentLaws(input=lambdify_exact([*x, *terms], list(u_expr)),
                     plant=lambdify_exact([*x, *u, *w], list(xdot)), n_sources=n_sources)
