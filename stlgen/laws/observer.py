"""The k-hop PPSO of one estimator as a CasADi kernel, per coordinate (the paper's Kronecker extension): consensus
error xi_r^i, normalised e = xi / rho_r^i, transformed eps = ln((1 + e) / (1 - e)) and the gain J (eq. (observer
dynamics))."""
from __future__ import annotations

import casadi as ca

from stlgen.design.assembly import Design
from stlgen.laws.kernel import Kernel
from stlgen.laws.layout import _key


def observer_gain(e, gain: str):
    """J(e): the paper's printed ln(2/(1-e^2)) or the derivative of eps, 2/(1-e^2) (docs/numerics.md)."""
    if gain == "derivative":
        return 2.0 / (1.0 - e * e)
    return ca.log(2.0 / (1.0 - e * e))


def observer_coordinate(xi, rho, gain: str):
    """One coordinate of eq. (observer dynamics) from its consensus error xi_r^i and funnel rho_r^i(t):
    e = xi / rho, eps = ln((1 + e) / (1 - e)), x_hat' = -J(e) eps / rho. Returns (x_hat', e)."""
    e = xi / rho
    eps = ca.log((1.0 + e) / (1.0 - e))
    jac = observer_gain(e, gain)
    return -jac * eps / rho, e


def observer_coordinate_function(gain: str) -> ca.Function:
    """:func:`observer_coordinate` as a function, (xi, rho) -> (x_hat', e): the same for every coordinate of every
    estimator, so the simulation evaluates all of them as the lanes of one kernel."""
    xi, rho = ca.SX.sym("xi"), ca.SX.sym("rho")
    dot, e = observer_coordinate(xi, rho, gain)
    return ca.Function("observer_coordinate", [xi, rho], [dot, e], ["xi", "rho"], ["xhat_dot", "observer_error"],
                       {"cse": True})


def _serial(f) -> str | None:
    return None if f is None else f.serialize()


def observer_funnels_of(design: Design, i: str) -> tuple:
    """The user-given funnel function (or None: exponential) of each agent i estimates, in layout order."""
    return tuple(design.observer_funnels[(i, r)].funnel for r in design.analysis.estimates[i])


def build_observer(layout, gain: str, funnels: tuple = ()) -> Kernel:
    n_hat = sum(n for _, n, _, _ in layout)
    n_peer = sum(n * p for _, n, p, _ in layout)
    n_relay = sum(n * q for _, n, _, q in layout)
    t = ca.SX.sym("t")
    xhat = ca.SX.sym("xhat", n_hat)
    peers = ca.SX.sym("peer_estimates", n_peer)
    relays = ca.SX.sym("relayed_states", n_relay)
    par = ca.SX.sym("p", 3 * len(layout))
    rhos = []
    for k in range(len(layout)):
        rho0, rho_inf, decay = par[3 * k], par[3 * k + 1], par[3 * k + 2]
        custom = funnels[k] if funnels else None
        if custom is not None:
            rhos.append(custom(t))                                     # a user-given rho_r^i(t)
        else:
            rhos.append((rho0 - rho_inf) * ca.exp(-decay * t) + rho_inf)  # rho_r^i(t)
    rho_of_t = ca.SX.sym("rho", len(layout))
    dots, errs = [], []
    oh = op = oq = 0
    for k, (_r, n, np_, nq) in enumerate(layout):
        rho = rho_of_t[k]
        own = xhat[oh:oh + n]
        xi = ca.SX.zeros(n)                                            # xi_r^i, per coordinate
        for peer in range(np_):
            xi += own - peers[op + peer * n: op + (peer + 1) * n]
        for q in range(nq):
            xi += own - relays[oq + q * n: oq + (q + 1) * n]
        dot, e = observer_coordinate(xi, rho, gain)
        dots.append(dot)
        errs.append(e)
        oh += n
        op += n * np_
        oq += n * nq
    time_f = ca.Function("observer_time", [t, par], [ca.vertcat(*rhos) if rhos else ca.SX(0, 1)], ["t", "p"],
                         ["rho"], {"cse": True})
    stage_f = ca.Function(
        "observer_stage", [rho_of_t, xhat, peers, relays],
        [ca.vertcat(*dots) if dots else ca.SX(0, 1), ca.vertcat(*errs) if errs else ca.SX(0, 1)],
        ["rho", "xhat", "peer_estimates", "relayed_states"], ["xhat_dot", "observer_error"], {"cse": True})
    f = ca.Function(
        "observer", [t, xhat, peers, relays, par], stage_f.call([time_f(t, par), xhat, peers, relays]),
        ["t", "xhat", "peer_estimates", "relayed_states", "p"], ["xhat_dot", "observer_error"],
        {"cse": True})
    shape = tuple((n, p, q) for _r, n, p, q in layout)
    return Kernel("observer", _key("observer", shape, gain, tuple(_serial(c) for c in funnels)), f, 3 * len(layout),
                  time_f, stage_f)
