"""The margins of the design for a network at one exchange period and one pair of sub-funnel margins
(docs/network.md, sections "Sender speeds" to "(O) the funnels"): each a plain number, normalized so that >= 0 holds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlgen.design.assembly import Design
from stlgen.design.network.bounds import DynamicsBound
from stlgen.design.tightening import tightening_for
from stlgen.problem.network import Network
from stlgen.stl.robustness import form_of


@dataclass(frozen=True)
class Margin:
    """One bound: what it is, the quantity it compares, the room it has, and (room - quantity) / room."""

    kind: str        # "tightening" (T), "funnel" (O), "observer" (O)
    item: str
    quantity: float
    room: float

    @property
    def normalized(self) -> float:
        return (self.room - self.quantity) / self.room if self.room > 0 else -math.inf

    def describe(self) -> str:
        return f"{self.kind} of {self.item}: {self.quantity:.4g} against a room of {self.room:.4g}"


@dataclass(frozen=True)
class Margins:
    period: float
    control_period: float
    mu: float
    mu_observer: float
    ages: dict[tuple[str, str], float]          # (receiver, sender) -> age of the sender's state at the receiver
    speeds: dict[str, float]                    # agent -> v_bar
    input_bounds: dict[str, float]              # agent -> u_bar
    items: tuple[Margin, ...]

    @property
    def worst(self) -> float:
        return min((m.normalized for m in self.items), default=math.inf)

    @property
    def failing(self) -> str:
        m = min(self.items, key=lambda m: m.normalized)
        return m.describe()

    def as_dict(self) -> dict:
        return {
            "exchange_period": self.period, "control_period": self.control_period, "sub_funnel_margin": self.mu,
            "observer_sub_funnel_margin": self.mu_observer,
            "information_ages": [{"receiver": i, "sender": j, "age": a} for (i, j), a in sorted(self.ages.items())],
            "sender_speeds": self.speeds, "input_bounds": self.input_bounds,
            "margins": [{"kind": m.kind, "item": m.item, "quantity": m.quantity, "room": m.room,
                         "normalized": m.normalized} for m in self.items],
        }


def _tighten(kind: str, radius: float, d):
    if kind == "radius_squared":
        return radius**2 - np.maximum(radius - d, 0.0) ** 2
    if kind == "radius_squared_outside":
        return 2.0 * radius * d + d * d
    return d


@dataclass(frozen=True)
class _Speeds:
    """What (T) and (O) read at one exchange period T and control period h: inputs, speeds, estimate speeds."""

    network: Network
    period: float
    control: float
    inputs: "Inputs"
    u_bar: dict[str, float]
    v_bar: dict[str, float]
    estimate: dict[tuple[str, str], float]

    def age(self, i: str, j: str) -> float:
        """Age bound at receiver i of what j sends: T + d + B T of the link, plus h (docs/network.md, (1))."""
        return self.network.age(i, j, self.period) + self.control

    def stale(self, j: str, a: float) -> float:
        """delta(a): how far a value of agent j's state a seconds old is from the truth ((6) hold, (7) model)."""
        if self.network.prediction == "hold":
            return self.v_bar[j] * a
        dyn = self.inputs.dynamics[j]
        c = 2.0 * dyn.input_gain * self.u_bar[j] + self.inputs.disturbance[j]
        lip = dyn.drift_lipschitz + dyn.input_lipschitz * self.u_bar[j]
        return c * a if lip * a < 1e-12 else c * math.expm1(min(lip * a, 700.0)) / lip


def _speeds(design: "Design", network: Network, inputs: "Inputs", kappa: float, kappa_o: float, period: float,
            control: float) -> _Speeds:
    """u_bar (3), v_bar (4) and the estimates' speeds (5) under the sub-funnel hypothesis (H)."""
    problem, an, dyn = design.problem, design.analysis, inputs.dynamics
    u_bar = {}
    for a in problem.agents:
        terms = sum(inputs.gradients.get((s, a.id), 0.0) * kappa / inputs.funnel_min[s]
                    for s in an.term_sources[a.id])
        u_bar[a.id] = terms * (dyn[a.id].input_gain if a.controller == "gradient" else 1.0)
    v_bar = {a: dyn[a].drift + dyn[a].input_gain * u_bar[a] + inputs.disturbance[a] for a in u_bar}
    est = {}
    for (i, r), f in design.observer_funnels.items():
        rho_min = float(np.min(f.value(np.linspace(0.0, max(problem.simulation.t_end, 1e-9), 2001))))
        est[(i, r)] = math.sqrt(problem.agent(r).n) * kappa_o / rho_min
    return _Speeds(network, period, control, inputs, u_bar, v_bar, est)


