"""The curated semantic mutants of :mod:`mutation` (each one a bug a correct suite must catch).

Every mutant names its file, one exact snippet of the current source and its replacement, and the tests that
should kill it (fast, discriminating ones first: pytest runs with -x). After a refactoring a snippet that no longer
matches is reported "not applicable" and must be re-targeted here.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    original: str
    replacement: str
    tests: tuple[str, ...]
    why: str


CHECK = "tests/reference/test_design_check.py"
SOUND = "tests/design/test_soundness.py"
E2E = ("tests/e2e/test_operators_e2e.py::test_operator_designed_compiled_simulated_in_both_backends_and_verified",
       "tests/e2e/test_operators_e2e.py::test_eventually_always_needs_its_whole_inner_window")
DESIGN = (CHECK, SOUND, "tests/design/test_design.py")
PAPER = "tests/design/test_assumptions_paper.py"
GENERATED = "tests/e2e/test_generated_problems.py"
DECIDE = "tests/design/test_assumptions_decide.py"
ANALYSIS = ("tests/analysis/test_analysis.py", CHECK)
LAWS = ("tests/reference/test_reference.py", "tests/codegen/test_codegen.py", *E2E)
SEMANTICS = ("tests/stl/test_semantics.py", "tests/verify/test_verify.py", SOUND)
VERIFY = ("tests/verify/test_verify.py",
          "tests/e2e/test_operators_e2e.py::test_verification_rejects_a_broken_observer_bound_and_a_failed_run", *E2E)


def _m(name, file, original, replacement, tests, why):
    return Mutant(name, file, original, replacement, tuple(tests), why)


AS = "stlgen/analysis/assumptions.py"
A, L, S, ST, V = ("stlgen/analysis/graphs.py", "stlgen/laws/kernels.py", "stlgen/stl/syntax.py",
                  "stlgen/stl/semantics.py", "stlgen/verify/verdict.py")
# the design stage, one module per concept of the paper (stlgen/design/assembly.py only assembles them)
OD, TG, FN, TD, TC, OP = ("stlgen/design/observer.py", "stlgen/design/tightening.py", "stlgen/design/funnels.py",
                          "stlgen/design/task.py", "stlgen/design/checks/task_checks.py", "stlgen/design/optimum.py")
# the STL robustness in CasADi and the predicate forms; the laws' observer and task kernels
RB, FO, LO, LT = "stlgen/stl/robustness.py", "stlgen/stl/forms.py", "stlgen/laws/observer.py", "stlgen/laws/task.py"
EX, RE, WP = ("stlgen/design/checks/existence.py", "stlgen/design/checks/reach.py",
              "stlgen/design/checks/well_posedness.py")
DT = "stlgen/design/checks/determinant.py"
# the temporal operators on samples (split from stlgen/stl/semantics.py)
TE = "stlgen/stl/temporal.py"

MUTANTS: tuple[Mutant, ...] = (
    # --- the seven of issue 13's table -------------------------------------------------------------------------
    _m("input_sign", L, "u = -ca.mtimes(agent.input_matrix(x).T, total)",
       "u = ca.mtimes(agent.input_matrix(x).T, total)", LAWS, "u = +g^T sum of terms (sign of the control law)"),
    _m("smooth_min_mean", ST, "total = np.sum(np.exp(-eta * (v - shift)), axis=axis, keepdims=True)",
       "total = np.mean(np.exp(-eta * (v - shift)), axis=axis, keepdims=True)", SEMANTICS,
       "smooth min with the mean: no longer a lower bound"),
    _m("observer_decay_0.8", OD, "funnel = ObserverFunnel(i, r, float(rho0), o.floor, o.decay, xi0)",
       "funnel = ObserverFunnel(i, r, float(rho0), o.floor, 0.8 * o.decay, xi0)", DESIGN,
       "observer funnel decays slower than the error bound assumes"),
    _m("fg_inner_window_one_instant", TD, "return t1 + formula.c, (t1 + formula.c, t1 + formula.d)",
       "return t1 + formula.d, (t1 + formula.d, t1 + formula.d)",
       (CHECK + "::test_every_operator_obeys_every_rule", CHECK, *E2E),
       "F[a,b]G[c,d] enforced at one instant instead of on [t*+c, t*+d]"),
    _m("negated_ball_concave", TC, 'kinds.append(f"negated norm ball {lit.text!r} (convex, not concave)")\n'
       "            concave = False",
       'kinds.append(f"negated norm ball {lit.text!r} (convex, not concave)")\n            concave = True', DESIGN,
       "a negated ball reported concave (Assumption 7 (i) passes)"),
    _m("lipschitz_halved", TG, "tuple((a, float(form.lipschitz)) for a in used)",
       "tuple((a, 0.5 * float(form.lipschitz)) for a in used)", (SOUND, *DESIGN),
       "Lipschitz tightening halved (unsound)"),
    _m("outside_ball_minus", FN, "return 2.0 * self.radius * d + d * d", "return 2.0 * self.radius * d - d * d",
       (SOUND, *DESIGN), "ball seen from outside: 2 R delta - delta^2 instead of + (unsound)"),
    # --- design stage: bounds and tightenings (funnels, tightening, observer_design) -----------------------------
    _m("ball_unsaturated", FN, "return self.radius**2 - np.maximum(self.radius - d, 0.0) ** 2",
       "return 2.0 * self.radius * d - d * d", DESIGN, "2 R d - d^2 beyond d = R (falls below R^2: unsound)"),
    _m("linear_weight_inf_norm", TG, "float(np.linalg.norm(coef[a]))", "float(np.max(np.abs(coef[a])))", DESIGN,
       "half-space weight by the max norm instead of the 2-norm (unsound)"),
    _m("norm_ball_untightened", TG, 'if not form.squared:\n            return Tightening("lipschitz", 0.0, w)',
       'if not form.squared:\n            return Tightening("none", 0.0, ())', DESIGN,
       "non-squared norms of estimated agents not tightened"),
    _m("error_bound_no_sqrt_n", OD, "scale=math.sqrt(n_r) / lambda_min,", "scale=1.0 / lambda_min,",
       DESIGN, "delta_r without the sqrt(n_r) of the coordinates"),
    _m("observer_rho0_inside", OD, "(1.0 + o.margin) * xi0 + o.floor", "o.margin * xi0 + o.floor", DESIGN,
       "rho(0) below the initial consensus error (Assumption 9)"),
    _m("consensus_relay_estimate", OD, "xi += own - np.array(problem.agent(r).initial_state)",
       "xi += own - np.array(problem.initial_estimate(_l, r))", DESIGN,
       "xi(0) with the relay's estimate instead of the relayed true state"),
    # --- design stage: windows, rho_max, verdicts (task_design, optimum, task_checks, observer_design) -----------
    _m("always_t_star_b", TD, "t_star = formula.a if explicit.t_star is None else explicit.t_star",
       "t_star = formula.b if explicit.t_star is None else explicit.t_star", DESIGN, "G[a,b] with t* = b"),
    _m("eventually_window_a", TD, "return t_star, (t_star, t_star)", "return t_star, (formula.a, formula.a)",
       (CHECK, *E2E), "F[a,b]: T_wdw at a while the funnel reaches at t*"),
    _m("rho_max_above_opt", TD, "rho_max = problem.design.rho_max_fraction * top", "rho_max = 1.2 * rho_opt",
       DESIGN, "rho_max above rho_opt"),
    _m("ball_optimum_doubled", OP, "        return float(form.bound)\n", "        return 2.0 * float(form.bound)\n",
       DESIGN, "rho_opt of a ball overstated"),
    _m("verdict_assumption_8", TC, "bool(np.all(td.rho_max - worst_rt > 0))", "True",
       ("tests/design/test_assumptions_paper.py::test_window_tightening_failure_is_the_task_line_itself", *DESIGN),
       "Assumption 8 (rho_max above the tightening in T_wdw) never fails"),
    _m("verdict_gamma_positive", TC, "bool(np.all(gpsi > 0))", "True", DESIGN, "Assumption 6 never fails"),
    _m("verdict_initialisation", TC, "bool(-1.0 < e0 < 0.0)", "True", DESIGN, "Assumption 9 (task) never fails"),
    _m("verdict_observer_init", OD, "worst_ratio < 1.0,", "True,", DESIGN, "Assumption 9 (observer) never fails"),
    # --- design stage: the soundness checks (existence, reach, optimum, well_posedness) --------------------------
    _m("existence_gram_always_passes", EX, "ok = bool(ratio > RELATIVE_FLOOR)", "ok = True", (PAPER,),
       "Assumption 1 (ii): a state-dependent g g^T singular somewhere in the funnels' region passes"),
    _m("existence_constant_gram_always_passes", EX, "return AssumptionCheck(1, title, ratio > RELATIVE_FLOOR,",
       "return AssumptionCheck(1, title, True,", (PAPER,),
       "Assumption 1 (ii): a constant singular g g^T passes"),
    _m("determinant_zero_ignored", DT, "            return DeterminantCheck(False,", "            return None and (",
       (DECIDE,), "Assumption 1 (ii): a zero of det(g g^T) crossing the region is not seen"),
    _m("reach_max_over_extreme_points", RE, "worst = min(worst, -float(best[\"f\"]))",
       "worst = max(worst, -float(best[\"f\"])) if math.isfinite(worst) else -float(best[\"f\"])",
       (PAPER, *DESIGN), "Assumption 7 (i) reach: max instead of min over the extreme points of R_H (optimistic)"),
    _m("optimum_failed_status_accepted", OP, "if stats.get(\"success\") and not on_box and math.isfinite(val)",
       "if not on_box and math.isfinite(val)", (PAPER, *DESIGN),
       "rho_opt from an IPOPT solve that failed (its last iterate taken as the sup)"),
    _m("well_posed_always", WP, "    if moving is None:\n        return \"bounded\", [], []",
       "    if True:\n        return \"bounded\", [], []", (PAPER, *DESIGN, GENERATED),
       "Assumption 7 (iii): every conjunction of balls / half-spaces reported well-posed"),
    # --- analysis.py ----------------------------------------------------------------------------------------------
    _m("khop_includes_neighbours", A, "if d >= 2], order)", "if d >= 1], order)", ANALYSIS,
       "k-hop set with the direct neighbours"),
    _m("H_doubled", A, "m[idx[i], idx[i]] += len(relays)", "m[idx[i], idx[i]] += 2 * len(relays)", ANALYSIS,
       "H_r doubled: lambda_min overstated, delta understated"),
    _m("lambda_max", A, "lam = float(np.min(np.linalg.eigvalsh(m)))", "lam = float(np.max(np.linalg.eigvalsh(m)))",
       ANALYSIS, "lambda_max instead of lambda_min"),
    _m("verdict_connected", AS, "if len(components) == 1:", "if len(components) >= 1:", ANALYSIS,
       "Assumption 2 (connected G_C) never fails"),
    _m("verdict_acyclic", AS, "if nx.is_directed_acyclic_graph(no_loops):", "if True:", ANALYSIS,
       "Assumption 3 (acyclic G_T) never fails"),
    _m("verdict_intra_cluster", AS, "cluster_of[j] == cluster_of[i] and j not in comm_nb[i]",
       "cluster_of[j] != cluster_of[i] and j not in comm_nb[i]", ANALYSIS, "Assumption 4 checked across clusters"),
    _m("no_estimation", A, "tuple(j for j in task_nb[i] if j not in comm_nb[i])",
       "tuple(j for j in task_nb[i] if j not in comm_nb[i] and j == i)", ANALYSIS,
       "no task neighbour is estimated"),
    # --- stl.py ---------------------------------------------------------------------------------------------------
    _m("ball_centre_sign", RB, "v = states[form.agent] - c", "v = states[form.agent] + c", LAWS,
       "symbolic ball around -c"),
    _m("linear_sign", RB, "return b - total", "return b + total", LAWS, "symbolic half-space with the wrong sign"),
    _m("negation_dropped", RB, "return -predicate_expression(literal.predicate.form, states, numbers)",
       "return predicate_expression(literal.predicate.form, states, numbers)", LAWS, "symbolic negation dropped"),
    _m("smooth_min_sx_mean", RB, "return m - ca.log(ca.sum1(ca.exp(-eta * (values - m)))) / eta",
       "return m - ca.log(ca.sum1(ca.exp(-eta * (values - m))) / values.numel()) / eta", (SOUND, *LAWS),
       "symbolic smooth min with the mean"),
    _m("fg_semantic_window", S, "return (formula.a + formula.c, formula.b + formula.d)",
       "return (formula.a + formula.c, formula.b + formula.c)", SEMANTICS, "window of F[a,b]G[c,d] ends at b + c"),
    _m("squared_radius", FO, "    def radius(self) -> float:\n        return math.sqrt(self.bound) if self.squared "
       "else self.bound\n\n    def describe(self) -> str:\n        c = ",
       "    def radius(self) -> float:\n        return self.bound if self.squared else self.bound\n\n"
       "    def describe(self) -> str:\n        c = ", DESIGN, "radius of a squared ball = its bound"),
    # --- semantics.py ---------------------------------------------------------------------------------------------
    _m("semantic_ball_centre", ST, "return form.bound - _norm_term(x - c, form.squared)",
       "return form.bound - _norm_term(x + c, form.squared)", SEMANTICS, "exact ball around -c"),
    _m("semantic_negation", ST, "return -predicate_values(literal.predicate.form, states)",
       "return predicate_values(literal.predicate.form, states)", SEMANTICS, "exact negation dropped"),
    _m("semantic_norm_squared_swapped", ST, "return sq if squared else np.sqrt(sq)",
       "return sq if not squared else np.sqrt(sq)", SEMANTICS, "squared and plain norms swapped"),
    _m("semantic_always_max", TE, "np.argmin(part) if isinstance(formula, Always) else np.argmax(part)",
       "np.argmax(part) if isinstance(formula, Always) else np.argmax(part)", SEMANTICS, "G evaluated as F"),
    _m("semantic_fg_min", TE, "best = int(np.argmax(inner))", "best = int(np.argmin(inner))", SEMANTICS,
       "F[a,b]G[c,d] evaluated as G G"),
    # --- verify.py ------------------------------------------------------------------------------------------------
    _m("verify_observer_bound", V, "observer_ok = worst < 1.0", "observer_ok = worst < 10.0", VERIFY,
       "observer bound violations accepted"),
    _m("verify_ignores_run_status", V, "satisfied = result.ok and observer_ok and", "satisfied = observer_ok and",
       VERIFY, "a failed run reported satisfied"),
    # --- laws.py --------------------------------------------------------------------------------------------------
    _m("laws_outside_ball_minus", LT, "return 2 * radius * d + d * d", "return 2 * radius * d - d * d", LAWS,
       "compiled tightening of a ball seen from outside with - d^2"),
    _m("laws_observer_gain", LO, "return ca.log(2.0 / (1.0 - e * e))", "return ca.log(2.0 / (1.0 + e * e))", LAWS,
       "observer gain J(e) with 1 + e^2"),
    _m("laws_task_jacobian_sign", LT, "jac = -1.0 / (e * (e + 1.0))", "jac = 1.0 / (e * (e + 1.0))", LAWS,
       "task transformation Jacobian with the wrong sign"),
    _m("laws_gamma_plus_tightening", LT, "tightened = [gamma - _tightening(", "tightened = [gamma + _tightening(", LAWS,
       "compiled Gamma_j = gamma_j + rho^t_j"),
)
