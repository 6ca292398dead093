"""The reference k-hop prescribed-performance state observer of one agent (Section 2.5, eq. (observer dynamics)),
derived with sympy from the designed numbers.

Per estimated agent r and coordinate c:
  xi = sum_peers (xhat_r^i - xhat_r^l) + sum_relays (xhat_r^i - x_r), rho = (rho0 - rho_inf) e^{-decay t} + rho_inf
  (or the user's prescribed performance function of t), e = xi / rho, eps = ln((1 + e)/(1 - e)),
  J = ln(2/(1 - e^2)) ("printed") or 2/(1 - e^2) ("derivative"), xhat_dot = -J eps / rho.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import sympy as sp

from stlgen.design.assembly import Design
from stlgen.laws.layout import observer_layout
from stlgen.sympy_bridge import casadi_to_sympy, lambdify_exact, number

__all__ = ["ObserverLaw", "observer_law", "gather"]


def gather(idx: Sequence[int]) -> Callable[[list], list]:
    """A function picking the entries ``idx`` of the stacked closed-loop state (a list)."""
    idx = list(idx)
    if not idx:
        return lambda zl: []
    return lambda zl: [zl[k] for k in idx]


@dataclass(frozen=True)
class ObserverLaw:
    """Agent i's observer: ``function(t, xhat, peers' estimates, relayed states) -> [xhat_dot..., e...]``, with the
    argument layout of ``stlgen.laws.kernels.build_observer`` (minus the parameter vector), and where its arguments and
    its derivatives live in the stacked state."""

    function: Callable
    n_hat: int
    gather: Callable[[list], list]
    xhat_offset: int


def _performance(design: Design, i: str, r: str, t: sp.Symbol) -> sp.Expr:
    """rho_r^i(t), the observer's prescribed performance function (Definition 1)."""
    fun = design.observer_funnels[(i, r)]
    if fun.funnel is not None:  # a user-given prescribed performance function of t
        return casadi_to_sympy(fun.funnel, [[t]])[0][0]
    return (number(fun.rho0) - number(fun.rho_inf)) * sp.exp(-number(fun.decay) * t) + number(fun.rho_inf)


def _argument_indices(design: Design, i: str, lay, layout) -> list[int]:
    """z indices of the arguments, in the kernel's order: own estimates, peers' estimates, relayed states."""
    inputs = design.analysis.estimator_inputs
    own_idx: list[int] = []
    peer_idx: list[int] = []
    relay_idx: list[int] = []
    for r, n, _np, _nq in layout:
        o = lay.estimates[(i, r)]
        own_idx += range(o, o + n)
        for peer in inputs[(i, r)].peers:
            o = lay.estimates[(peer, r)]
            peer_idx += range(o, o + n)
        for _relay in inputs[(i, r)].relays:
            o = lay.x_offset[r]
            relay_idx += range(o, o + n)
    return own_idx + peer_idx + relay_idx


def observer_law(design: Design, i: str, lay) -> ObserverLaw:
    """eq. (observer dynamics) of agent ``i`` for every agent it estimates."""
    t = sp.Symbol("t", real=True)
    layout = observer_layout(design, i)
    n_hat = sum(n for _, n, _, _ in layout)
    xhat = [sp.Symbol(f"xhat_{c}", real=True) for c in range(n_hat)]
    peers = [sp.Symbol(f"peer_{c}", real=True) for c in range(sum(n * q for _, n, q, _ in layout))]
    relays = [sp.Symbol(f"relay_{c}", real=True) for c in range(sum(n * q for _, n, _, q in layout))]
    dots, errs = [], []
    oh = op = oq = 0
    for r, n, n_peers, n_relays in layout:
        rho = _performance(design, i, r, t)
        for c in range(n):
            own = xhat[oh + c]
            xi = sp.Add(*[own - peers[op + q * n + c] for q in range(n_peers)],
                        *[own - relays[oq + q * n + c] for q in range(n_relays)])
            e = xi / rho
            eps = sp.log((1 + e) / (1 - e))
            jac = 2 / (1 - e**2) if design.gain == "derivative" else sp.log(2 / (1 - e**2))
            dots.append(-jac * eps / rho)
            errs.append(e)
        oh += n
        op += n * n_peers
        oq += n * n_relays
    return ObserverLaw(function=lambdify_exact([t, *xhat, *peers, *relays], [*dots, *errs]), n_hat=n_hat,
                       gather=gather(_argument_indices(design, i, lay, layout)), xhat_offset=lay.xhat_offset[i])
