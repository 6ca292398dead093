"""An independent re-derivation of the design for a network (docs/network.md), from the problem, the network and
the designed numbers alone; it never imports the design's derivation (:mod:`stlgen.design.network`).

Re-derived here: the information ages (from G_C and the network: T + d + B T per link, plus the control period h),
the largest |J eps| inside a sub-funnel (numerically, on a grid of e, not from the closed form), the gradient
bounds of every conjunct (sampled at the corners of the boxes, where a convex norm is largest), the smallest width
and largest rate of every tightened funnel (from gamma's and rho^t's own numbers), the error bounds delta_r(t),
Example 1's tightening (:func:`stlgen.reference.bounds.sound_tightening`), and from them every margin of (T) and
(O). Taken from the design as given numbers: the boxes and the dynamics sups over them, which this check only
confirms as upper bounds of its own samples of f and g (sympy, random points of the box).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
import sympy as sp

from stlgen.problem.network import Network
from stlgen.reference import bounds as rb
from stlgen.reference.predicates import twin
from stlgen.stl.syntax import Negation
from stlgen.sympy_bridge import casadi_to_sympy, lambdify_exact

#: e grid of the numerical max of |J eps| (its ends are the sub-funnel's edges)
E_SAMPLES = 20001


def control_gain(mu: float) -> float:
    """max |J eps| over [-1 + mu, -mu] on a grid: J = -1/(e(e+1)), eps = ln(-(e+1)/e)."""
    e = np.linspace(-1 + mu, -mu, E_SAMPLES)
    return float(np.max(np.abs(-1.0 / (e * (e + 1)) * np.log(-(e + 1) / e))))


def observer_gain(mu: float, gain: str) -> float:
    """max |J eps| over |e| <= 1 - mu on a grid; J = 2/(1-e^2) (derivative) or ln(2/(1-e^2)) (printed)."""
    e = np.linspace(-(1 - mu), 1 - mu, E_SAMPLES)
    j = 2.0 / (1 - e * e) if gain == "derivative" else np.log(2.0 / (1 - e * e))
    return float(np.max(np.abs(j * np.log((1 + e) / (1 - e)))))


def ages(problem, network, period: float, control: float) -> dict[tuple[str, str], float]:
    """(receiver, sender) -> age bound of the sender's state: (1 + B) T + d of the link, plus h."""
    out = {}
    for a, b in problem.communication:
        link = network.link(a, b)
        age = (1 + link.burst) * period + link.delay + control
        out[(a, b)] = out[(b, a)] = age
    return out


def conjunct_gradient(literal, agent: str, boxes) -> float:
    """sup of ||d P / d x_agent|| over the corners of the boxes of the literal's agents (numpy, closed-form P)."""
    form = literal.predicate.form if isinstance(literal, Negation) else literal.form
    if agent not in form.agents:
        return 0.0
    return twin(form).gradient(form, agent, boxes)


def dynamics_samples(agent, box, samples: int = 3000, seed: int = 1) -> tuple[float, float]:
    """max ||f|| and max ||g||_2 on random points of the box (sympy from the CasADi functions, then numpy)."""
    x = sp.symbols(f"x0:{agent.n}")
    (f,) = casadi_to_sympy(agent.drift, [x])
    (g,) = casadi_to_sympy(agent.input_matrix, [x])
    lo, hi = np.array(box.lower), np.array(box.upper)
    pts = lo + (hi - lo) * np.random.default_rng(seed).random((samples, agent.n))
    fn, gn = lambdify_exact(x, list(f)), lambdify_exact(x, list(g))
    fv = np.array([np.linalg.norm(np.array(fn(*p), float)) for p in pts])
    gv = np.array([np.linalg.norm(np.array(gn(*p), float).reshape(agent.n, agent.m), 2) for p in pts])
    return float(fv.max()), float(gv.max())


@dataclass(frozen=True)
class NetworkCheck:
    """The re-derived margins (kind, item) -> normalized margin, and the failures of the comparison with the design."""

    margins: dict[tuple[str, str], float]
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures


def funnel_extremes(design, owner: str) -> tuple[float, float]:
    """min_t Gamma_psi(t) and max |d Gamma_psi / dt| from gamma's and rho^t's own numbers (stlgen.reference.bounds)."""
    problem, td = design.problem, design.tasks[owner]
    horizon = max(problem.simulation.t_end, 1e-9)
    t = np.concatenate([np.linspace(0.0, horizon, 4001), [10 * horizon + 10, 1e6]])
    cps = rb.couplings(problem)
    deltas = {r: rb.error_bound(problem, c, design.observer_funnels, t) for r, c in cps.items()}
    rows = []
    for lit, c in zip(problem.task_of(owner).formula.body.literals, td.conjuncts, strict=True):
        gamma = (c.funnel.gamma0 - c.funnel.gamma_inf) * np.exp(-c.funnel.decay * t) + c.funnel.gamma_inf
        est = rb.estimated_agents(problem, owner, (lit.predicate.form if isinstance(lit, Negation)
                                                   else lit.form).agents)
        weights = rb.tightening_weights(lit, est) or ()
        d = sum((w * deltas[r] for r, w in weights), np.zeros_like(t))
        rows.append(gamma - rb.sound_tightening(lit, d))
    big = rb.smooth_min(np.array(rows), td.smoothness) if len(rows) > 1 else rows[0]
    rate = np.abs(np.diff(big[:4001])) / np.diff(t[:4001])
    return float(big.min()), float(rate.max()) * 1.1


def _graph(problem):
    g = nx.Graph()
    g.add_nodes_from(problem.agent_ids)
    g.add_edges_from(problem.communication)
    return g


@dataclass(frozen=True)
class _Quantities:
    """The re-derived numbers every margin reads (docs/network.md, sections 1-3)."""

    network: Network
    h: float
    age: dict
    grad: dict
    extremes: dict
    u_bar: dict
    v_bar: dict
    w_bar: dict
    rho_min: dict
    rho_rate: dict
    est_speed: dict
    sups: dict
    graph: nx.Graph

    def stale(self, j, a):
        if self.network.prediction == "hold":
            return self.v_bar[j] * a
        c = 2.0 * self.sups[j][2] * self.u_bar[j] + self.w_bar[j]
        lip = self.sups[j][3] + self.sups[j][4] * self.u_bar[j]
        return c * a if lip * a < 1e-12 else c * (math.exp(min(lip * a, 700.0)) - 1.0) / lip


def _quantities(design, network, sups, mu: float, mu_o: float, T: float, h: float) -> _Quantities:
    problem = design.problem
    age = ages(problem, network, T, h)
    kappa, kappa_o = control_gain(mu), observer_gain(mu_o, design.gain)
    cps = rb.couplings(problem)
    horizon = max(problem.simulation.t_end, 1e-9)
    spread = {r: float(rb.error_bound(problem, c, design.observer_funnels, [0.0])[0]) for r, c in cps.items()}
    boxes = {a: (np.array(s[0].lower) - spread.get(a, 0.0), np.array(s[0].upper) + spread.get(a, 0.0))
             for a, s in sups.items()}
    extremes = {t.agent: funnel_extremes(design, t.agent) for t in problem.tasks}
    grad = {}
    for task in problem.tasks:
        for a in task.formula.body.agents:
            grad[(task.agent, a)] = max(conjunct_gradient(lit, a, boxes) for lit in task.formula.body.literals)
    g = _graph(problem)
    heard = {i: {i} | set(g[i]) for i in problem.agent_ids}
    w_bar = {a.id: problem.disturbance.bound * math.sqrt(a.n) for a in problem.agents}
    u_bar = {}
    for a in problem.agents:
        # the tasks whose terms agent a applies: its own, and those of communicating task owners that use x_a
        src = [t.agent for t in problem.tasks if a.id in t.formula.body.agents and a.id in heard[t.agent]]
        s = sum(grad[(o, a.id)] * kappa / extremes[o][0] for o in src)
        u_bar[a.id] = s * (sups[a.id][2] if a.controller == "gradient" else 1.0)
    v_bar = {a: sups[a][1] + sups[a][2] * u_bar[a] + w_bar[a] for a in u_bar}
    grid = np.linspace(0.0, horizon, 2001)
    rho_min, rho_rate, est_speed = {}, {}, {}
    for (i, r), f in design.observer_funnels.items():
        rho = rb.funnel_value(f, grid)
        rho_min[(i, r)] = float(rho.min())
        rho_rate[(i, r)] = float(np.max(np.abs(np.diff(rho)) / np.diff(grid))) * 1.1
        est_speed[(i, r)] = math.sqrt(problem.agent(r).n) * kappa_o / rho_min[(i, r)]

    return _Quantities(network, h, age, grad, extremes, u_bar, v_bar, w_bar, rho_min, rho_rate, est_speed, sups, g)


