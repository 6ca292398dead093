"""The design for a network (docs/network.md): what the information age tau = T + d + B T (period, delay, burst)
does to the certified loop of the paper, bounded from what the funnels imply, and the longest exchange period at
which those bounds still fit.

With every evaluated normalized error inside a sub-funnel (e^psi in [-1 + mu, -mu], observer |e| <= 1 - mu_o), the
task terms of eq. (agent's input) and the estimate speeds of eq. (observer dynamics) are bounded, so each sender's
speed is (docs/network.md, "Sender speeds"); a remote value of age a is then within delta(a) of the truth (hold:
v a; model: the Gronwall bound of the prediction), which is a bounded perturbation:

- (T) of the task robustness: Example 1's tightening of every conjunct by the perturbation of its agents must fit
  in the margin r the design left (Assumption 8's room);
- (O) of the funnels: the computed normalized error differs from the one with current values by omega, and moves
  by at most E h over a control period; omega + E h must fit in the sub-funnel margin mu (tasks) and the
  consensus-error perturbation in mu_o rho_inf (observers).

(T) and (O) are derived; the dominance half of the inter-sample argument (D) is not, so this stage never certifies
a network: it reports the margins, the failing quantity, and the longest period at which (T) and (O) hold (an upper
bound on any period this certificate could give).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlgen.design.assembly import Design
from stlgen.design.checks.existence import RegionIndex
from stlgen.design.network.bounds import dynamics_bound, task_gradient
from stlgen.design.network.margins import Inputs, Margins, margins
from stlgen.problem.network import Network

#: the sub-funnel margins tried (tasks mu, observers mu_o): the co-designed free parameter of docs/network.md
SUB_FUNNEL_MARGINS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.45)
#: the dominance half of the inter-sample argument, which no derivation covers yet
NOT_DERIVED = ("the dominance half (D) of the inter-sample argument (docs/network.md, \"What is not derived\") has "
               "no derivation yet, so no network is certified")


def control_gain(mu: float) -> float:
    """max |J(e) eps(e)| over e in [-1 + mu, -mu] (eq. (transformed erro definition)): J = -1/(e(e+1)),
    eps = ln(-(e+1)/e); largest at the ends, ln((1 - mu)/mu) / (mu (1 - mu))."""
    return math.log((1 - mu) / mu) / (mu * (1 - mu))


def observer_gain(mu: float, gain: str) -> float:
    """max |J(e) eps(e)| over |e| <= 1 - mu (eq. (observer dynamics)): eps = ln((1+e)/(1-e)), J the derivative
    2/(1-e^2) or the printed ln(2/(1-e^2)); at |e| = 1 - mu, 1 - e^2 = mu (2 - mu)."""
    q = mu * (2 - mu)
    j = 2.0 / q if gain == "derivative" else math.log(2.0 / q)
    return j * math.log((2 - mu) / mu)


def design_inputs(design: Design) -> Inputs:
    problem, an = design.problem, design.analysis
    index = RegionIndex(problem)
    dyn = {a.id: dynamics_bound(problem, a, index) for a in problem.agents}
    bounds = design.error_bounds
    spread = {r: float(b.value(0.0)) for r, b in bounds.items()}
    boxes = {}
    for a, d in dyn.items():
        pad = spread.get(a, 0.0)
        boxes[a] = (np.array(d.box.lower) - pad, np.array(d.box.upper) + pad)
    grads, fmin, frate = {}, {}, {}
    horizon = max(problem.simulation.t_end, 1e-9)
    t = np.concatenate([np.linspace(0.0, horizon, 4001), [10 * horizon + 10, 1e6]])
    for task in problem.tasks:
        for a in task.formula.body.agents:
            grads[(task.agent, a)] = task_gradient(task, a, boxes)
        gam = np.asarray(design.tasks[task.agent].tightened_funnel(t, bounds), dtype=float)
        fmin[task.agent] = float(gam.min())
        rate = np.abs(np.diff(gam[:4001])) / np.diff(t[:4001])
        frate[task.agent] = float(rate.max()) * 1.1 if rate.size else 0.0  # a chord's slope; 10 % for the grid
    w = {a.id: problem.disturbance.bound * math.sqrt(a.n) for a in problem.agents}
    del an
    return Inputs(dyn, grads, fmin, frate, w)


@dataclass(frozen=True)
class NetworkDesign:
    """The margins at the spec's network (best sub-funnel margins), the longest period at which (T) and (O) hold,
    and why the network is not certified."""

    network: Network
    inputs: Inputs
    margins: Margins
    max_period_bound: float
    bound_margins: tuple[float, float] | None
    ideal_period_bound: float | None  # the same bound on an ideal network (d = 0, no losses, h = T), when it differs
    certified: bool
    reason: str

    def as_dict(self) -> dict:
        return {
            "network": self.network.as_dict(),
            "certified": self.certified,
            "max_exchange_period": None if not self.certified else self.network.exchange_period,
            "max_exchange_period_bound": self.max_period_bound,
            "max_exchange_period_bound_meaning": "the longest exchange period (same delay, bursts, control period) "
            "at which the derived halves (T) and (O) of docs/network.md hold; an upper bound of what this "
            "certificate could give",
            "sub_funnel_margins_at_bound": None if self.bound_margins is None else list(self.bound_margins),
            "max_exchange_period_bound_ideal_network": self.ideal_period_bound,
            "reason": self.reason,
            **self.margins.as_dict(),
        }


def network_design(design: Design, network: Network, inputs: Inputs | None = None) -> NetworkDesign:
    """The design for ``network`` (docs/network.md): margins at the best sub-funnel margins, the period bound."""
    inputs = design_inputs(design) if inputs is None else inputs
    best = max((margins(design, network, inputs, mu, mo, control_gain(mu), observer_gain(mo, design.gain))
                for mu in SUB_FUNNEL_MARGINS for mo in SUB_FUNNEL_MARGINS), key=lambda m: m.worst)
    period, at = max_period_bound(design, network, inputs)
    ideal = None
    if period == 0.0 and (network.delay > 0 or network.burst or network.links or network.clock_offset > 0
                          or network.control_period != network.exchange_period):
        ideal = max_period_bound(design, Network(exchange_period=network.exchange_period), inputs)[0]
    if best.worst < 0:
        held = f"T = {period:.3g} s" if period > 0 else "no period at this delay and control period"
        if ideal is not None:
            held += (f" (on an ideal network, d = 0, no losses, h = T: up to T = {ideal:.3g} s)" if ideal > 0
                     else " nor on an ideal network")
        reason = (f"at T = {network.exchange_period:g} s the bound {best.failing} fails; (T) and (O) hold up to "
                  f"{held}; and {NOT_DERIVED}")
    else:
        reason = "(T) and (O) hold at this network, but " + NOT_DERIVED
    return NetworkDesign(network, inputs, best, period, at, ideal, False, reason)


def _fits(design, network, inputs, period: float, mu: float, mo: float) -> bool:
    h = min(float(network.control_period or period), period)
    return margins(design, network, inputs, mu, mo, control_gain(mu), observer_gain(mo, design.gain),
                   period=period, control=h).worst >= 0


def max_period_bound(design: Design, network: Network, inputs: Inputs) -> tuple[float, tuple[float, float] | None]:
    """The largest exchange period at which (T) and (O) hold for some sub-funnel margins, by bisection in
    log(T) (every margin decreases with T: ages grow with T), with the control period min(h, T)."""
    h = float(network.control_period or network.exchange_period)
    best, at = 0.0, None
    for mu in SUB_FUNNEL_MARGINS:
        for mo in SUB_FUNNEL_MARGINS:
            lo = h * 1e-6
            if not _fits(design, network, inputs, lo, mu, mo):
                continue
            hi = max(lo * 2, 10.0)
            if _fits(design, network, inputs, hi, mu, mo):
                return hi, (mu, mo)
            for _ in range(40):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if _fits(design, network, inputs, mid, mu, mo) else (lo, mid)
            if lo > best:
                best, at = lo, (mu, mo)
    return best, at
