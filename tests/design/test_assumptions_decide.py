"""The assumptions decide, not the simulation: each case of a design that said "ok" and then watched the run fail,
or refused a feasible problem with absurd numbers, written as a small problem (Assumptions 1 (ii), 7 (i), 7 (iii),
the reach of 7 (i), a short horizon, a design failure seen in the dt search)."""
from __future__ import annotations

import re

import pytest

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.errors import AssumptionError, SpecError
from stlgen.laws.kernels import build_laws
from stlgen.pipeline import Compiled, compile_problem
from stlgen.reference.design_check import check_design
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec_text
from stlgen.spec.scenarios import scenario_text
from stlgen.verify.certify import certify_step_size
from stlgen.verify.verdict import verify

INTEGRATOR = """
name: {name}
models:
  m:
    state: [p1, p2]
    input: 2
    f: ["{f1}", "{f2}"]
    g: [["1", "0"], ["0", "{g22}"]]
"""


def single(name, task, x0, g22="1", f2="0", t_end=2.0, dt=1e-3, extra=""):
    return load_spec_text(INTEGRATOR.format(name=name, f1="0", f2=f2, g22=g22) + f"""
agents:
  - {{id: 1, model: m, initial_state: {list(x0)}, task: "{task}"}}
simulation: {{t_end: {t_end}, dt: {dt}, save_every: 10}}
{extra}""", filename=f"{name}.yaml")


def test_singular_g_on_the_path_through_a_ball_fails_assumption_1_exactly():
    """g = diag(1, p1 - 1): lambda_min(g g^T) = 9.6e-9 passed the old absolute threshold; the zero set p1 = 1
    crosses the region the funnel takes the agent through (start (-1, 0), target around (3, 2))."""
    p = single("ball", "F[0.5,1.5]( norm(x[1] - [3, 2])^2 <= 1 )", (-1.0, 0.0), g22="p1 - 1")
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 1 and "(ii)" in str(err.value) and "exact" in str(err.value)
    assert "vanishes on p1 = 1" in str(err.value)


def test_singular_g_through_a_box_of_half_spaces_fails_assumption_1():
    """g = diag(1, p1 - 2), the task a box of four half-spaces: the old box (starts and ball centres) never saw
    the task's region; the funnels' region spans the start and the box."""
    p = single("box", "F[0.5,1.5]( x[1].p1 >= 3 & x[1].p1 <= 4 & x[1].p2 >= 3 & x[1].p2 <= 4 )", (0.0, 0.0),
               g22="p1 - 2")
    d = design(p, analyse(p), strict=False)
    (gram,) = [c for c in d.assumptions if "(ii)" in c.title]
    assert gram.holds is False and "vanishes on p1 = 2" in gram.detail
    low, high = re.search(r"region of agent 1 \(\[([-\d.e]+), ([-\d.e]+)\]", gram.detail).groups()
    assert float(low) <= 0.0 and float(high) >= 4.0  # the start and the whole box


def test_relative_threshold_of_assumption_1_ii():
    """A constant g = diag(1, 1e-4): lambda_min = 1e-8 > 0, but lambda_min / ||g||^2 = 1e-8 is below 1e-6."""
    p = single("weak", "F[0.5,1.5]( norm(x[1] - [3, 2])^2 <= 1 )", (0.0, 0.0), g22="1e-4")
    (gram,) = [c for c in design(p, analyse(p), strict=False).assumptions if "(ii)" in c.title]
    assert gram.holds is False and "lambda_min / ||g||^2 = 1e-08" in gram.detail


