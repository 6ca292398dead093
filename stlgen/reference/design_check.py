"""An independent check of a produced :class:`stlgen.design.assembly.Design` against the rules of Sections 3-4 of the
paper.

The check re-derives from the problem alone (:mod:`stlgen.reference.bounds`) the error bounds delta_r(t), the
sound tightening rho^t_j(t) of every conjunct and rho^opt, and then asserts that the design obeys the rules the
theorem needs, each with its number in the paper:

- estimators and initialisation: every estimate a task uses has an observer; |xi_r^i(0)| < rho_r^i(0)
  (Assumption 9, second half); the design's delta_r(t) is not below sqrt(n_r) ||rho_r(t)|| / lambda_min(M_r);
- windows: G[a,b] -> t* = a (or an explicit t* in [0, a]), T_wdw = [a,b]; F[a,b] -> T_wdw = {t*}, t* in [a,b];
  F[a,b]G[c,d] -> T_wdw = [s + c, s + d] with s in [a,b] and t* = s + c (eq. (always operator properties));
- 0 < rho^max < rho^opt (Section 4), the design's rho^opt not above the independent one;
- Assumption 5: the design's rho^t_j(t) >= the sound tightening at every t; the tightening kind fits the form;
- Assumption 6: Gamma_j(t) > 0 and Gamma_psi(t) > 0 on the horizon and beyond;
- Assumption 8: rho^max - max over T_wdw of rho^t_j > 0;
- the chain on the window: rho^max - Gamma_psi(t) - rho^t_j(t) >= 0 for every t in T_wdw and every j, so that
  rho_hat_psi > rho^max - Gamma_psi => rho_hat_j - rho^t_j > 0 => rho_j > 0 (Assumption 5) on T_wdw;
- Assumption 9, first half: -Gamma_psi(0) < rho_hat_psi(0) - rho^max < 0;
- Assumption 7 (iii): every psi^Bound the design added has the radius :mod:`stlgen.reference.psi_bound` derives.

``check_design(design) -> DesignCheck`` (a typed, immutable report); ``assert_design_sound(design)`` raises
:class:`DesignCheckError` listing every failed rule.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stlgen.reference import bounds as rb
from stlgen.reference.psi_bound import check_psi_bounds
from stlgen.stl.forms import Ball, Relative
from stlgen.stl.syntax import Always, Eventually, Negation

#: relative tolerance of comparisons between the design's numbers and the independent ones (rounding only)
RTOL = 1e-9

#: the tightening kind the design must use for each literal form (a rename in design.py is one line here)
KIND_OF_FORM = {
    ("squared ball", False): "radius_squared",
    ("squared ball", True): "radius_squared_outside",
    ("norm", False): "lipschitz", ("norm", True): "lipschitz",
    ("linear", False): "lipschitz", ("linear", True): "lipschitz",
    ("general", False): "lipschitz", ("general", True): "lipschitz",
}


@dataclass(frozen=True)
class RuleCheck:
    """One rule for one task (``task`` = owner, None for observers) and conjunct (1-based, None for the task)."""

    rule: str
    assumption: int | None   # the paper's number, None for rules of the text (windows, rho^opt)
    task: str | None
    conjunct: int | None
    holds: bool
    margin: float            # >= 0 when it holds: how much room is left
    time: float | None
    detail: str


@dataclass(frozen=True)
class DesignCheck:
    checks: tuple[RuleCheck, ...]

    @property
    def ok(self) -> bool:
        return all(c.holds for c in self.checks)

    @property
    def failures(self) -> tuple[RuleCheck, ...]:
        return tuple(c for c in self.checks if not c.holds)

    def of(self, rule: str, task: str | None = None) -> tuple[RuleCheck, ...]:
        return tuple(c for c in self.checks if c.rule == rule and (task is None or c.task == task))


class DesignCheckError(AssertionError):
    """The design breaks a rule of the paper; the message lists every failed rule with its numbers."""


def _rule(rule, assumption, task, conjunct, margin, time, detail, holds=None) -> RuleCheck:
    margin = float(margin)
    ok = bool(margin >= 0) if holds is None else bool(holds)
    return RuleCheck(rule, assumption, task, conjunct, ok, margin, None if time is None else float(time), detail)


def _form_key(literal) -> tuple[str, bool]:
    form = literal.predicate.form if isinstance(literal, Negation) else literal.form
    neg = isinstance(literal, Negation)
    if isinstance(form, (Ball, Relative)):
        return ("squared ball" if form.squared else "norm", neg)
    return (type(form).__name__.lower(), neg)


def time_grids(design, samples: int = 2001):
    """The horizon [0, t_end], and a tail to 10 t_end + 10 and t = 1e6 (Assumption 6 is for all t >= 0)."""
    t_end = max(design.problem.simulation.t_end, 1e-9)
    horizon = np.linspace(0.0, t_end, samples)
    return horizon, np.concatenate([np.linspace(t_end, 10 * t_end + 10, 200), [1e6]])


def check_observers(design, couplings, samples: int = 2001) -> tuple[list[RuleCheck], dict[str, np.ndarray]]:
    """Estimator sets, Assumption 9 (second half), delta_r(t); returns the checks and delta on the grid."""
    problem, checks = design.problem, []
    horizon, tail = time_grids(design, samples)
    grid = np.concatenate([horizon, tail])
    deltas: dict[str, np.ndarray] = {}
    for r, cp in couplings.items():
        have = tuple(i for i in cp.estimators if (i, r) in design.observer_funnels)
        checks.append(_rule("estimators", None, None, None, 0 if have == cp.estimators else -1, None,
                            f"agent {r}: k-hop estimators {list(cp.estimators)}, observers in the design {list(have)}"))
        if have != cp.estimators:
            continue
        x_r = np.asarray(problem.agent(r).initial_state, float)
        err0 = np.array([np.asarray(problem.initial_estimate(i, r), float) - x_r for i in cp.estimators])
        xi0 = cp.matrix @ err0                              # rows: estimators, columns: coordinates
        for k, i in enumerate(cp.estimators):
            rho0 = float(rb.funnel_value(design.observer_funnels[(i, r)], 0.0)[0])
            worst = float(np.max(np.abs(xi0[k])))
            checks.append(_rule("observer initialisation", 9, None, None, rho0 - worst, 0.0,
                                f"estimator {i} of {r}: max_c |xi(0)| = {worst:.6g} < rho(0) = {rho0:.6g}",
                                holds=worst < rho0))
        delta = rb.error_bound(problem, cp, design.observer_funnels, grid)
        deltas[r] = delta
        theirs = np.asarray(design.error_bounds[r].value(grid), float) if r in design.error_bounds else -np.inf * delta
        gap = theirs - delta + RTOL * np.maximum(1.0, delta)
        at = int(np.argmin(gap))
        checks.append(_rule("error bound delta_r", 5, None, None, gap[at], grid[at],
                            f"agent {r}: design delta = {theirs[at]:.6g}, sqrt(n) ||rho|| / lambda_min(M) = "
                            f"{delta[at]:.6g} (lambda_min = {cp.lambda_min:.6g})"))
    return checks, deltas


def _window_rules(formula, td, explicit_t_star) -> tuple[list[RuleCheck], tuple[float, float]]:
    a, b, (w0, w1), ts = formula.a, formula.b, td.window, td.t_star
    tol = 1e-12 * max(1.0, abs(b))
    if isinstance(formula, Always):
        want = (a, b)
        ok_t = (0 <= ts <= a + tol) if explicit_t_star else abs(ts - a) <= tol
        text = f"G[{a:g},{b:g}]: t* = {ts:g} (rule: {'in [0, a]' if explicit_t_star else 'a'})"
    elif isinstance(formula, Eventually):
        want = (ts, ts)
        ok_t = a - tol <= ts <= b + tol
        text = f"F[{a:g},{b:g}]: t* = {ts:g} in [a, b], T_wdw = {{t*}}"
    else:
        s = w0 - formula.c
        want = (s + formula.c, s + formula.d)
        ok_t = a - tol <= s <= b + tol and abs(ts - w0) <= tol
        text = (f"F[{a:g},{b:g}]G[{formula.c:g},{formula.d:g}]: s = {s:g} in [a, b], t* = {ts:g} = s + c, "
                f"T_wdw = [s + c, s + d] = [{want[0]:g}, {want[1]:g}]")
    ok_w = abs(w0 - want[0]) <= tol and abs(w1 - want[1]) <= tol
    return ([_rule("t*", None, td.agent, None, 0 if ok_t else -1, ts, text),
             _rule("T_wdw", None, td.agent, None, 0 if ok_w else -1, None,
                   f"design window [{w0:g}, {w1:g}], rule [{want[0]:g}, {want[1]:g}]")], want)


def _owner_view(problem, owner, agents) -> dict[str, np.ndarray]:
    """x(0) as the owner knows it: true states of itself and its neighbours, its initial estimates of the others."""
    est = set(rb.estimated_agents(problem, owner, agents))
    return {a: np.asarray(problem.initial_estimate(owner, a) if a in est else problem.agent(a).initial_state, float)
            for a in agents}


def check_task(design, owner: str, couplings, deltas, samples: int = 2001) -> list[RuleCheck]:
    """Every rule of Sections 3-4 for the task of ``owner`` (see the module docstring)."""
    problem = design.problem
    task, td = problem.task_of(owner), design.tasks[owner]
    formula, eta = task.formula, design.smoothness
    literals = formula.body.literals
    explicit = problem.design.tasks.get(owner)
    checks, (w0, w1) = _window_rules(formula, td, explicit is not None and explicit.t_star is not None)
    horizon, tail = time_grids(design, samples)
    window = np.linspace(w0, w1, 401) if w1 > w0 else np.array([w0])
    grid = np.concatenate([horizon, tail, window])
    in_wdw = slice(len(horizon) + len(tail), None)
    estimated = set(rb.estimated_agents(problem, owner, formula.body.agents))
    bounds_all = {r: rb.error_bound(problem, cp, design.observer_funnels, grid)
                  for r, cp in couplings.items() if r in estimated and r in deltas}
    view = _owner_view(problem, owner, formula.body.agents)
    checks += _optimum_rules(problem, owner, td, literals, eta, view)
    gammas, rts = [], []
    for j, (lit, cd) in enumerate(zip(literals, td.conjuncts, strict=True), start=1):
        rules, curves = _conjunct_rules(design, owner, td, j, lit, cd, estimated, bounds_all, grid, in_wdw, (w0, w1))
        checks += rules
        if curves is not None:
            gammas.append(curves[0])
            rts.append(curves[1])
    if len(rts) != len(literals):
        return checks
    return checks + _funnel_rules(owner, td, literals, eta, view, np.array(gammas), rts, grid, window, in_wdw)


def _optimum_rules(problem, owner: str, td, literals, eta: float, view) -> list[RuleCheck]:
    """rho^opt by a second method, 0 < rho^max < rho^opt (Section 4), and the design's rho^opt not above it."""
    opt, how = rb.optimum(problem, literals, eta, starts=[np.concatenate(list(view.values()))])
    checks = [_rule("0 < rho_max < rho_opt", None, owner, None, min(td.rho_max, opt - td.rho_max), None,
                    f"rho_max = {td.rho_max:.6g}, rho_opt = {opt:.6g} ({how})",
                    holds=0 < td.rho_max < opt)]
    over = td.rho_opt - opt
    checks.append(_rule("rho_opt not overstated", None, owner, None,
                        0.0 if over <= RTOL * max(1.0, abs(opt)) else -over, None,
                        f"design rho_opt = {td.rho_opt:.6g}, independent {opt:.6g} ({how})"))
    return checks


