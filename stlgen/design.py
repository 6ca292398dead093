"""Design stage: observer funnels and error bounds, robustness tightening, control-funnel tuning, and the report of
Assumptions 4-8 (Sections 2.5, 3, 4 of the paper; tuning rules of Lindemann & Dimarogonas as cited there).

``design(problem, analysis) -> Design``. Every function of time here is one of a few closed forms whose numbers the
later stages share: the CasADi laws (:mod:`stlgen.laws`) and the sympy reference (:mod:`stlgen.reference`) each
rebuild the same closed forms from these numbers, independently.

Vector states: the observer runs per coordinate (the paper's Kronecker extension) and guarantees
``|xi_{r,c}^i| < rho_r^i`` for every coordinate c; then ``||x_tilde_r^i||_2 < delta_r(t) = sqrt(n_r) ||rho_r(t)||_2 /
lambda_min(M_r)`` (a bound on the Euclidean norm of the whole estimation error, the same for every estimator of r).
All tightenings use that norm bound.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from .analysis import Analysis, AssumptionCheck, require_assumptions
from .errors import AssumptionError, SpecError
from .model import ObserverOptions, Problem, TaskDesign
from .semantics import literal_values, smooth_min
from .stl import (Always, Ball, Eventually, EventuallyAlways, General, Linear, Negation, Relative, form_of,
                  literal_expression, literal_numbers, literal_shape, numbers_symbols, smooth_min_sx)


# ----------------------------------------------------------------------------------------------------------
# Closed forms shared (as numbers) with the laws and the reference
# ----------------------------------------------------------------------------------------------------------
def exponential(t, start: float, final: float, decay: float):
    """(start - final) exp(-decay t) + final: the prescribed performance functions gamma(t) and rho_r^i(t)."""
    return (start - final) * np.exp(-decay * np.asarray(t, dtype=float)) + final


def time_function(f: ca.Function, t):
    """A CasADi function of time evaluated on a number or an array of times (same shape back)."""
    tt = np.asarray(t, dtype=float)
    flat = tt.reshape(1, -1)
    return np.array(f.map(flat.shape[1])(flat), dtype=float).reshape(tt.shape)


def time_derivative(f: ca.Function) -> ca.Function:
    t = ca.SX.sym("t")
    return ca.Function("d_dt", [t], [ca.jacobian(f(t), t)])


@dataclass(frozen=True, eq=False)
class ObserverFunnel:
    """rho_r^i(t), funnel of estimator i of agent r (eq. (observer dynamics)): by default
    (rho0 - rho_inf) e^{-decay t} + rho_inf; with ``funnel`` any prescribed performance function of t."""

    estimator: str
    estimated: str
    rho0: float
    rho_inf: float
    decay: float
    initial_consensus_error: float  # max_c |xi_{r,c}^i(0)|
    funnel: ca.Function | None = None

    def value(self, t):
        if self.funnel is not None:
            return time_function(self.funnel, t)
        return exponential(t, self.rho0, self.rho_inf, self.decay)

    def shrink_rate(self) -> float:
        """-d rho / dt at t = 0."""
        if self.funnel is not None:
            return -float(time_derivative(self.funnel)(0.0))
        return self.decay * (self.rho0 - self.rho_inf)


@dataclass(frozen=True, eq=False)
class ErrorBound:
    """delta_r(t) = scale * sqrt(quadratic e^{-2 decay t} + linear e^{-decay t} + constant)
    = sqrt(n_r) ||rho_r(t)|| / lambda_min(M_r), the guaranteed bound ||x_tilde_r^i|| < delta_r(t).
    With a user-given funnel (the same rho(t) for every estimator of r): delta_r(t) = scale * rho(t),
    scale = sqrt(n_r) sqrt(eta_r) / lambda_min(M_r)."""

    estimated: str
    scale: float
    quadratic: float
    linear: float
    constant: float
    decay: float
    funnel: ca.Function | None = None

    def value(self, t):
        if self.funnel is not None:
            return self.scale * time_function(self.funnel, t)
        e = np.exp(-self.decay * np.asarray(t, dtype=float))
        return self.scale * np.sqrt(self.quadratic * e * e + self.linear * e + self.constant)


TIGHTENING_KINDS = ("none", "radius_squared", "radius_squared_outside", "lipschitz")


@dataclass(frozen=True)
class Tightening:
    """rho^t(t) of one conjunct (Assumption 4, Example 1), a function of d(t) = sum_r weight_r delta_r(t):

    - ``none``: rho^t = 0 (only communicated states, Remark after Lemma 1);
    - ``radius_squared``: r^2 - ||z||^2 <= ..., rho^t = R^2 - max(R - d, 0)^2 (= 2 R d - d^2 for d < R);
    - ``radius_squared_outside``: ||z||^2 - R^2 (negated), rho^t = 2 R d + d^2;
    - ``lipschitz``: rho^t = d (norms with Lipschitz constant 1, linear forms with weight ||a_r||, general
      predicates with weight = their Lipschitz constant).
    """

    kind: str
    radius: float
    weights: tuple[tuple[str, float], ...]

    def value(self, t, bounds: Mapping[str, ErrorBound]):
        t = np.asarray(t, dtype=float)
        if self.kind == "none":
            return np.zeros_like(t)
        d = sum(w * bounds[r].value(t) for r, w in self.weights)
        if self.kind == "radius_squared":
            return self.radius**2 - np.maximum(self.radius - d, 0.0) ** 2
        if self.kind == "radius_squared_outside":
            return 2.0 * self.radius * d + d * d
        return d


@dataclass(frozen=True)
class ControlFunnel:
    """gamma(t) = (gamma0 - gamma_inf) e^{-decay t} + gamma_inf (eq. (prescribed performance on the tasks))."""

    gamma0: float
    gamma_inf: float
    decay: float

    def value(self, t):
        return exponential(t, self.gamma0, self.gamma_inf, self.decay)


@dataclass(frozen=True)
class ConjunctDesign:
    index: int
    text: str
    estimated: bool
    estimated_agents: tuple[str, ...]
    tightening: Tightening
    funnel: ControlFunnel
    rho_opt: float
    initial_robustness: float
    worst_delta: float        # max over T_wdw of sum_r weight_r delta_r (0 if not estimated)
    worst_tightening: float   # max over T_wdw of rho^t


@dataclass(frozen=True)
class AgentTaskDesign:
    """Everything the controller of one agent needs: rho^max, the conjuncts' gamma and rho^t (Section 3)."""

    agent: str
    formula_text: str
    smoothness: float
    rho_max: float
    rho_opt: float
    t_star: float
    window: tuple[float, float]
    margin: float
    initial_robustness: float  # smooth, with estimates
    conjuncts: tuple[ConjunctDesign, ...]

    def tightened_funnels(self, t, bounds):
        """Gamma_j(t) = gamma_j(t) - rho^t_j(t) per conjunct (rows) (eq. (inequality on robustness ...))."""
        return np.array([c.funnel.value(t) - c.tightening.value(t, bounds) for c in self.conjuncts])

    def tightened_funnel(self, t, bounds):
        """Gamma_psi(t) = smooth min_j Gamma_j(t) (Section 3, after eq. (always operator properties))."""
        return smooth_min(self.tightened_funnels(t, bounds), self.smoothness)


