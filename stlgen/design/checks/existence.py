"""Assumption 1 of the paper (Section 2.2, after eq. (agent's dynamic)), checked on the agents' dynamics:

(i) f_i and g_i locally Lipschitz; (ii) g_i(x_i) g_i(x_i)^T positive definite for all x_i; (iii) w_i continuous and
uniformly bounded.

(i) is read off the CasADi expression: every primitive of the spec grammar is smooth (C^1) or Lipschitz (abs,
min, max) except the discontinuous ones (sign, floor, ceil, fmod), which fail, and the roots and real powers
(sqrt, pow), which are not Lipschitz where their argument vanishes and are reported as such (not refused).
(ii) is checked over where the funnels can take each agent (:mod:`stlgen.design.funnel_region`). It is exact where the
form allows it: n_i > m_i means rank g_i g_i^T <= m_i < n_i everywhere (fails); a constant g_i is checked by its
eigenvalues; a factor of det(g_i g_i^T) that is a polynomial in one coordinate or of degree 1 is decided against the
region (:mod:`stlgen.design.checks.determinant`). Otherwise it is numerical: lambda_min(g_i g_i^T) / ||g_i||^2
(scale-free) at :data:`GRAM_SAMPLES` points of the agents' regions must exceed :data:`RELATIVE_FLOOR`.
(iii) is exact from the disturbance kind: every kind is bounded by construction; held draws are piecewise constant,
so continuity holds only for the continuous kinds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.design.checks.determinant import determinant_zero
from stlgen.design.funnel_region import FunnelRegion, funnel_regions
from stlgen.problem.agent import Agent
from stlgen.problem.problem import Problem
from stlgen.stl.forms import Ball, Relative
from stlgen.stl.robustness import form_of

#: CasADi operations that are discontinuous (not locally Lipschitz): Assumption 1 (i) fails
_DISCONTINUOUS = {getattr(ca, n): label for n, label in
                  (("OP_SIGN", "sign"), ("OP_FLOOR", "floor"), ("OP_CEIL", "ceil"), ("OP_FMOD", "fmod"))
                  if hasattr(ca, n)}
#: operations that are not Lipschitz where their argument vanishes
_ROOTS = {getattr(ca, n): label for n, label in (("OP_SQRT", "sqrt"), ("OP_POW", "pow")) if hasattr(ca, n)}

#: samples of the numerical check of g g^T (Assumption 1 (ii)) per model, shared by its agents' regions
GRAM_SAMPLES = 2000
#: the fewest samples in one agent's region (a model of many agents gets more than GRAM_SAMPLES in all)
MIN_PER_AGENT = 64


@dataclass(frozen=True)
class Region:
    """The box over which a numerical check ran: lower and upper corner, one entry per state coordinate."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def describe(self) -> str:
        return " x ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(self.lower, self.upper, strict=True))


def _operations(f: ca.Function) -> set[int]:
    return {int(f.instruction_id(k)) for k in range(f.n_instructions())}


