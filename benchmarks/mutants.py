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


CHECK = "tests/test_design_check.py"
SOUND = "tests/test_soundness.py"
E2E = ("tests/test_operators_e2e.py::test_operator_designed_compiled_simulated_in_both_backends_and_verified",
       "tests/test_operators_e2e.py::test_eventually_always_needs_its_whole_inner_window")
DESIGN = (CHECK, SOUND, "tests/test_design.py")
ANALYSIS = ("tests/test_analysis.py", CHECK)
LAWS = ("tests/test_reference.py", "tests/test_codegen.py", *E2E)
SEMANTICS = ("tests/test_semantics.py", "tests/test_verify.py", SOUND)
VERIFY = ("tests/test_verify.py",
          "tests/test_operators_e2e.py::test_verification_rejects_a_broken_observer_bound_and_a_failed_run", *E2E)


def _m(name, file, original, replacement, tests, why):
    return Mutant(name, file, original, replacement, tuple(tests), why)


D, A, L, S, ST, V = ("stlgen/design.py", "stlgen/analysis.py", "stlgen/laws.py", "stlgen/stl.py",
                     "stlgen/semantics.py", "stlgen/verify.py")

MUTANTS: tuple[Mutant, ...] = (
    # --- the seven of issue 13's table -------------------------------------------------------------------------
    _m("input_sign", L, "u = -ca.mtimes(agent.input_matrix(x).T, total)",
       "u = ca.mtimes(agent.input_matrix(x).T, total)", LAWS, "u = +g^T sum of terms (sign of the control law)"),
    _m("smooth_min_mean", ST, "total = np.sum(np.exp(-eta * (v - shift)), axis=axis, keepdims=True)",
       "total = np.mean(np.exp(-eta * (v - shift)), axis=axis, keepdims=True)", SEMANTICS,
       "smooth min with the mean: no longer a lower bound"),
    _m("observer_decay_0.8", D, "funnels[(i, r)] = ObserverFunnel(i, r, float(rho0), o.floor, o.decay, xi0)",
       "funnels[(i, r)] = ObserverFunnel(i, r, float(rho0), o.floor, 0.8 * o.decay, xi0)", DESIGN,
       "observer funnel decays slower than the error bound assumes"),
    _m("fg_inner_window_one_instant", D, "t_star, wdw = t1 + formula.c, (t1 + formula.c, t1 + formula.d)",
       "t_star, wdw = t1 + formula.d, (t1 + formula.d, t1 + formula.d)",
       (CHECK + "::test_every_operator_obeys_every_rule", CHECK, *E2E),
       "F[a,b]G[c,d] enforced at one instant instead of on [t*+c, t*+d]"),
    _m("negated_ball_concave", D, 'kinds.append("negated norm ball (not concave)")\n            concave = False',
       'kinds.append("negated norm ball (not concave)")\n            concave = True', DESIGN,
       "a negated ball reported concave (Assumption 7 passes)"),
    _m("lipschitz_halved", D, "tuple((a, float(form.lipschitz)) for a in used)",
       "tuple((a, 0.5 * float(form.lipschitz)) for a in used)", (SOUND, *DESIGN),
       "Lipschitz tightening halved (unsound)"),
    _m("outside_ball_minus", D, "return 2.0 * self.radius * d + d * d", "return 2.0 * self.radius * d - d * d",
       (SOUND, *DESIGN), "ball seen from outside: 2 R delta - delta^2 instead of + (unsound)"),
    # --- design.py: bounds and tightenings -----------------------------------------------------------------------
    _m("ball_unsaturated", D, "return self.radius**2 - np.maximum(self.radius - d, 0.0) ** 2",
       "return 2.0 * self.radius * d - d * d", DESIGN, "2 R d - d^2 beyond d = R (falls below R^2: unsound)"),
    _m("linear_weight_inf_norm", D, "float(np.linalg.norm(coef[a]))", "float(np.max(np.abs(coef[a])))", DESIGN,
       "half-space weight by the max norm instead of the 2-norm (unsound)"),
    _m("norm_ball_untightened", D, 'if not form.squared:\n            return Tightening("lipschitz", 0.0, w)',
       'if not form.squared:\n            return Tightening("none", 0.0, ())', DESIGN,
       "non-squared norms of estimated agents not tightened"),
    _m("error_bound_no_sqrt_n", D, "scale=math.sqrt(n_r) / coupling.lambda_min,", "scale=1.0 / coupling.lambda_min,",
       DESIGN, "delta_r without the sqrt(n_r) of the coordinates"),
    _m("observer_rho0_inside", D, "(1.0 + o.margin) * xi0 + o.floor", "o.margin * xi0 + o.floor", DESIGN,
       "rho(0) below the initial consensus error (Assumption 9)"),
    _m("consensus_relay_estimate", D, "xi += own - np.array(problem.agent(r).initial_state)",
       "xi += own - np.array(problem.initial_estimate(_l, r))", DESIGN,
       "xi(0) with the relay's estimate instead of the relayed true state"),
    # --- design.py: windows, rho_max, verdicts -------------------------------------------------------------------
    _m("always_t_star_b", D, "t_star = formula.a if explicit.t_star is None else explicit.t_star",
       "t_star = formula.b if explicit.t_star is None else explicit.t_star", DESIGN, "G[a,b] with t* = b"),
    _m("eventually_window_a", D, "wdw = (t_star, t_star)", "wdw = (formula.a, formula.a)", (CHECK, *E2E),
       "F[a,b]: T_wdw at a while the funnel reaches at t*"),
    _m("rho_max_above_opt", D, "rho_max = problem.design.rho_max_fraction * rho_opt", "rho_max = 1.2 * rho_opt",
       DESIGN, "rho_max above rho_opt"),
    _m("ball_optimum_doubled", D, "        return form.bound\n", "        return 2.0 * form.bound\n", DESIGN,
       "rho_opt of a ball overstated"),
    _m("verdict_assumption_8", D, "bool(np.all(rho_max - worst_rt > 0))", "True", DESIGN,
       "Assumption 8 never fails"),
    _m("verdict_gamma_positive", D, "bool(np.all(gpsi > 0))", "True", DESIGN, "Assumption 6 never fails"),
    _m("verdict_initialisation", D, "bool(-1.0 < e0 < 0.0)", "True", DESIGN, "Assumption 9 (task) never fails"),
    _m("verdict_observer_init", D, "worst_ratio < 1.0,", "True,", DESIGN, "Assumption 9 (observer) never fails"),
    # --- analysis.py ----------------------------------------------------------------------------------------------
    _m("khop_includes_neighbours", A, "if d >= 2], order)", "if d >= 1], order)", ANALYSIS,
       "k-hop set with the direct neighbours"),
    _m("H_doubled", A, "m[idx[i], idx[i]] += len(relays)", "m[idx[i], idx[i]] += 2 * len(relays)", ANALYSIS,
       "H_r doubled: lambda_min overstated, delta understated"),
    _m("lambda_max", A, "lam = float(np.min(np.linalg.eigvalsh(m)))", "lam = float(np.max(np.linalg.eigvalsh(m)))",
       ANALYSIS, "lambda_max instead of lambda_min"),
    _m("verdict_connected", A, "if len(components) == 1:", "if len(components) >= 1:", ANALYSIS,
       "Assumption 2 (connected G_C) never fails"),
    _m("verdict_acyclic", A, "if nx.is_directed_acyclic_graph(no_loops):", "if True:", ANALYSIS,
       "Assumption 3 (acyclic G_T) never fails"),
    _m("verdict_intra_cluster", A, "cluster_of[j] == cluster_of[i] and j not in comm_nb[i]",
       "cluster_of[j] != cluster_of[i] and j not in comm_nb[i]", ANALYSIS, "Assumption 4 checked across clusters"),
    _m("no_estimation", A, "tuple(j for j in task_nb[i] if j not in comm_nb[i])",
       "tuple(j for j in task_nb[i] if j not in comm_nb[i] and j == i)", ANALYSIS,
       "no task neighbour is estimated"),
    # --- stl.py ---------------------------------------------------------------------------------------------------
    _m("ball_centre_sign", S, "v = states[form.agent] - c", "v = states[form.agent] + c", LAWS,
       "symbolic ball around -c"),
    _m("linear_sign", S, "return b - total", "return b + total", LAWS, "symbolic half-space with the wrong sign"),
    _m("negation_dropped", S, "return -predicate_expression(literal.predicate.form, states, numbers)",
       "return predicate_expression(literal.predicate.form, states, numbers)", LAWS, "symbolic negation dropped"),
    _m("smooth_min_sx_mean", S, "return m - ca.log(ca.sum1(ca.exp(-eta * (values - m)))) / eta",
       "return m - ca.log(ca.sum1(ca.exp(-eta * (values - m))) / values.numel()) / eta", (SOUND, *LAWS),
       "symbolic smooth min with the mean"),
    _m("fg_semantic_window", S, "return (formula.a + formula.c, formula.b + formula.d)",
       "return (formula.a + formula.c, formula.b + formula.c)", SEMANTICS, "window of F[a,b]G[c,d] ends at b + c"),
    _m("squared_radius", S, "    def radius(self) -> float:\n        return math.sqrt(self.bound) if self.squared "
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
    _m("semantic_always_max", ST, "np.argmin(part) if isinstance(formula, Always) else np.argmax(part)",
       "np.argmax(part) if isinstance(formula, Always) else np.argmax(part)", SEMANTICS, "G evaluated as F"),
    _m("semantic_fg_min", ST, "best = int(np.argmax(inner))", "best = int(np.argmin(inner))", SEMANTICS,
       "F[a,b]G[c,d] evaluated as G G"),
    # --- verify.py ------------------------------------------------------------------------------------------------
    _m("verify_observer_bound", V, "observer_ok = worst < 1.0", "observer_ok = worst < 10.0", VERIFY,
       "observer bound violations accepted"),
    _m("verify_ignores_run_status", V, "satisfied = result.ok and observer_ok and", "satisfied = observer_ok and",
       VERIFY, "a failed run reported satisfied"),
    # --- laws.py --------------------------------------------------------------------------------------------------
    _m("laws_outside_ball_minus", L, "rt = 2 * radius * d + d * d", "rt = 2 * radius * d - d * d", LAWS,
       "compiled tightening of a ball seen from outside with - d^2"),
    _m("laws_observer_gain", L, "return ca.log(2.0 / (1.0 - e * e))", "return ca.log(2.0 / (1.0 + e * e))", LAWS,
       "observer gain J(e) with 1 + e^2"),
    _m("laws_task_jacobian_sign", L, "jac = -1.0 / (e * (e + 1.0))", "jac = 1.0 / (e * (e + 1.0))", LAWS,
       "task transformation Jacobian with the wrong sign"),
    _m("laws_gamma_plus_tightening", L, "tightened.append(gamma - rt)", "tightened.append(gamma + rt)", LAWS,
       "compiled Gamma_j = gamma_j + rho^t_j"),
)