@dataclass(frozen=True, eq=False)
class Design:
    problem: Problem
    analysis: Analysis
    gain: str
    smoothness: float
    observer_funnels: Mapping[tuple[str, str], ObserverFunnel]
    error_bounds: Mapping[str, ErrorBound]
    tasks: Mapping[str, AgentTaskDesign]
    assumptions: tuple[AssumptionCheck, ...]

    @property
    def ok(self) -> bool:
        return all(a.holds is not False for a in self.assumptions)

    def as_dict(self) -> dict:
        return {
            "smoothness": self.smoothness,
            "observer_gain": self.gain,
            "observers": [
                {
                    "estimator": f.estimator, "estimated": f.estimated, "rho0": f.rho0, "rho_inf": f.rho_inf,
                    "decay": f.decay, "initial_consensus_error": f.initial_consensus_error,
                }
                for f in self.observer_funnels.values()
            ],
            "error_bounds": {
                r: {"delta0": float(b.value(0.0)), "delta_inf": float(b.value(1e9)),
                    "scale": b.scale, "decay": b.decay, "custom_funnel": b.funnel is not None}
                for r, b in self.error_bounds.items()
            },
            "tasks": {
                a: {
                    "formula": td.formula_text,
                    "rho_max": td.rho_max, "rho_opt": td.rho_opt, "t_star": td.t_star, "window": list(td.window),
                    "margin": td.margin, "initial_robustness": td.initial_robustness,
                    "conjuncts": [
                        {
                            "predicate": c.text, "estimated": c.estimated, "estimated_agents": list(c.estimated_agents),
                            "tightening": c.tightening.kind, "gamma0": c.funnel.gamma0,
                            "gamma_inf": c.funnel.gamma_inf, "decay": c.funnel.decay, "rho_opt": c.rho_opt,
                            "initial_robustness": c.initial_robustness, "worst_delta": c.worst_delta,
                            "worst_tightening": c.worst_tightening,
                        }
                        for c in td.conjuncts
                    ],
                }
                for a, td in self.tasks.items()
            },
            "assumptions": [a.as_dict() for a in self.assumptions],
        }


