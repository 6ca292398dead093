"""The design's numbers derived a second time, from the problem alone (the reference path of the design stage).

Nothing here imports :mod:`stlgen.design.assembly` or :mod:`stlgen.analysis.graphs`; the only thing read from a produced
design is
the observer funnels rho_r^i(t) themselves (the functions the observers run), to bound what they guarantee.

- k (eq. (selection of the parameter k)), the k-hop estimators of an agent r and M_r = L_r + H_r (text after
  eq. (observer dynamics)), with lambda_min(M_r) by ``numpy.linalg.eigvalsh``;
- delta_r(t): the stacked consensus error is xi_{r,c} = M_r x_tilde_{r,c} per coordinate c, so the funnels
  |xi_{r,c}^i| < rho_r^i give ||x_tilde_{r,c}|| <= ||rho_r|| / lambda_min(M_r) and, over the n_r coordinates,
  ||x_tilde_r^i|| <= sqrt(n_r) ||rho_r(t)|| / lambda_min(M_r);
- the smallest sound tightening rho^t of each literal form (Assumption 5, Example 1), see :func:`sound_tightening`;
- rho^opt (Section 4, before Assumption 8) in closed form, or by a multistart quasi-Newton search with scipy
  (a different method from the production solver).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import networkx as nx
import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp

from stlgen.reference.predicates import twin
from stlgen.stl.syntax import Negation

#: values of rho^opt above this are reported as unbounded (+inf)
UNBOUNDED = 1e6


def predicate_value(form, states: Mapping[str, np.ndarray]) -> float:
    """P(x) of one predicate form at one point, exact norms (Section 2.1; the reference's reading of the form)."""
    return twin(form).value(form, states)


def literal_value(literal, states) -> float:
    """rho of a literal: P, or -P for a negated predicate."""
    if isinstance(literal, Negation):
        return -predicate_value(literal.predicate.form, states)
    return predicate_value(literal.form, states)


def smooth_min(values, eta: float, axis: int = 0):
    """-(1/eta) ln sum_j exp(-eta v_j) (Section 2.1), by scipy's logsumexp."""
    return -logsumexp(-eta * np.asarray(values, float), axis=axis) / eta


@dataclass(frozen=True)
class Coupling:
    """The estimators of agent r and M_r = L_r + H_r with its smallest eigenvalue."""

    estimated: str
    estimators: tuple[str, ...]
    matrix: np.ndarray
    lambda_min: float


def estimated_agents(problem, owner: str, agents) -> tuple[str, ...]:
    """Agents of ``agents`` that the owner of a task must estimate: N_i^T minus N_i^C (and minus i)."""
    heard = {owner} | {v for e in problem.communication for v in e if owner in e}
    return tuple(a for a in agents if a not in heard)


def couplings(problem) -> dict[str, Coupling]:
    """k, the k-hop estimators (distance 2..k) of every agent that is estimated, and M_r (Section 2.5)."""
    g = nx.Graph()
    g.add_nodes_from(problem.agent_ids)
    g.add_edges_from(problem.communication)
    pairs = [(t.agent, r) for t in problem.tasks for r in estimated_agents(problem, t.agent, t.formula.body.agents)]
    k = max((nx.shortest_path_length(g, i, r) for i, r in pairs if nx.has_path(g, i, r)), default=1)
    needed = {r for _i, r in pairs}
    scope_all = problem.design.observer_scope == "all"
    out = {}
    for r in problem.agent_ids:
        if not (scope_all or r in needed):
            continue
        dist = nx.single_source_shortest_path_length(g, r, cutoff=k)
        ests = tuple(i for i in problem.agent_ids if dist.get(i, -1) >= 2)
        if not ests:
            continue
        lap = nx.laplacian_matrix(g.subgraph(ests), nodelist=list(ests)).toarray().astype(float)
        h = np.diag([float(len(set(g[i]) & set(g[r]))) for i in ests])
        m = lap + h
        out[r] = Coupling(r, ests, m, float(np.linalg.eigvalsh(m)[0]))
    return out


def funnel_value(funnel, t) -> np.ndarray:
    """rho_r^i(t) from the funnel's own numbers: (rho0 - rho_inf) e^{-decay t} + rho_inf, or its custom function."""
    t = np.atleast_1d(np.asarray(t, float))
    if getattr(funnel, "funnel", None) is not None:
        return np.array([float(funnel.funnel(tk)) for tk in t])
    return (funnel.rho0 - funnel.rho_inf) * np.exp(-funnel.decay * t) + funnel.rho_inf


def error_bound(problem, coupling: Coupling, funnels: Mapping[tuple[str, str], object], t) -> np.ndarray:
    """delta_r(t) = sqrt(n_r) ||rho_r(t)|| / lambda_min(M_r), rho_r the funnels of r's estimators."""
    rho = np.array([funnel_value(funnels[(i, coupling.estimated)], t) for i in coupling.estimators])
    n_r = problem.agent(coupling.estimated).n
    return math.sqrt(n_r) * np.sqrt(np.sum(rho * rho, axis=0)) / coupling.lambda_min


def tightening_weights(literal, estimated) -> tuple[tuple[str, float], ...] | None:
    """||dP/dx_r|| bound per estimated agent r of the literal: 1 for norms (triangle inequality), ||a_r|| for
    half-spaces, the Lipschitz constant for general predicates; None when no bound is known."""
    form = literal.predicate.form if isinstance(literal, Negation) else literal.form
    used = [a for a in form.agents if a in estimated]
    weights = [twin(form).weight(form, a) for a in used]
    if any(w is None for w in weights):
        return None
    return tuple((a, float(w)) for a, w in zip(used, weights, strict=True) if w is not None)


def sound_tightening(literal, d: np.ndarray) -> np.ndarray:
    """The smallest rho^t(t) with rho_hat - rho^t > 0 => rho > 0 for every error inside the bound d(t) (Assumption 5).

    d is the worst change of the predicate's argument: ||z - z_hat|| <= d with z = x - c (ball) or x_a - x_b - off
    (relative ball); for Lipschitz forms d already carries the weights. With s = ||z_hat|| and R^2 = bound:
    - squared ball R^2 - ||z||^2: the worst z has ||z|| = s + d, so rho > 0 needs s < R - d, i.e.
      rho_hat = R^2 - s^2 > R^2 - (R - d)^2 = 2 R d - d^2 (Example 1); for d >= R nothing is safe: R^2;
    - negated squared ball ||z||^2 - R^2: the worst ||z|| = s - d, rho > 0 needs s > R + d, i.e.
      rho_hat > (R + d)^2 - R^2 = 2 R d + d^2;
    - every other form (norms, half-spaces, general): |rho - rho_hat| <= d (weighted), rho^t = d.
    """
    form = literal.predicate.form if isinstance(literal, Negation) else literal.form
    d = np.asarray(d, float)
    radius = twin(form).squared_radius(form)
    if radius is not None:
        if isinstance(literal, Negation):
            return 2.0 * radius * d + d * d
        return np.where(d < radius, 2.0 * radius * d - d * d, radius * radius)
    return d


def _closed_form_optimum(literal) -> float | None:
    if isinstance(literal, Negation):
        return math.inf              # -bound + ||z||^q and -(b - a.x) are unbounded above
    return twin(literal.form).supremum(literal.form)


def closed_form_sup(literal) -> float | None:
    """sup of one literal's robustness in closed form (+inf unbounded), None when unknown."""
    return _closed_form_optimum(literal)


def optimum(problem, literals, eta: float, starts=(), seed: int = 0) -> tuple[float, str]:
    """rho^opt = sup_x of the (smooth, for p > 1) robustness; returns (value, method)."""
    if len(literals) == 1:
        closed = _closed_form_optimum(literals[0])
        if closed is not None:
            return closed, "closed form"
    agents = []
    for lit in literals:
        agents += [a for a in lit.agents if a not in agents]
    sizes = [problem.agent(a).n for a in agents]
    cut = np.cumsum([0] + sizes)

    def negative(z):
        states = {a: z[cut[k]:cut[k + 1]] for k, a in enumerate(agents)}
        return -float(smooth_min([literal_value(lit, states) for lit in literals], eta))

    rng = np.random.default_rng(seed)
    x0s = [np.concatenate([np.asarray(problem.agent(a).initial_state, float) for a in agents]), *starts]
    x0s += [x0s[0] + rng.normal(scale=1.0 + np.abs(x0s[0])) for _ in range(4)]
    found = [minimize(negative, x0, method="BFGS", options={"gtol": 1e-10, "maxiter": 2000}) for x0 in x0s]
    best = min(found, key=lambda res: res.fun)
    if -best.fun > UNBOUNDED:
        return math.inf, "multistart BFGS + Nelder-Mead (unbounded)"
    polish = minimize(negative, best.x, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12,
                                                                         "maxiter": 4000})
    value = max(-best.fun, -polish.fun)
    return (math.inf, "multistart BFGS + Nelder-Mead (unbounded)") if value > UNBOUNDED else (
        value, "multistart BFGS + Nelder-Mead")