SADDLE = INTEGRATOR.format(name="saddle", f1="0", f2="0", g22="1") + """
agents:
  - id: 1
    model: m
    initial_state: [0.0, 0.0]
    task: "G[1.5,2]( norm(x[1] - [4, 0]) <= 3 & sqrt((x[1].p1 - x[2].p1)^2 + (x[1].p2 - x[2].p2)^2 + 1e-4) >= 0.5 )"
    lipschitz: 1.0
  - {id: 2, model: m, initial_state: [2.5, 0.0], task: "G[0,2]( norm(x[2] - [2, 0])^2 <= 1 )"}
  - {id: 3, model: m, initial_state: [1.0, 3.0]}
communication: [[1, 3], [3, 2]]
initial_estimates: {explicit: [{estimator: 1, estimated: 2, value: [2.5, 0.0]}]}
simulation: {t_end: 2.5, dt: 1.0e-4, save_every: 10}
"""


def test_saddle_of_a_general_predicate_fails_assumption_7_i():
    """Collision avoidance as a general predicate, the other agent in another cluster: a saddle on the straight
    path (the run parks there and leaves the funnel at t = 1.14) and a convex conjunct."""
    p = load_spec_text(SADDLE, filename="saddle.yaml")
    d = design(p, analyse(p), strict=False)
    concave = [c for c in d.assumptions if c.title == "task of agent 1: (i) robustness concave"]
    stationary = [c for c in d.assumptions if "(general predicates)" in c.title]
    assert [c.holds for c in concave] == [False] and "numerical" in concave[0].detail
    assert [c.holds for c in stationary] == [False]
    x = [float(v) for v in re.search(r"at x_1 = \(([-\d.e]+), ([-\d.e]+)\)", stationary[0].detail).groups()]
    # generous: the saddle is at x = (1.5, 0) up to the 1e-4 regulariser's shift (~3e-5) and the detail's 4-digit print
    # (<= 5e-5), y = 0 by symmetry; another stationary point would be off at order 1
    assert abs(x[0] - 1.5) < 1e-3 and abs(x[1]) < 1e-6  # the saddle between the start and agent 2
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 7


ESCAPE = dict(task="G[1,2]( x[1].p1 >= 3 )", x0=(0.0, 0.6), f2="p2^2", t_end=2.5)


def test_unbounded_task_gets_psi_bound_and_is_satisfied(tmp_path):
    """One half-space (rho_opt = inf) and a free coordinate that escapes in finite time (p2' = p2^2, t = 1.67):
    the Remark's psi^Bound is added, stated, re-derived by the reference, and the run satisfies the task."""
    p = single("escape", **ESCAPE)
    d = design(p, analyse(p))
    b = d.psi_bounds["1"]
    # derived: d comes from IPOPT at its default tol 1e-8 (a strongly convex objective, so d is within ~1e-8);
    # C^2 = (d + 1)^2 + A carries 2 (d + 1) = 12 times that: 1e-6 leaves a factor > 8
    assert b.bounded == ("1",) and b.centers == ((0.0, 0.6),) and b.level == 2.0 and abs(b.distance - 5.0) < 1e-6
    assert abs(b.radius ** 2 - 38.0) < 1e-6  # derived: as the line above
    line = [c for c in d.assumptions if "psi^Bound added" in c.title][0]
    assert line.holds is True and "C = 6.16441" in line.detail
    (rule,) = [c for c in check_design(d).checks if c.rule == "psi^Bound radius"]
    assert rule.holds
    laws = build_laws(d)
    res = run_compiled(d, build(generate(laws), cache_dir=tmp_path))
    assert res.ok and verify(d, res).satisfied
    ref = run_reference(d, t_end=0.05, progress=False)
    short = run_compiled(d, build(generate(laws), cache_dir=tmp_path), t_end=0.05)
    # generous: C against the reference (numpy's libm, its own sum order: a few ulp per evaluation, docs/numerics.md)
    # over 500 RK4 steps stays far below 1e-6; a different closed loop moves x at once
    assert abs(ref.x["1"][-1] - short.x["1"][-1]).max() < 1e-6  # the reference's laws carry psi^Bound too


def test_unbounded_task_without_psi_bound_fails_assumption_7_iii():
    p = single("escape_none", **ESCAPE, extra="design: {psi_bound: none}")
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 7 and "(iii)" in str(err.value) and "not well-posed" in str(err.value)