# ----------------------------------------------------------------------------------------------------------
# The design procedure
# ----------------------------------------------------------------------------------------------------------
def design(problem: Problem, analysis: Analysis, *, strict: bool = True) -> Design:
    """Design observer funnels, error bounds, tightenings and control funnels; check Assumptions 4-8.

    With ``strict`` (default) a failed assumption raises :class:`AssumptionError` naming the assumption, the
    conjunct, the time and the margin, with a hint; otherwise the failure is only recorded in the report.
    """
    require_assumptions(analysis)
    opts = problem.design
    checks: list[AssumptionCheck] = []

    funnels, bounds, obs_checks = _observer_design(problem, analysis)
    checks.extend(obs_checks)
    if strict:  # a user-given observer funnel that is no prescribed performance function is the root cause
        for c in obs_checks:
            if c.holds is False and "prescribed performance function" in c.title:
                raise AssumptionError(c.number, f"{c.title}: {c.detail}",
                                      hint="give a funnel that stays positive and smooth over the horizon")

    horizon = problem.simulation.t_end
    grid = np.linspace(0.0, max(horizon, 1e-9), 4001)
    tasks: dict[str, AgentTaskDesign] = {}
    for t in problem.tasks:
        td, task_checks = _task_design(problem, analysis, t, bounds, grid, opts.tasks.get(t.agent, TaskDesign()))
        tasks[t.agent] = td
        checks.extend(task_checks)

    result = Design(
        problem=problem,
        analysis=analysis,
        gain=opts.observer.gain,
        smoothness=opts.smoothness,
        observer_funnels=funnels,
        error_bounds=bounds,
        tasks=tasks,
        assumptions=tuple(analysis.assumptions) + tuple(sorted(checks, key=lambda c: c.number)),
    )
    if strict:
        for c in result.assumptions:
            if c.holds is False:
                where = ""
                if c.margin is not None:
                    where = f"; margin {c.margin:.4g}" + (f" at t = {c.time:.4g}" if c.time is not None else "")
                raise AssumptionError(c.number, f"{c.title}: {c.detail}{where}", hint=_HINTS.get(c.number))
    return result


_HINTS = {
    4: "give a Lipschitz constant for the predicate (spec key `lipschitz`) or use a ball/relative/linear form",
    5: "make the observer faster (design.observer.decay) or its floor smaller, or widen gamma (gamma_inf, gamma0)",
    6: "use concave predicates (balls, relative balls, half-spaces); negations of balls are not concave",
    7: "lower the observer floor / raise its decay so delta is smaller in the window, or raise rho_max toward rho_opt",
    8: "check the initial states and estimates (start the estimates closer to the truth or lower the observer "
       "decay), or give larger gamma0 / observer rho0",
}


def _initial_consensus_error(problem: Problem, analysis: Analysis, i: str, r: str) -> np.ndarray:
    """xi_r^i(0) per coordinate: sum over peers (x_hat_r^i - x_hat_r^l) + sum over relays (x_hat_r^i - x_r)."""
    inputs = analysis.estimator_inputs[(i, r)]
    own = np.array(problem.initial_estimate(i, r))
    xi = np.zeros_like(own)
    for l in inputs.peers:
        xi += own - np.array(problem.initial_estimate(l, r))
    for _l in inputs.relays:
        xi += own - np.array(problem.agent(r).initial_state)
    return xi


