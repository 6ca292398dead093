"""The paper's assumptions as stated (issue: a design that passes is a design that works): Assumption 1 on the
dynamics, 7 (i)'s gradient clause, a sound rho^opt, G[0,b] tuning, the paper's numbering and root-cause messages."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.design.checks.existence import check_existence
from stlgen.design.optimum import robustness_optimum
from stlgen.design.root_cause import root_cause
from stlgen.errors import AssumptionError
from stlgen.laws.kernels import build_laws
from stlgen.problem.agent import make_agent
from stlgen.problem.problem import Problem, Task
from stlgen.problem.settings import SimulationSettings
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec_text
from stlgen.verify.verdict import verify


def integrator(i, x0, g=None):
    x = ca.SX.sym("x", 2)
    return make_agent(i, ca.SX.zeros(2), ca.SX.eye(2) if g is None else g(x), x, x0, model="single" if g is None
                      else f"g_{i}")


def test_singular_input_matrix_fails_assumption_1():
    a = integrator("a", (0, 0), g=lambda x: ca.SX(np.array([[1.0, 0.0], [0.0, 0.0]])))
    p = Problem("sing", (a,), (), (Task("a", stl.always(1, 2, stl.ball("a", [1, 1], 4.0, squared=True))),))
    checks = check_existence(p)
    gram = [c for c in checks if "(ii)" in c.title][0]
    assert gram.number == 1 and gram.holds is False and "exact (constant g)" in gram.detail and gram.margin == 0.0
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 1 and "g g^T" in str(err.value)


def test_unicycle_fails_assumption_1_exactly():
    x = ca.SX.sym("x", 3)
    g = ca.vertcat(ca.horzcat(ca.cos(x[2]), 0), ca.horzcat(ca.sin(x[2]), 0), ca.horzcat(0, 1))
    uni = make_agent("u", ca.SX.zeros(3), g, x, (0, 0, 0), model="unicycle")
    p = Problem("uni", (uni,), (), (Task("u", stl.always(1, 2, stl.linear({"u": [1.0, 0.0, 0.0]}, 2.0))),))
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 1 and "fewer inputs than states" in str(err.value)


def test_state_dependent_g_is_checked_numerically_over_the_funnels_region():
    # det(g g^T) = sin(x1)^2 is no polynomial: the samples decide, the start (on the zero set) among them
    a = integrator("a", (0, 0), g=lambda x: ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, ca.sin(x[0]))))
    p = Problem("half", (a,), (), (Task("a", stl.always(1, 2, stl.ball("a", [1, 1], 4.0, squared=True))),))
    gram = [c for c in design(p, analyse(p), strict=False).assumptions if "(ii)" in c.title][0]
    assert gram.holds is False and "numerical over where the funnels can take the agents" in gram.detail
    # derived: the start lies on the zero set of det(g g^T) = sin(x1)^2, where the margin is 0 up to roundoff; 1e-6 only
    # says "not positive", a sample off the zero set gives sin^2 of order 1
    assert gram.margin < 1e-6 and "left to the samples" in gram.detail


def test_discontinuous_dynamics_fail_assumption_1_i():
    x = ca.SX.sym("x", 2)
    a = make_agent("a", ca.vertcat(ca.sign(x[0]), 0), ca.SX.eye(2), x, (0.5, 0), model="sgn")
    p = Problem("sgn", (a,), (), (Task("a", stl.always(1, 2, stl.ball("a", [1, 1], 4.0, squared=True))),))
    lip = [c for c in check_existence(p) if "(i)" in c.title and "Lipschitz" in c.title][0]
    assert lip.holds is False and "sign" in lip.detail


def test_failed_optimum_solve_is_an_error_not_a_number():
    # a negated ball conjoined with a half-space is unbounded above: no closed form, IPOPT cannot converge
    a = integrator("a", (0, 0))
    lits = (stl.negate(stl.ball("a", [0, 0], 1.0, squared=True)), stl.negate(stl.ball("a", [3, 0], 1.0, squared=True)))
    p = Problem("unb", (a,), (), (Task("a", stl.always(1, 2, *lits)),))
    with pytest.raises(AssumptionError) as err:
        robustness_optimum(p, lits, 2.0, np.zeros(2), "task of agent a")
    assert err.value.number == 7 and "task of agent a" in str(err.value) and "could not be computed" in str(err.value)


def test_an_ipopt_solve_that_did_not_succeed_inside_the_box_gives_no_rho_opt(monkeypatch):
    """The solver's own status decides: an interior last iterate of a failed solve is not the sup (Assumption 7)."""
    import stlgen.design.optimum as optimum

    a, b = integrator("a", (0, 0)), integrator("b", (4, 0))
    lits = (stl.ball("a", [0, 0], 4.0, squared=True), stl.near("a", "b", 2.0, squared=True, dimension=2),
            stl.ball("b", [2, 0], 3.0, squared=True))
    p = Problem("opt", (a, b), (("a", "b"),), (Task("a", stl.always(1, 2, *lits)),))
    real = optimum._solver(p, lits, 2.0)

    class StoppedEarly:  # the real solve, reported as IPOPT reports an iteration limit
        def __call__(self, **kwargs):
            return real(**kwargs)

        def stats(self):
            return {**real.stats(), "success": False, "return_status": "Maximum_Iterations_Exceeded"}

    monkeypatch.setattr(optimum, "_solver", lambda *args: StoppedEarly())
    with pytest.raises(AssumptionError) as err:
        robustness_optimum(p, lits, 2.0, np.array([0.0, 0.0, 4.0, 0.0]), "task of agent a")
    assert err.value.number == 7 and "task of agent a" in str(err.value)
    assert "Maximum_Iterations_Exceeded" in str(err.value)