class RegionIndex:
    """Which ball and relative-ball conjuncts, and which initial estimates, concern each agent: gathered in one pass
    over the tasks, so that the region of every agent of a large problem does not walk every task again."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.forms: list = []
        self.of_agent: dict[str, list[int]] = {a.id: [] for a in problem.agents}
        for t in problem.tasks:
            for lit in t.formula.body.literals:
                form = form_of(lit)
                if isinstance(form, (Ball, Relative)):
                    for a in ((form.agent, form.other) if isinstance(form, Relative) else (form.agent,)):
                        self.of_agent.setdefault(a, []).append(len(self.forms))
                    self.forms.append(form)
        self.estimates_of: dict[str, list[tuple[str, str]]] = {a.id: [] for a in problem.agents}
        for (i, r) in problem.initial_estimates:
            self.estimates_of.setdefault(r, []).append((i, r))


def region_of(problem: Problem, agents: tuple[Agent, ...], index: RegionIndex | None = None) -> Region:
    """A box containing the agents' initial states, every estimate of them, and the centres of the balls of every
    task they appear in (with the radius), widened by half its size and by 1 in every coordinate. ``index``: the
    problem's :class:`RegionIndex`, when many regions of one problem are asked for."""
    index = RegionIndex(problem) if index is None else index
    n = agents[0].n
    pts = [np.array(a.initial_state, dtype=float) for a in agents]
    ids = {a.id for a in agents}
    for k in sorted({k for a in ids for k in index.of_agent.get(a, ())}):
        form = index.forms[k]
        if isinstance(form, Ball) and form.agent in ids and len(form.center) == n:
            c = np.array(form.center)
            pts += [c - form.radius, c + form.radius]
        if isinstance(form, Relative) and (form.agent in ids or form.other in ids):
            anchor = problem.agent(form.other if form.agent in ids else form.agent).initial_state
            if len(anchor) == n:
                pts += [np.array(anchor) - form.radius, np.array(anchor) + form.radius]
    for a in sorted(ids):
        for (i, r) in index.estimates_of.get(a, ()):
            pts.append(np.array(problem.initial_estimate(i, r), dtype=float))
    arr = np.vstack(pts)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    pad = 0.5 * (hi - lo) + 1.0
    return Region(tuple(float(v) for v in lo - pad), tuple(float(v) for v in hi + pad))


def _lipschitz(model: str, agents: tuple[Agent, ...]) -> AssumptionCheck:
    a = agents[0]
    ops = _operations(a.drift) | _operations(a.input_matrix)
    names = ", ".join(x.id for x in agents)
    bad = sorted({_DISCONTINUOUS[o] for o in ops if o in _DISCONTINUOUS})
    if bad:
        return AssumptionCheck(1, f"(i) f, g of model {model!r} locally Lipschitz (agents {names})", False,
                               f"the dynamics use discontinuous primitives: {', '.join(bad)}")
    roots = sorted({_ROOTS[o] for o in ops if o in _ROOTS})
    if roots:
        return AssumptionCheck(1, f"(i) f, g of model {model!r} locally Lipschitz (agents {names})", None,
                               f"exact: smooth except {', '.join(roots)}, not Lipschitz where the argument vanishes")
    return AssumptionCheck(1, f"(i) f, g of model {model!r} locally Lipschitz (agents {names})", True,
                           "exact: every primitive is C^1 or Lipschitz")


def _gram(model: str, agents: tuple[Agent, ...], regions: Mapping[str, FunnelRegion]) -> AssumptionCheck:
    a = agents[0]
    names = ", ".join(x.id for x in agents)
    title = f"(ii) g g^T positive definite for model {model!r} (agents {names})"
    if a.m < a.n:
        return AssumptionCheck(1, title, False, f"exact: g is {a.n} x {a.m} with fewer inputs than states, so "
                               f"g g^T has rank <= {a.m} < {a.n} everywhere", margin=0.0)
    x = ca.SX.sym("x", a.n)
    g = a.input_matrix(x)
    gram = ca.Function("gram", [x], [ca.mtimes(g, g.T)])
    if not ca.depends_on(ca.vec(g), x):
        lam = np.linalg.eigvalsh(np.array(gram(np.zeros(a.n))))
        ratio = float(lam[0] / lam[-1]) if lam[-1] > 0 else 0.0
        return AssumptionCheck(1, title, ratio > RELATIVE_FLOOR, f"exact (constant g): lambda_min(g g^T) = "
                               f"{lam[0]:.4g}, lambda_min / ||g||^2 = {ratio:.4g}", margin=ratio)
    boxes = {x.id: regions[x.id] for x in agents if x.id in regions}
    exact = determinant_zero(a, boxes)
    if exact is not None and exact.holds is False:
        return AssumptionCheck(1, title, False, exact.detail, margin=0.0, hint=_HINT)
    return _sampled(title, agents, gram, boxes, exact)