def _observer_design(problem: Problem, analysis: Analysis):
    funnels: dict[tuple[str, str], ObserverFunnel] = {}
    bounds: dict[str, ErrorBound] = {}
    checks: list[AssumptionCheck] = []
    worst_ratio, worst_pair = 0.0, None
    horizon = np.linspace(0.0, max(10.0, 10.0 * problem.simulation.t_end), 20001)
    for r, coupling in analysis.observers.items():
        o: ObserverOptions = problem.design.observer_for(r)
        n_r = problem.agent(r).n
        starts = []
        custom = o.funnel
        if custom is not None:
            # Definition 1: a prescribed performance function is C^1, positive, bounded, with bounded derivative
            vals = time_function(custom, horizon)
            slope = time_function(time_derivative(custom), horizon)
            ok = bool(np.all(np.isfinite(vals)) and np.all(vals > 0) and np.all(np.isfinite(slope)))
            checks.append(AssumptionCheck(
                8, f"observer funnel of agent {r} is a prescribed performance function (Definition 1)", ok,
                f"on [0, {horizon[-1]:g}]: min rho = {np.nanmin(vals):.4g}, max rho = {np.nanmax(vals):.4g}, "
                f"max |rho'| = {np.nanmax(np.abs(slope)):.4g}", margin=float(np.nanmin(vals)),
                time=float(horizon[int(np.nanargmin(vals))])))
        for i in coupling.estimators:
            xi0 = float(np.max(np.abs(_initial_consensus_error(problem, analysis, i, r))))
            if custom is not None:
                rho0 = float(custom(0.0))
                funnels[(i, r)] = ObserverFunnel(i, r, rho0, float(custom(horizon[-1])), 0.0, xi0, funnel=custom)
            else:
                rho0 = o.rho0 if o.rho0 is not None else (1.0 + o.margin) * xi0 + o.floor
                funnels[(i, r)] = ObserverFunnel(i, r, float(rho0), o.floor, o.decay, xi0)
            starts.append(rho0)
            ratio = xi0 / rho0 if rho0 > 0 else math.inf
            if ratio >= worst_ratio:
                worst_ratio, worst_pair = ratio, (i, r)
        if custom is not None:
            bounds[r] = ErrorBound(r, math.sqrt(n_r) * math.sqrt(len(starts)) / coupling.lambda_min,
                                   0.0, 0.0, 0.0, 0.0, funnel=custom)
            continue
        a = np.array(starts) - o.floor
        bounds[r] = ErrorBound(
            estimated=r,
            scale=math.sqrt(n_r) / coupling.lambda_min,
            quadratic=float(np.sum(a * a)),
            linear=float(2.0 * o.floor * np.sum(a)),
            constant=float(len(starts) * o.floor**2),
            decay=o.decay,
        )
    # Numerical feasibility (not one of the paper's assumptions): the PPSO corrects at most about
    # lambda_max(M_r) J(e) eps(e) / rho per unit time; with |e| kept below 0.99 that must beat the funnel's own
    # shrinking l (rho0 - rho_inf) at t = 0, or no double-precision run can follow it (docs/numerics.md).
    speed_ratio, speed_pair = math.inf, None
    e_max = 0.99
    j_eps = math.log(2.0 / (1.0 - e_max**2)) * math.log((1.0 + e_max) / (1.0 - e_max))
    for r, coupling in analysis.observers.items():
        lam_max = float(np.max(np.linalg.eigvalsh(np.array(coupling.matrix))))
        for i in coupling.estimators:
            f = funnels[(i, r)]
            need = max(f.shrink_rate(), 0.0)
            if need <= 0:
                continue
            ratio = lam_max * j_eps / f.rho0 / need
            if ratio < speed_ratio:
                speed_ratio, speed_pair = ratio, (i, r)
    if speed_pair is not None:
        i, r = speed_pair
        checks.append(AssumptionCheck(
            8, "observer can follow its funnel at t = 0 (numerical feasibility)", speed_ratio > 1.0,
            f"estimator {i} of agent {r}: correction speed lambda_max(M) J eps / rho0 at |e| = 0.99 is "
            f"{speed_ratio:.3g} x the funnel's shrink rate -rho'(0) (rho0 = {funnels[speed_pair].rho0:.4g})",
            margin=speed_ratio - 1.0, time=0.0))
    if funnels:
        i, r = worst_pair
        checks.append(AssumptionCheck(
            8, "observer initialisation |xi(0)| < rho(0)", worst_ratio < 1.0,
            f"worst max_c |xi_{r}^{i}(0)| / rho_{r}^{i}(0) = {worst_ratio:.4g} (estimator {i} of agent {r})",
            margin=1.0 - worst_ratio, time=0.0))
    return funnels, bounds, checks