def test_numerical_optimum_matches_a_grid_and_respects_the_closed_form_bound():
    a, b = integrator("a", (0, 0)), integrator("b", (4, 0))
    lits = (stl.ball("a", [0, 0], 4.0, squared=True), stl.near("a", "b", 2.0, squared=True, dimension=2),
            stl.ball("b", [2, 0], 3.0, squared=True))
    p = Problem("opt", (a, b), (("a", "b"),), (Task("a", stl.always(1, 2, *lits)),))
    opt = robustness_optimum(p, lits, 2.0, np.array([0.0, 0.0, 4.0, 0.0]), "task of agent a")
    assert opt.method == "numerical" and opt.value <= 2.0
    # second method: a dense grid over (a_x, b_x) on the symmetry axis y = 0, where the sup lies
    g = np.linspace(-1, 4, 501)
    ax, bx = np.meshgrid(g, g)
    vals = np.stack([4 - ax**2, 2 - (ax - bx) ** 2, 3 - (bx - 2) ** 2])
    smooth = -0.5 * np.log(np.sum(np.exp(-2.0 * vals), axis=0))
    # derived: grid spacing h = 0.01, so the sup is within h/sqrt(2) of a grid point; the smooth robustness's Hessian
    # there has norm 4.5, so the grid's max is at most 4.5 h^2 / 4 = 1.1e-4 below the sup; 1e-3 adds IPOPT's tol
    assert abs(opt.value - smooth.max()) < 1e-3


HUB = """
name: hub
models:
  single: {state: [p, q], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: h, model: single, initial_state: [0, 0],
     task: "G[1,2]( norm(x[h] - [0, 0])^2 <= 4 & norm(x[h] - x[o])^2 <= 9 )"}
  - {id: m, model: single, initial_state: [1.5, 0.8], task: "G[1,2]( norm(x[m] - [1.5, 0])^2 <= 4 )"}
  - {id: o, model: single, initial_state: [3.5, 0.5], task: "G[0.5,2]( norm(x[o] - [3.5, 0])^2 <= 1 )"}
communication: [[h, m], [m, o]]
initial_estimates: {default: own, explicit: [{estimator: h, estimated: o, value: [3.4, 0.4]}]}
disturbance: {kind: none}
simulation: {t_end: 2.2, dt: 1.0e-4, save_every: 10, method: rk4}
design: {smoothness: 2, observer: {decay: 10, floor: 0.03}}
"""


def test_hub_task_is_tuned_below_what_the_hub_can_reach_and_then_satisfied(tmp_path):
    p = load_spec_text(HUB, filename="hub.yaml")
    d = design(p, analyse(p))
    td = d.tasks["h"]
    clause = [c for c in d.assumptions if c.number == 7 and "can reach" in c.title and "agent h" in c.title][0]
    # the outsider o sits anywhere in what its funnel allows during h's window: h reaches at most about 1.7,
    # far below rho_opt = 4 of the formula alone
    assert td.reach < 2.0 and td.rho_opt > 3.5
    assert clause.holds is True and td.rho_max < td.reach
    res = run_compiled(d, build(generate(build_laws(d)), cache_dir=tmp_path))
    assert res.ok, res.violation
    assert verify(d, res).satisfied


def test_unreachable_hub_task_is_refused_by_assumption_7():
    p = load_spec_text(HUB.replace("norm(x[o] - [3.5, 0])^2 <= 1", "norm(x[o] - [6, 0])^2 <= 1"), filename="hub.yaml")
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 7 and "agent h" in str(err.value)