def _conjunct_rules(design, owner: str, td, j: int, lit, cd, estimated, bounds_all, grid, in_wdw,
                    wdw: tuple[float, float]) -> tuple[list[RuleCheck], tuple[np.ndarray, np.ndarray] | None]:
    """Conjunct ``j``: its tightening exists, has the form's kind and is sound (Assumption 5), gamma_j is a
    prescribed performance function, and rho^max - max over T_wdw of rho^t_j > 0 (Assumption 8). Returns the checks
    and (gamma_j, rho^t_j) on ``grid``, or None when there is no tightening."""
    weights = rb.tightening_weights(lit, estimated)
    used = [a for a, _w in weights or ()]
    if weights is None or any(a not in bounds_all for a in used):
        return [_rule("tightening exists", 5, owner, j, -1, None,
                      f"{lit.text}: estimated without a Lipschitz bound or an observer")], None
    d = sum((w * bounds_all[a] for a, w in weights), np.zeros_like(grid))
    sound = rb.sound_tightening(lit, d)
    want_kind = KIND_OF_FORM[_form_key(lit)] if used else "none"
    checks = [_rule("tightening kind", 5, owner, j, 0 if cd.tightening.kind == want_kind else -1, None,
                    f"{lit.text}: design {cd.tightening.kind!r}, form gives {want_kind!r}")]
    rt = np.asarray(cd.tightening.value(grid, design.error_bounds), float)
    gap = rt - sound + RTOL * np.maximum(1.0, np.abs(sound))
    at = int(np.argmin(gap))
    checks.append(_rule("tightening sound", 5, owner, j, gap[at], grid[at],
                        f"{lit.text}: design rho^t = {rt[at]:.6g} >= sound rho^t = {sound[at]:.6g}"))
    f = cd.funnel
    checks.append(_rule("gamma is a prescribed performance function", None, owner, j,
                        min(f.gamma_inf, f.gamma0 - f.gamma_inf, f.decay), None,
                        f"gamma0 = {f.gamma0:.6g} >= gamma_inf = {f.gamma_inf:.6g} > 0, decay = {f.decay:.6g} >= 0",
                        holds=f.gamma_inf > 0 and f.gamma0 >= f.gamma_inf and f.decay >= 0))
    gamma = (f.gamma0 - f.gamma_inf) * np.exp(-f.decay * grid) + f.gamma_inf
    worst = float(np.max(rt[in_wdw]))
    checks.append(_rule("rho_max - max over T_wdw of rho^t > 0", 8, owner, j, td.rho_max - worst, None,
                        f"{lit.text}: rho_max = {td.rho_max:.6g}, max rho^t on [{wdw[0]:g}, {wdw[1]:g}] = {worst:.6g}",
                        holds=td.rho_max - worst > 0))
    return checks, (gamma, rt)