def _tightening_for(literal, owner: str, estimated: set[str], problem: Problem, lipschitz_hint=None) -> Tightening:
    form = form_of(literal)
    negated = isinstance(literal, Negation)
    used = [a for a in form.agents if a in estimated]
    if not used:
        return Tightening("none", 0.0, ())
    if isinstance(form, (Ball, Relative)):
        w = tuple((a, 1.0) for a in used)
        if not form.squared:
            return Tightening("lipschitz", 0.0, w)
        return Tightening("radius_squared_outside" if negated else "radius_squared", form.radius, w)
    if isinstance(form, Linear):
        coef = dict(form.coefficients)
        return Tightening("lipschitz", 0.0, tuple((a, float(np.linalg.norm(coef[a]))) for a in used))
    if isinstance(form, General):
        if form.lipschitz is None:
            raise AssumptionError(
                4, f"task of agent {owner}: predicate {literal.text!r} uses estimated states of "
                   f"{', '.join(used)} and has no derivable tightening (no closed form, no Lipschitz constant)",
                hint=_HINTS[4])
        return Tightening("lipschitz", 0.0, tuple((a, float(form.lipschitz)) for a in used))
    raise TypeError(form)


def _literal_optimum(literal) -> float:
    form = form_of(literal)
    if isinstance(literal, Negation) or isinstance(form, Linear):
        return math.inf
    if isinstance(form, (Ball, Relative)):
        return form.bound
    if isinstance(form, General) and form.optimum is not None:
        return form.optimum
    return math.nan  # unknown: computed numerically


def _literal_agents(literals) -> list[str]:
    agents: list[str] = []
    for lit in literals:
        for a in lit.agents:
            if a not in agents:
                agents.append(a)
    return agents


#: one IPOPT solver per conjunction shape (numbers as the NLP's parameters): agents of one structure share it
_OPTIMUM_SOLVERS: dict[tuple, ca.Function] = {}


def _optimum_solver(problem: Problem, literals, eta: float) -> ca.Function:
    agents = _literal_agents(literals)
    dim = {a: problem.agent(a).n for a in agents}
    role = {a: k for k, a in enumerate(agents)}
    shape = (float(eta), tuple(dim[a] for a in agents), tuple(literal_shape(lit, role) for lit in literals))
    if shape not in _OPTIMUM_SOLVERS:
        states = {a: ca.SX.sym(f"x_{k}", dim[a]) for k, a in enumerate(agents)}
        par = ca.SX.sym("p", sum(len(literal_numbers(lit)) for lit in literals))
        pos, vals = 0, []
        for lit in literals:
            nums, pos = numbers_symbols(lit, par, pos, dim.__getitem__)
            vals.append(literal_expression(lit, states, nums))
        xs = ca.vertcat(*[states[a] for a in agents])
        _OPTIMUM_SOLVERS[shape] = ca.nlpsol(
            "rho_opt", "ipopt", {"x": xs, "f": -smooth_min_sx(ca.vertcat(*vals), eta), "p": par},
            {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500})
    return _OPTIMUM_SOLVERS[shape]


def _numerical_optimum(problem: Problem, literals, eta: float, start: np.ndarray) -> float:
    """rho^opt = sup of the smooth robustness, by IPOPT through CasADi's nlpsol (the closed form is unknown)."""
    solver = _optimum_solver(problem, literals, eta)
    p = np.array([v for lit in literals for v in literal_numbers(lit)], dtype=float)
    best = -math.inf
    rng = np.random.default_rng(0)
    # the smooth min of concave robustness functions is concave: one start finds the global sup
    concave = all(isinstance(form_of(lit), (Ball, Relative, Linear)) and not isinstance(lit, Negation)
                  for lit in literals)
    for attempt in range(1 if concave else 4):
        x0 = start if attempt == 0 else start + rng.normal(scale=1.0 + np.abs(start))
        sol = solver(x0=x0, p=p)
        val = -float(sol["f"])
        if math.isfinite(val):
            best = max(best, val)
    return best


def _evaluate_literal(problem: Problem, literal, values: Mapping[str, np.ndarray]) -> float:
    """rho of one literal at one point (exact semantics; the controller's guarded norm differs by <= 1e-9)."""
    return float(literal_values(literal, {a: np.asarray(values[a], dtype=float).reshape(1, -1)
                                          for a in literal.agents})[0])