def test_always_from_zero_is_auto_tuned():
    a = integrator("a", (0.5, 0.0))
    p = Problem("g0", (a,), (), (Task("a", stl.always(0, 2, stl.ball("a", [0, 0], 4.0, squared=True))),),
                simulation=SimulationSettings(t_end=2.0, dt=1e-4))
    d = design(p, analyse(p))
    td = d.tasks["a"]
    assert td.t_star == 0 and td.margin > 0
    # roundoff allowance: equal by construction
    assert td.rho_max - td.conjuncts[0].funnel.value(0.0) >= td.margin - 1e-12   # holds from t = 0
    g0 = float(td.tightened_funnel(np.array([0.0]), d.error_bounds)[0])
    assert -1 < (td.initial_robustness - td.rho_max) / g0 < 0


def test_always_from_zero_outside_the_set_is_refused_with_the_room_that_is_missing():
    a = integrator("a", (3.0, 0.0))
    p = Problem("g0", (a,), (), (Task("a", stl.always(0, 2, stl.ball("a", [0, 0], 4.0, squared=True))),),
                simulation=SimulationSettings(t_end=2.0, dt=1e-4))
    d = design(p, analyse(p), strict=False)
    c = root_cause(d.assumptions)
    assert c is not None and c.number == 8 and "must hold at t* = 0" in c.detail and c.margin < 0


def test_root_cause_comes_before_derived_gamma_positivity():
    from stlgen.analysis.assumptions import AssumptionCheck
    checks = (AssumptionCheck(6, "gamma", False, "derived"), AssumptionCheck(8, "room", False, "root"),
              AssumptionCheck(9, "start", True, "ok"))
    assert root_cause(checks).number == 8


def test_derived_smoothness_leaves_most_of_rho_max():
    a, b = integrator("a", (0, 0)), integrator("b", (3, 0))
    p = Problem("eta", (a, b), (("a", "b"),),
                (Task("a", stl.always(1, 2, stl.ball("a", [1, 0], 1.0, squared=True),
                                      stl.near("a", "b", 2.0, dimension=2))),
                 Task("b", stl.always(1, 2, stl.ball("b", [2, 0], 1.0, squared=True)))))
    d = design(p, analyse(p))
    td = d.tasks["a"]
    # roundoff allowance: the design chooses eta so that ln(p)/eta <= 0.1 * (the rho^max it aims at)
    # (stlgen.design.task.SMOOTHNESS_SHARE); 1e-12 covers the rounding of the division and the product
    assert math.log(2) / td.smoothness <= 0.1 * td.rho_max + 1e-12


def test_window_tightening_failure_is_the_task_line_itself():
    """Assumption 8's own line (rho_max - max over T_wdw of rho^t > 0, tasks' checks) fails for a slow observer, not
    only the line that compares the reach with the tightening."""
    p = load_spec_text(HUB.replace("observer: {decay: 10, floor: 0.03}", "observer: {decay: 0.2, floor: 0.3}"),
                       filename="hub.yaml")
    d = design(p, analyse(p), strict=False)
    own = [c for c in d.assumptions if c.number == 8 and c.title == "task of agent h: rho_max - max over T_wdw of "
           "rho^t > 0"]
    assert len(own) == 1 and own[0].holds is False and own[0].margin < 0


def test_well_posedness_verdicts_of_assumption_7_iii():
    """(iii) exactly for balls, relative balls and half-spaces: bounded alone; bounded only with the tasks the task
    depends on (Remark after Assumption 7); and not well-posed at all (a translation keeps the robustness)."""
    from stlgen.design.checks.well_posedness import check_well_posed

    a, b = integrator("a", (0, 0)), integrator("b", (3, 0))
    ball = stl.ball("a", [1, 1], 4.0, squared=True)
    near = stl.near("a", "b", 2.0, squared=True, dimension=2)
    half = stl.linear({"a": [1.0, 0.0]}, 2.0)

    alone = Problem("w1", (a, b), (("a", "b"),), (Task("a", stl.always(1, 2, ball)),))
    check = check_well_posed(alone, "a", (ball,))
    assert check.number == 7 and check.holds is True and "recession cone" in check.detail

    tasks = (Task("a", stl.always(1, 2, near)), Task("b", stl.always(1, 2, stl.ball("b", [3, 0], 4.0, squared=True))))
    joint = Problem("w2", (a, b), (("a", "b"),), tasks)
    check = check_well_posed(joint, "a", (near,))
    assert check.holds is True and "not alone" in check.detail and "agents a, b can move together" in check.detail

    free = Problem("w3", (a, b), (("a", "b"),), (Task("a", stl.always(1, 2, near, half)),))
    check = check_well_posed(free, "a", (near, half))
    assert check.holds is False and "exact: not well-posed" in check.detail and "psi^Bound" in check.detail