def _funnel_rules(owner: str, td, literals, eta: float, view, gammas: np.ndarray, rts, grid, window,
                  in_wdw) -> list[RuleCheck]:
    """Gamma_j > 0 and Gamma_psi > 0 (Assumption 6), the chain on T_wdw (Assumption 5) and the task's
    initialisation -Gamma_psi(0) < rho_hat_psi(0) - rho^max < 0 (Assumption 9, first half)."""
    checks = []
    big_gamma = gammas - np.array(rts)
    gamma_psi = rb.smooth_min(big_gamma, eta) if len(literals) > 1 else big_gamma[0]
    for j in range(len(literals)):
        at = int(np.argmin(big_gamma[j]))
        checks.append(_rule("Gamma_j > 0", 6, owner, j + 1, big_gamma[j][at], grid[at],
                            f"min Gamma_j = {big_gamma[j][at]:.6g}", holds=big_gamma[j][at] > 0))
        chain = td.rho_max - gamma_psi[in_wdw] - rts[j][in_wdw]
        at = int(np.argmin(chain))
        checks.append(_rule("chain on T_wdw", 5, owner, j + 1, chain[at] + 1e-12, window[at],
                            f"rho_max - Gamma_psi - rho^t_j = {chain[at]:.6g} (rho_hat_psi > rho_max - Gamma_psi "
                            "=> rho_hat_j - rho^t_j > 0 => rho_j > 0)"))
    at = int(np.argmin(gamma_psi))
    checks.append(_rule("Gamma_psi > 0", 6, owner, None, gamma_psi[at], grid[at],
                        f"min Gamma_psi = {gamma_psi[at]:.6g}", holds=gamma_psi[at] > 0))
    rho0 = float(rb.smooth_min([rb.literal_value(lit, view) for lit in literals], eta))
    e0 = (rho0 - td.rho_max) / gamma_psi[0]
    checks.append(_rule("task initialisation", 9, owner, None, min(e0 + 1.0, -e0), 0.0,
                        f"-Gamma_psi(0) = {-gamma_psi[0]:.6g} < rho_hat(0) - rho_max = {rho0 - td.rho_max:.6g} < 0",
                        holds=-1.0 < e0 < 0.0))
    return checks


def check_design(design, samples: int = 2001) -> DesignCheck:
    """All rules for the observers and every task (module docstring), as one immutable report."""
    couplings = rb.couplings(design.problem)
    checks, deltas = check_observers(design, couplings, samples)
    for task in design.problem.tasks:
        if task.agent not in design.tasks:
            checks.append(_rule("task designed", None, task.agent, None, -1, None, "the design has no funnel for it"))
            continue
        checks += check_task(design, task.agent, couplings, deltas, samples)
    checks += check_psi_bounds(design, _rule)
    return DesignCheck(tuple(checks))


def assert_design_sound(design, samples: int = 2001) -> DesignCheck:
    """:func:`check_design`, raising :class:`DesignCheckError` that lists every failed rule."""
    report = check_design(design, samples)
    if not report.ok:
        lines = [f"{c.rule} (Assumption {c.assumption})" if c.assumption else c.rule for c in report.failures]
        raise DesignCheckError("the design breaks the paper's rules:\n" + "\n".join(
            f"  {name}; task {c.task}, conjunct {c.conjunct}, margin {c.margin:.4g}"
            + (f" at t = {c.time:.4g}" if c.time is not None else "") + f": {c.detail}"
            for name, c in zip(lines, report.failures, strict=True)))
    return report