#: lambda_min(g g^T) / ||g||^2 (= 1 / cond(g)^2) below this fails: an input direction with a millionth of the
#: authority of the strongest. A generous cut, not a measurement: the exact check of det(g g^T) decides first.
RELATIVE_FLOOR = 1e-6
_HINT = ("the input matrix is singular where the funnels take the agent: change g, or move the start and the "
         "targets so that the agent's path avoids the zero set")


def _sampled(title: str, agents, gram: ca.Function, boxes: Mapping[str, FunnelRegion], exact) -> AssumptionCheck:
    """lambda_min(g g^T) / ||g||^2 at GRAM_SAMPLES points shared by the model's agents (at least MIN_PER_AGENT in
    each agent's region), each start and two corners of each region."""
    a = agents[0]
    rng = np.random.default_rng(0)
    per_agent = max(MIN_PER_AGENT, GRAM_SAMPLES // len(agents))
    worst: tuple[float, np.ndarray, Agent] = (math.inf, np.zeros(a.n), agents[0])
    for agent in agents:
        box = boxes[agent.id]
        lo, hi = np.array(box.lower), np.array(box.upper)
        pts = np.vstack([lo + (hi - lo) * rng.random((per_agent, a.n)), np.array(agent.initial_state), lo, hi])
        mats = np.array(gram.map(pts.shape[0])(pts.T)).T.reshape(pts.shape[0], a.n, a.n)
        lams = np.linalg.eigvalsh(0.5 * (mats + np.transpose(mats, (0, 2, 1))))
        ratios = np.where(lams[:, -1] > 0, lams[:, 0] / np.maximum(lams[:, -1], 1e-300), 0.0)
        k = int(np.argmin(ratios))
        if ratios[k] < worst[0]:
            worst = (float(ratios[k]), pts[k], agent)
    ratio, point, agent = worst
    where = ", ".join(f"{v:.3g}" for v in point)
    regions = "; ".join(f"agent {x.id}: {boxes[x.id].describe()}" for x in agents)
    known = f"; {exact.detail}" if exact is not None else ""
    ok = bool(ratio > RELATIVE_FLOOR)
    return AssumptionCheck(1, title, ok, f"numerical over where the funnels can take the agents ({regions}; "
                           f"{per_agent + 3} points each): min lambda_min(g g^T) / ||g||^2 = {ratio:.4g} at x = "
                           f"({where}) (agent {agent.id}), must exceed {RELATIVE_FLOOR:g}{known}", margin=ratio,
                           hint=None if ok else _HINT)


def _disturbance(problem: Problem) -> AssumptionCheck:
    """Assumption 1 (iii), as the kind table says of the spec's kind
    (:data:`stlgen.problem.disturbance.DISTURBANCE_KIND_TABLE`)."""
    d = problem.disturbance
    holds, text = d.kind_row.continuity(d)
    return AssumptionCheck(1, "(iii) w continuous and uniformly bounded", holds, text)


def check_existence(problem: Problem,
                    regions: Mapping[str, FunnelRegion] | None = None) -> tuple[AssumptionCheck, ...]:
    """Assumption 1 (i)-(iii) for every model of ``problem``; one line per model and clause. ``regions``: where the
    funnels can take each agent (:func:`stlgen.design.funnel_region.funnel_regions`), over which (ii) is checked;
    None: no task designed yet, the starts and estimates widened (:func:`stlgen.design.assembly.design` passes the
    funnels' region)."""
    if regions is None:
        regions = funnel_regions(problem, {}, {}, np.zeros(1))
    models: dict[str, list[Agent]] = {}
    for a in problem.agents:
        models.setdefault(a.model or f"of agent {a.id}", []).append(a)
    checks: list[AssumptionCheck] = []
    for model, agents in models.items():
        group = tuple(agents)
        checks.append(_lipschitz(model, group))
        checks.append(_gram(model, group, regions))
    checks.append(_disturbance(problem))
    return tuple(checks)