def _task_rows(design, q: _Quantities, mu: float) -> dict[tuple[str, str], float]:
    problem, h, age, grad, v_bar, est_speed = design.problem, q.h, q.age, q.grad, q.v_bar, q.est_speed
    cps = rb.couplings(problem)
    stale = q.stale
    out = {}
    c_off = q.network.clock_offset
    for task in problem.tasks:
        i, td = task.agent, design.tasks[task.agent]
        est = set(rb.estimated_agents(problem, i, task.formula.body.agents))
        t = np.linspace(max(td.window[0] - c_off, 0.0), td.window[1], 401)
        delta = {r: rb.error_bound(problem, cps[r], design.observer_funnels, t) for r in est}
        gmin, grate = q.extremes[i]
        for k, lit in enumerate(task.formula.body.literals):
            form = lit.predicate.form if isinstance(lit, Negation) else lit.form
            weights = rb.tightening_weights(lit, set(form.agents)) or ()
            d_obs = sum((w * delta[a] for a, w in weights if a in est), np.zeros_like(t))
            d_net = sum(w * (v_bar[a] * h if a == i or a in est else stale(a, age[(i, a)])) for a, w in weights)
            extra = float(np.max(rb.sound_tightening(lit, d_obs + d_net) - rb.sound_tightening(lit, d_obs)))
            extra += grate * c_off
            out[("tightening (T)", f"conjunct {k + 1} of the task of agent {i} ({lit.text})")] = \
                (td.margin - extra) / td.margin
        rate = sum(grad[(i, a)] * (est_speed[(i, a)] if a in est else v_bar[a]) for a in task.formula.body.agents)
        rate = (rate + grate) / gmin
        omega = sum(grad[(i, a)] * stale(a, age[(i, a)]) for a in task.formula.body.agents
                    if a != i and a not in est) / gmin + grate * c_off / gmin
        out[("funnel motion (O)", f"the task of agent {i}")] = (mu - omega - rate * h) / mu
    return out


def _observer_rows(design, q: _Quantities, mu_o: float) -> dict[tuple[str, str], float]:
    h, age, v_bar, est_speed, g = q.h, q.age, q.v_bar, q.est_speed, q.graph
    rho_min, rho_rate, c_off, out = q.rho_min, q.rho_rate, q.network.clock_offset, {}
    for (i, r) in design.observer_funnels:
        peers = [p for p in g[i] if (p, r) in design.observer_funnels]
        relays = [q for q in g[i] if r in g[q]]
        delta_xi = (sum(est_speed[(p, r)] * age[(i, p)] for p in peers)
                    + sum(v_bar[r] * (age[(i, q)] + age[(q, r)] - h) for q in relays))
        xi_rate = ((len(peers) + len(relays)) * est_speed[(i, r)] + sum(est_speed[(p, r)] for p in peers)
                   + len(relays) * v_bar[r])
        motion = (delta_xi + h * (xi_rate + rho_rate[(i, r)]) + rho_rate[(i, r)] * c_off) / rho_min[(i, r)]
        out[("observer motion (O)", f"agent {i}'s estimate of agent {r}")] = (mu_o - motion) / mu_o
    return out




def reference_margins(design, network, sups, mu: float, mu_o: float, period: float | None = None,
                      control: float | None = None) -> dict[tuple[str, str], float]:
    """Every margin of (T) and (O), normalized ((room - quantity) / room), re-derived. ``sups``: agent ->
    (box, sup ||f||, sup ||g||, Lipschitz of f, Lipschitz of vec g), the design's numbers."""
    T = network.exchange_period if period is None else period
    h = float(network.control_period or T) if control is None else control
    q = _quantities(design, network, sups, mu, mu_o, T, h)
    return {**_task_rows(design, q, mu), **_observer_rows(design, q, mu_o)}


def check_network(design, network_design, samples: int = 3000, rtol: float = 1e-6) -> NetworkCheck:
    """Re-derive every margin at the design's chosen sub-funnel margins and compare; confirm the design's sups of
    ||f|| and ||g|| are not below this check's own samples of them."""
    problem, m = design.problem, network_design.margins
    dyn = network_design.inputs.dynamics
    sups = {a: (d.box, d.drift, d.input_gain, d.drift_lipschitz, d.input_lipschitz) for a, d in dyn.items()}
    failures = []
    for a in problem.agents:
        f_max, g_max = dynamics_samples(a, dyn[a.id].box, samples)
        if f_max > dyn[a.id].drift or g_max > dyn[a.id].input_gain:
            failures.append(f"agent {a.id}: sampled sup ||f|| = {f_max:.6g}, ||g|| = {g_max:.6g} exceed the "
                            f"design's {dyn[a.id].drift:.6g}, {dyn[a.id].input_gain:.6g}")
    ref = reference_margins(design, network_design.network, sups, m.mu, m.mu_observer)
    mine = {(x.kind, x.item): x.normalized for x in m.items}
    if set(ref) != set(mine):
        failures.append(f"margins differ in what they bound: {sorted(set(ref) ^ set(mine))}")
    for key in sorted(set(ref) & set(mine)):
        a, b = ref[key], mine[key]
        if not math.isclose(a, b, rel_tol=rtol, abs_tol=rtol):
            failures.append(f"{key[0]} of {key[1]}: re-derived {a:.9g}, design {b:.9g}")
    return NetworkCheck(ref, tuple(failures))