def cross_cluster_chain() -> str:
    """The 10-agent chain, hops 4, four clusters {1,2,3} {4,5,6} {7,8,9} {10}; agent 3's task also keeps an offset
    to agent 7 (four hops, another cluster), whose task only follows agent 8, who follows agent 9."""
    s = scenario_text("chain", 10, hops=4)
    s = s.replace(" & norm(x[8] - x[4] - [3.8187, 3.0454])^2 <= 17.4306", "")
    s = s.replace("norm(x[3] - x[2] - [-1.6995, -1.3553])^2 <= 11.1556 )",
                  "norm(x[3] - x[2] - [-1.6995, -1.3553])^2 <= 11.1556 & norm(x[3] - x[7] - [-4.7619, 1.0869])^2"
                  " <= 40 )")
    s = s.replace('"G[0.8,1.2]( norm(x[7] - [2.505, 0.0])^2 <= 11.1556 )"',
                  '"G[0.8,1.2]( norm(x[7] - x[8] - [0.9432, -1.9585])^2 <= 11.1556 )"')
    s = s.replace("norm(x[8] - [1.5618, 1.9585])^2 <= 11.1556 & norm(x[8] - x[7] - [-0.9432, 1.9585])^2 <= 11.1556",
                  "norm(x[8] - x[9] - [2.1192, -0.4837])^2 <= 11.1556")
    s = s.replace("norm(x[9] - [-0.5574, 2.4422])^2 <= 11.1556 & norm(x[9] - x[8] - [-2.1192, 0.4837])^2 <= 11.1556",
                  "norm(x[9] - [-0.5574, 2.4422])^2 <= 11.1556")
    start, end = s.index("initial_estimates:"), s.index("disturbance:")
    x7 = re.search(r"id: 7\n.*\n  initial_state: \[([^\]]*)\]", s).group(1).split(",")
    est = "".join(f"  - {{estimator: {e}, estimated: 7, value: [{float(x7[0]) + 0.1:.4f}, {float(x7[1]):.4f}]}}\n"
                  for e in (3, 4, 5, 9, 10))
    est += "".join(line + "\n" for line in s[start:end].splitlines() if "estimated: 1," in line)
    return s[:start] + "initial_estimates:\n  default: own\n  explicit:\n" + est + s[end:]


def test_cross_cluster_chain_is_accepted_and_satisfied(tmp_path):
    """Held agents 7, 8, 9: their funnels bound them once the held set follows G_T two levels down (one level left
    agents 7, 8 free to translate and gave reach = -80.9, rho_max = -80.9 and Gamma_psi = -4.6e9)."""
    p = load_spec_text(cross_cluster_chain(), filename="chain.yaml")
    assert len(analyse(p).clusters) == 4
    comp = compile_problem(p, cache_dir=tmp_path)
    d = comp.design
    td = d.tasks["3"]
    line = [c for c in d.assumptions if c.title.startswith("task of agent 3: (i) d rho") and "reach" in c.title][0]
    assert line.holds and "agents 7, 8, 9" in line.detail and max(0.0, td.initial_robustness) < td.rho_max < td.rho_opt
    assert all(abs(v) <= 1e6 for v in _numbers(d))  # t = 1e6 is the asymptotic time of Assumption 6
    res = run_compiled(d, comp.built)
    assert res.ok and verify(d, res).satisfied


def _numbers(d) -> list[float]:
    return [float(v) for c in d.assumptions for v in re.findall(r"-?\d+\.?\d*(?:e[-+]?\d+)?", c.detail)]


HORIZON = INTEGRATOR.format(name="horizon", f1="0", f2="0", g22="1") + """
agents:
  - {id: 2, model: m, initial_state: [1.0, 0.0], task: "F[0.5,1.5] G[0,1]( norm(x[2] - [2, 0])^2 <= 1 )"}
simulation: {t_end: 2.0, dt: 1.0e-3, save_every: 10}
"""