def _task_design(problem, analysis, task, bounds, grid, explicit: TaskDesign):
    eta = problem.design.smoothness
    owner = task.agent
    formula = task.formula
    literals = formula.body.literals
    p = len(literals)
    slack = math.log(p) / eta
    estimated = set(analysis.estimated_in_task[owner])
    checks: list[AssumptionCheck] = []
    tag = f"task of agent {owner}"

    # Initial states as agent `owner` knows them: true states of communicating agents, its own estimates.
    values = {}
    for a in formula.body.agents:
        values[a] = np.array(problem.initial_estimate(owner, a) if a in estimated else problem.agent(a).initial_state)
    rho0_j = np.array([_evaluate_literal(problem, lit, values) for lit in literals])
    rho0 = float(smooth_min(rho0_j, eta))

    # Window and t*: G[a,b] -> t* = a, T_wdw = [a,b]; F[a,b] -> t* in [a,b] (default b), T_wdw = {t*};
    # F[a,b]G[c,d] -> enforced as G[t*+c, t*+d] with t* in [a,b] (default b).
    if isinstance(formula, Always):
        t_star = formula.a if explicit.t_star is None else explicit.t_star
        if not 0 <= t_star <= formula.a:
            raise SpecError(f"{tag}: t_star {t_star:g} is outside [0, {formula.a:g}] for G[{formula.a:g},{formula.b:g}]")
        wdw = (formula.a, formula.b)
    elif isinstance(formula, Eventually):
        t_star = formula.b if explicit.t_star is None else explicit.t_star
        if not formula.a <= t_star <= formula.b:
            raise SpecError(f"{tag}: t_star {t_star:g} is outside F[{formula.a:g},{formula.b:g}]")
        wdw = (t_star, t_star)
    else:
        assert isinstance(formula, EventuallyAlways)
        t1 = formula.b if explicit.t_star is None else explicit.t_star
        if not formula.a <= t1 <= formula.b:
            raise SpecError(f"{tag}: t_star {t1:g} is outside F[{formula.a:g},{formula.b:g}]")
        t_star, wdw = t1 + formula.c, (t1 + formula.c, t1 + formula.d)

    tightenings = [_tightening_for(lit, owner, estimated, problem) for lit in literals]
    in_wdw = (grid >= wdw[0] - 1e-12) & (grid <= wdw[1] + 1e-12)
    wdw_grid = grid[in_wdw] if np.any(in_wdw) else np.array([wdw[0]])
    if wdw[1] > grid[-1]:
        wdw_grid = np.concatenate([wdw_grid, np.linspace(max(wdw[0], grid[-1]), wdw[1], 200)])
    rt_grid = np.array([tg.value(grid, bounds) for tg in tightenings])
    rt_wdw = np.array([tg.value(wdw_grid, bounds) for tg in tightenings])
    rt_inf = np.array([tg.value(np.array([1e6]), bounds)[0] for tg in tightenings])
    rt_0 = rt_grid[:, 0]
    worst_rt = rt_wdw.max(axis=1)

    # rho^opt: closed form for one conjunct, otherwise the smooth sup by nlpsol.
    opts_j = np.array([_literal_optimum(lit) for lit in literals])
    if p == 1 and math.isfinite(opts_j[0]):
        rho_opt = float(opts_j[0])
    elif p == 1 and math.isinf(opts_j[0]):
        rho_opt = math.inf
    else:
        start = np.concatenate([values[a] for a in _literal_agents(literals)])
        rho_opt = _numerical_optimum(problem, literals, eta, start)
        if np.all(np.isinf(opts_j)):
            rho_opt = max(rho_opt, 1e6)

    # rho^max in (max(0, rho(0)), rho^opt); above the tightening in the window (Assumption 7).
    need = max(0.0, rho0, float(worst_rt.max()) + slack)
    if explicit.rho_max is not None:
        rho_max = float(explicit.rho_max)
        if not (max(0.0, rho0) < rho_max < rho_opt):
            raise AssumptionError(
                8, f"{tag}: explicit rho_max {rho_max:g} is not in (max(0, rho(0)) = {max(0.0, rho0):.4g}, "
                   f"rho_opt = {rho_opt:.4g})", hint="choose rho_max inside that interval")
    else:
        if math.isfinite(rho_opt):
            rho_max = problem.design.rho_max_fraction * rho_opt
            if rho_max <= need:
                # raise rho^max toward rho^opt (docs/numerics.md: rho^max > rho(0) can fail)
                rho_max = need + 0.5 * (rho_opt - need) if need < rho_opt else rho_opt
        else:
            rho_max = need + max(1.0, abs(need))

    checks.append(AssumptionCheck(
        7, f"{tag}: rho_max - max over T_wdw of rho^t > 0", bool(np.all(rho_max - worst_rt > 0)),
        f"rho_max = {rho_max:.4g}, max rho^t over [{wdw[0]:g}, {wdw[1]:g}] = {worst_rt.max():.4g} "
        f"(conjunct {int(np.argmax(worst_rt)) + 1})",
        margin=float(rho_max - worst_rt.max()), time=float(wdw_grid[int(np.argmax(rt_wdw.max(axis=0)))])))

    # Margin r: gamma must reach rho^max - r by t*, and stay above rho^t + ln(p)/eta forever (Gamma_psi > 0).
    room = rho_max - np.maximum(worst_rt, rt_inf) - slack
    if explicit.margin is not None:
        margin = float(explicit.margin)
        if not 0 < margin < rho_max:
            raise AssumptionError(7, f"{tag}: explicit margin {margin:g} is not in (0, rho_max = {rho_max:.4g})",
                                  hint=_HINTS[7])
    else:
        margin = problem.design.margin_fraction * float(max(room.min(), 0.0)) if room.min() > 0 else 0.0
    conj: list[ConjunctDesign] = []
    if explicit.conjuncts and len(explicit.conjuncts) != p:
        raise SpecError(f"{tag}: design gives funnels for {len(explicit.conjuncts)} conjuncts, the task has {p}")
    # Gamma_j(0): every conjunct starts with the same tightened width, so Gamma_psi(0) exceeds rho^max - rho(0).
    width0 = (rho_max - rho0) * (1.0 + problem.design.initial_slack) + slack
    for j, lit in enumerate(literals):
        given = explicit.conjuncts[j] if explicit.conjuncts else None
        tg = tightenings[j]
        lower_inf = rt_inf[j] + slack
        upper = rho_max - margin
        g_inf = given.gamma_inf if given is not None and given.gamma_inf is not None else (
            lower_inf + 0.5 * (upper - lower_inf) if upper > lower_inf else upper)
        if (given is None or given.gamma_inf is None) and g_inf > width0 + rt_0[j]:
            # an initial state close to rho^max: a gamma_inf above the initial width would put e(0) near 0, the
            # funnel's upper edge, and ask for a huge first input; keep gamma_inf at the initial width instead
            g_inf = max(width0 + rt_0[j], min(lower_inf * (1 + 1e-3) + 1e-9, upper))
        g0 = given.gamma0 if given is not None and given.gamma0 is not None else max(width0 + rt_0[j], g_inf)

        def decay_for(g0: float) -> float:
            if given is not None and given.decay is not None:
                return float(given.decay)
            if rho_max - g0 >= margin:
                return 1.0
            if t_star <= 0 or upper <= g_inf:
                return math.inf
            return 1.1 * math.log((g0 - g_inf) / (upper - g_inf)) / t_star

        decay = decay_for(g0)
        # gamma_j must stay above rho^t_j (+ ln(p)/eta) at every t, also while delta saturates the tightening
        # (docs/numerics.md, "Tightening beyond the radius"): widen gamma0 (the decay follows) until it does.
        if given is None or given.gamma0 is None:
            for _ in range(80):
                if not math.isfinite(decay):
                    break
                width = exponential(grid, g0, g_inf, decay) - rt_grid[j]
                if width.min() > slack + 1e-3 * max(1.0, abs(rho_max)):
                    break
                g0 *= 1.25
                decay = decay_for(g0)
        if not math.isfinite(decay):
            checks.append(AssumptionCheck(
                5, f"{tag}, conjunct {j + 1}: gamma can reach rho_max - r by t*", False,
                f"t* = {t_star:g}, gamma_inf = {g_inf:.4g} >= rho_max - r = {upper:.4g}: no decay reaches the target",
                margin=float(upper - g_inf), time=t_star))
            decay = 1.0
        funnel = ControlFunnel(float(g0), float(g_inf), float(decay))
        conj.append(ConjunctDesign(
            index=j, text=lit.text, estimated=tg.kind != "none",
            estimated_agents=tuple(a for a, _ in tg.weights), tightening=tg, funnel=funnel,
            rho_opt=float(opts_j[j]) if not math.isnan(opts_j[j]) else float(rho_opt),
            initial_robustness=float(rho0_j[j]),
            worst_delta=float(max((sum(w * bounds[a].value(wdw_grid) for a, w in tg.weights) if tg.weights
                                   else np.zeros(1)).max(), 0.0)),
            worst_tightening=float(worst_rt[j]),
        ))
        # rho^max - gamma_j(t*) >= r (task satisfaction from t*; gamma non-increasing covers the window)
        reach = rho_max - funnel.value(t_star)
        if margin > 0:
            checks.append(AssumptionCheck(
                7, f"{tag}, conjunct {j + 1}: rho_max - gamma(t*) >= r", bool(reach >= margin - 1e-12),
                f"rho_max - gamma(t* = {t_star:g}) = {float(reach):.4g}, r = {margin:.4g}",
                margin=float(reach - margin), time=t_star))
        elif room[j] <= 0:
            checks.append(AssumptionCheck(
                7, f"{tag}, conjunct {j + 1} ({lit.text!r}): room for a margin r > 0", False,
                f"rho_max - max(rho^t over T_wdw, rho^t(inf)) - ln(p)/eta = {float(room[j]):.4g} <= 0",
                margin=float(room[j]), time=t_star))

    td = AgentTaskDesign(
        agent=owner, formula_text=task.text or formula.text, smoothness=eta, rho_max=float(rho_max),
        rho_opt=float(rho_opt), t_star=float(t_star), window=wdw, margin=float(margin),
        initial_robustness=rho0, conjuncts=tuple(conj))

    # Assumption 5: Gamma_j(t) > 0 and Gamma_psi(t) > 0 over the horizon (and asymptotically).
    far = np.concatenate([grid, [grid[-1] * 10 + 10.0, 1e6]])
    gam = td.tightened_funnels(far, bounds)
    gpsi = smooth_min(gam, eta)
    worst = int(np.argmin(gpsi))
    checks.append(AssumptionCheck(
        5, f"{tag}: Gamma_psi(t) = smooth min_j (gamma_j - rho^t_j) > 0", bool(np.all(gpsi > 0)),
        f"min Gamma_psi = {gpsi[worst]:.4g} at t = {far[worst]:.4g}"
        + (f" (conjunct {int(np.argmin(gam[:, worst])) + 1}, {literals[int(np.argmin(gam[:, worst]))].text!r}, "
           "narrowest)" if p > 1 else ""),
        margin=float(gpsi[worst]), time=float(far[worst])))

    # Assumption 6 (i): concavity, checked exactly for ball / relative / linear forms.
    kinds = []
    concave: bool | None = True
    for lit in literals:
        form = form_of(lit)
        if isinstance(form, Linear):
            kinds.append("linear")
        elif isinstance(form, (Ball, Relative)) and not isinstance(lit, Negation):
            kinds.append("norm ball (concave)")
        elif isinstance(form, (Ball, Relative)):
            kinds.append("negated norm ball (not concave)")
            concave = False
        else:
            kinds.append("general (assumed)")
            if concave is not False:
                concave = None
    checks.append(AssumptionCheck(
        6, f"{tag}: robustness concave (i); well-posedness (iii) assumed", concave,
        "; ".join(kinds) + "; the smooth min of concave functions is concave"))

    # Assumption 8 (first half): -Gamma_psi(0) < rho(0) - rho^max < 0.
    g0 = float(td.tightened_funnel(np.array([0.0]), bounds)[0])
    e0 = (rho0 - rho_max) / g0 if g0 > 0 else -math.inf
    checks.append(AssumptionCheck(
        8, f"{tag}: -Gamma_psi(0) < rho(0) - rho_max < 0", bool(-1.0 < e0 < 0.0),
        f"e(0) = (rho(0) - rho_max) / Gamma_psi(0) = ({rho0:.4g} - {rho_max:.4g}) / {g0:.4g} = {e0:.4g}",
        margin=float(min(e0 + 1.0, -e0)), time=0.0))
    checks.append(AssumptionCheck(
        4, f"{tag}: tightening rho^t exists for every estimated conjunct", True,
        ", ".join(f"conjunct {c.index + 1}: {c.tightening.kind}" for c in conj)))
    return td, checks