def _task_margins(design: "Design", sp: _Speeds, mu: float) -> list[Margin]:
    """(T) per conjunct and (O) per task (docs/network.md, sections 4 and 5)."""
    problem, an, inputs, h = design.problem, design.analysis, sp.inputs, sp.control
    c_off, grads, items = sp.network.clock_offset, inputs.gradients, []
    for task in problem.tasks:
        i, td = task.agent, design.tasks[task.agent]
        est = set(an.estimated_in_task[i])
        t = np.linspace(max(td.window[0] - c_off, 0.0), td.window[1], 401)
        for k, lit in enumerate(task.formula.body.literals):
            tight = tightening_for(lit, i, set(form_of(lit).agents), problem)
            d_obs = sum(w * design.error_bounds[a].value(t) for a, w in tight.weights if a in est) if est else 0.0
            d_net = sum(w * (sp.v_bar[who] * h if who == i or who in est else sp.stale(who, sp.age(i, who)))
                        for who, w in tight.weights)
            extra = float(np.max(_tighten(tight.kind, tight.radius, d_obs + d_net)
                                 - _tighten(tight.kind, tight.radius, d_obs + 0.0 * t)))
            extra += inputs.funnel_rate[i] * c_off
            items.append(Margin("tightening (T)", f"conjunct {k + 1} of the task of agent {i} ({lit.text})",
                                extra, td.margin))
        gmin = inputs.funnel_min[i]
        rate = sum(grads[(i, a)] * (sp.estimate[(i, a)] if a in est else sp.v_bar[a])
                   for a in task.formula.body.agents)
        rate = (rate + inputs.funnel_rate[i]) / gmin
        omega = sum(grads[(i, a)] * sp.stale(a, sp.age(i, a)) for a in task.formula.body.agents
                    if a != i and a not in est) / gmin + inputs.funnel_rate[i] * c_off / gmin
        items.append(Margin("funnel motion (O)", f"the task of agent {i}", omega + rate * h, mu))
    return items


def _observer_margins(design: "Design", sp: _Speeds, mu_o: float) -> list[Margin]:
    """(O) per estimator (docs/network.md, section 5, observers)."""
    problem, an, h, items = design.problem, design.analysis, sp.control, []
    grid = np.linspace(0.0, max(problem.simulation.t_end, 1e-9), 2001)
    for (i, r), f in design.observer_funnels.items():
        inp = an.estimator_inputs[(i, r)]
        rho = f.value(grid)
        rho_min, rho_rate = float(np.min(rho)), float(np.max(np.abs(np.diff(rho)) / np.diff(grid))) * 1.1
        delta_xi = (sum(sp.estimate[(p, r)] * sp.age(i, p) for p in inp.peers)
                    + sum(sp.v_bar[r] * (sp.age(i, q) + sp.network.age(q, r, sp.period)) for q in inp.relays))
        xi_rate = ((len(inp.peers) + len(inp.relays)) * sp.estimate[(i, r)]
                   + sum(sp.estimate[(p, r)] for p in inp.peers) + len(inp.relays) * sp.v_bar[r])
        motion = (delta_xi + h * (xi_rate + rho_rate) + rho_rate * sp.network.clock_offset) / rho_min
        items.append(Margin("observer motion (O)", f"agent {i}'s estimate of agent {r}", motion, mu_o))
    return items


def margins(design: "Design", network: Network, inputs: "Inputs", mu: float, mu_o: float, kappa: float,
            kappa_o: float, *, period: float | None = None, control: float | None = None) -> Margins:
    """(T) and (O) at exchange period ``period`` (default the network's) and control period ``control``."""
    T = network.exchange_period if period is None else period
    h = float(network.control_period or T) if control is None else control
    sp = _speeds(design, network, inputs, kappa, kappa_o, T, h)
    ages = {(i, j): sp.age(i, j) for i in design.problem.agent_ids for j in design.analysis.comm_neighbours_excl(i)}
    items = _task_margins(design, sp, mu) + _observer_margins(design, sp, mu_o)
    return Margins(T, h, mu, mu_o, ages, sp.v_bar, sp.u_bar, tuple(items))


@dataclass(frozen=True)
class Inputs:
    """What the margins need from the design, computed once: the agents' dynamics bounds, every task's gradient
    bounds, its tightened funnel's smallest width and largest rate, and the observers' floors."""

    dynamics: dict[str, DynamicsBound]
    gradients: dict[tuple[str, str], float]     # (task agent, agent) -> sup ||d rho / d x_agent||
    funnel_min: dict[str, float]                 # task agent -> min_t Gamma_psi(t)
    funnel_rate: dict[str, float]                # task agent -> max_t |d Gamma_psi / dt|
    disturbance: dict[str, float]                # agent -> sup ||w_agent|| (Assumption 1 (iii))