def test_short_horizon_is_a_spec_error_before_any_run():
    p = load_spec_text(HORIZON, filename="horizon.yaml")
    with pytest.raises(SpecError) as err:
        design(p, analyse(p))
    assert "task of agent 2" in str(err.value) and "[1.5, 2.5]" in str(err.value) and "t_end = 2" in str(err.value)


def test_verdict_uses_a_witness_inside_the_simulated_range(tmp_path):
    p = load_spec_text(HORIZON + "design: {tasks: {2: {t_star: 0.5}}}\n", filename="horizon.yaml")
    comp = compile_problem(p, cache_dir=tmp_path)
    (tv,) = verify(comp.design, run_compiled(comp.design, comp.built)).tasks
    assert tv.satisfied and "witness" in tv.reason and tv.min_robustness > 0
    with pytest.raises(SpecError):  # the search for a step size would never change a horizon problem
        certify_step_size(comp, t_end=1.2)


def _loose(p, tmp_path) -> Compiled:
    """The closed loop of a design whose assumptions fail, built anyway (what --no-certify-dt used to ship)."""
    an = analyse(p)
    d = design(p, an, strict=False)
    laws = build_laws(d)
    code = generate(laws)
    return Compiled(d.problem, an, d, laws, code, build(code, cache_dir=tmp_path))


@pytest.mark.parametrize("case,number,clause", [
    ("stall", 1, "(ii)"), ("saddle", 7, "(i)"), ("escape", 7, "(iii)")])
def test_design_failure_of_the_dt_search_names_the_assumption(tmp_path, case, number, clause):
    p = {"stall": lambda: single("stall", "F[0.5,1.5]( norm(x[1] - [1, 3])^2 <= 1 )", (1.0, 0.0), g22="p1 - 1"),
         "saddle": lambda: load_spec_text(SADDLE, filename="saddle.yaml"),
         "escape": lambda: single("escape_none", **ESCAPE, extra="design: {psi_bound: none}")}[case]()
    cert = certify_step_size(_loose(p, tmp_path), budget_s=60.0)
    assert cert.recommended_dt is None and len(cert.attempts) == 2 and "design failure" in cert.stopped
    assert cert.diagnosis is not None and cert.diagnosis.number == number and cert.diagnosis.message.startswith(clause)


def test_trivially_true_task_is_printed_satisfied():
    from stlgen.verify.verdict import TaskVerdict

    tv = TaskVerdict("1", "G[0,1] true", (0.0, 1.0), None, None, True, (), reason="trivially true")
    assert tv.undecided_outcome() == "satisfied (trivially true)"


PULLED_APART = INTEGRATOR.format(name="apart", f1="0", f2="0", g22="1") + """
agents:
  - {id: a0, model: m, initial_state: [0.0, 0.0], task: "G[1,1.5]( norm(x[a0] - [0, -2])^2 <= 1 )"}
  - {id: a1, model: m, initial_state: [0.0, 0.0],
     task: "G[1.06,1.56]( norm(x[a1] - [1, 1.22])^2 <= 1 & norm(x[a1] - x[a0])^2 <= 1 )"}
communication: [[a0, a1]]
simulation: {t_end: 2.5, dt: 1.0e-3, save_every: 10}
"""


def test_tasks_of_one_cluster_that_pull_apart_fail_assumption_7():
    """Found by the generated sweep: each task alone is fine (rho_opt of a1's task counts a0 as free), but a0's own
    funnel keeps it 3.4 away from a1's target, farther than a1's two radii reach; the run left a1's funnel at
    t = 0.57 at dt and dt/2. No state keeps both funnels at t_end: refused before any run."""
    p = load_spec_text(PULLED_APART, filename="apart.yaml")
    d = design(p, analyse(p), strict=False)
    (line,) = [c for c in d.assumptions if "(one cluster)" in c.title]
    assert line.holds is False and line.margin < 0 and "binding: task of agent a" in line.detail
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 7


def test_cli_design_exits_3_when_the_dt_search_finds_a_design_failure(tmp_path, monkeypatch):
    """``stlgen design``'s last guard: a design whose assumption lines all read "ok" (here forced: the lines of the
    singular-g problem marked "assumed") and whose dt search sees the same failure at dt and dt/2 exits 3 naming
    the assumption the diagnosis found (Assumption 1 (ii)), not 1 ("no step size was seen to hold")."""
    import dataclasses

    from click.testing import CliRunner

    import stlgen.workflows.design_run as design_run
    from stlgen.cli import main
    from stlgen.workflows.console import EXIT_ASSUMPTION

    spec = tmp_path / "stall.yaml"
    spec.write_text(INTEGRATOR.format(name="stall", f1="0", f2="0", g22="p1 - 1") + """
agents:
  - {id: 1, model: m, initial_state: [1.0, 0.0], task: "F[0.5,1.5]( norm(x[1] - [1, 3])^2 <= 1 )"}
simulation: {t_end: 2.0, dt: 1.0e-3, save_every: 10}
""")

    def lines_read_ok(problem, analysis, strict=True):
        d = design(problem, analysis, strict=False)
        return dataclasses.replace(d, assumptions=tuple(
            dataclasses.replace(c, holds=None) if c.holds is False else c for c in d.assumptions))

    def searched(problem, d, certify_dt, budget):
        return {"certified": True, **certify_step_size(_loose(problem, tmp_path), budget_s=60.0).as_dict()}

    monkeypatch.setattr(design_run, "design", lines_read_ok)  # `stlgen design` runs both from there
    monkeypatch.setattr(design_run, "step_size_report", searched)
    res = CliRunner().invoke(main, ["design", str(spec)])
    assert res.exit_code == EXIT_ASSUMPTION, res.output
    assert "Assumption 1 fails (seen in simulation" in res.output and "(ii)" in res.output, res.output


def test_a_start_a_hair_below_the_optimum_fails_assumption_9_before_any_run():
    """Found by a longer run of the generated sweep: a0 starts 1e-6 from its ball's centre (rho_opt - rho(0) =
    1e-12), so rho_max fits in between only 5e-13 above rho(0) and Gamma_psi(0) is 1e-12 wide. The design said "ok",
    the step-size search asked for dt = 5e-15 and tried none (exit 1, "no step size"). The numerical room of
    Assumption 9 refuses it by name, before any run; a start 0.5 away from the centre passes the same line."""
    near_top = single("top", "G[1,1.5]( norm(x[1] - [0, 0.000001])^2 <= 1 )", (0.0, 0.0))
    d = design(near_top, analyse(near_top), strict=False)
    (line,) = [c for c in d.assumptions if "numerical room" in c.title]
    assert line.number == 9 and line.holds is False and "move the start" in (line.hint or "")
    with pytest.raises(AssumptionError) as err:
        design(near_top, analyse(near_top))
    assert err.value.number == 9
    away = single("away", "G[1,1.5]( norm(x[1] - [0, 0.5])^2 <= 1 )", (0.0, 0.0))
    (line,) = [c for c in design(away, analyse(away)).assumptions if "numerical room" in c.title]
    assert line.holds is True


def test_the_initial_rate_stays_finite_where_its_factors_would_overflow():
    """initial_slack 1e200 makes Gamma_psi(0) 1e200 wide and e(0) = -1e-200: J^2 and Gamma_psi(0)^2 overflow apart
    (the first version divided by zero there, tests/files/test_reliability.py test 7), their ratio does not."""
    import math

    from stlgen.design.checks.initial_stiffness import initial_rate

    # generous: both sides evaluate the same closed form, the tolerance only absorbs the order of the operations
    assert initial_rate(4.0, -0.5, 1.0) == pytest.approx(4.0 * 16.0 / 4.0, rel=1e-12)
    far = initial_rate(1.0, -1e-200, 1.0)
    assert math.isfinite(far) and far > 1.0
    assert initial_rate(1.0, -1e-320, 1.0) > 0 and initial_rate(0.0, -0.5, 1.0) == 0.0
