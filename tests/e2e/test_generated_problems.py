"""Generated problems (random graphs, tasks and dynamics): a design that passes is a design that works.

Each drawn problem is designed strictly, without simulating (what `stlgen design --no-certify-dt` decides). Either
the design refuses it (an AssumptionError naming the paper's assumption), or the compiled closed loop satisfies
every task at the step the certification finds (seen to hold at dt and dt/2 by stlgen.verify.certify), replayed with
another disturbance seed: "design ok" followed by a run that fails at every dt tried is what this test exists to
catch. No design line carries a number above 1e6 in magnitude. The second family draws the shapes of issue 22:
input matrices singular on a line, boxes of half-spaces, a single half-space (psi^Bound), a collision-avoidance
general predicate."""
from __future__ import annotations

import re

import casadi as ca
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlgen import stl
from stlgen.analysis.graphs import analyse
from stlgen.design.assembly import design
from stlgen.errors import AssumptionError
from stlgen.pipeline import compile_problem
from stlgen.problem.agent import make_agent
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.problem import Problem, Task
from stlgen.problem.settings import SimulationSettings
from stlgen.sim.compiled import run_compiled
from stlgen.verify.certify import certify_step_size
from stlgen.verify.verdict import verify


def _agent(i: str, x0, kind: int, rate: float):
    x = ca.SX.sym("x", 2)
    if kind == 0:     # single integrator
        f, g = ca.SX.zeros(2), ca.SX.eye(2)
    elif kind == 1:   # stable linear drift, rotating input matrix (g g^T = I)
        f = ca.vertcat(-rate * x[0] + 0.3 * x[1], -rate * x[1])
        g = ca.vertcat(ca.horzcat(ca.cos(0.3 * x[1]), -ca.sin(0.3 * x[1])),
                       ca.horzcat(ca.sin(0.3 * x[1]), ca.cos(0.3 * x[1])))
    else:             # mildly unstable nonlinear drift, constant full-rank g
        f = ca.vertcat(0.2 * ca.sin(x[1]), rate * 0.1 * x[0])
        g = ca.SX(np.array([[1.0, 0.2], [0.0, 1.0]]))
    return make_agent(i, f, g, x, x0, model=f"m{kind}_{rate:g}")


@st.composite
def problems(draw):
    n = draw(st.integers(2, 4))
    ids = [f"a{k}" for k in range(n)]
    # a random tree as the communication graph (connected, Assumption 2)
    edges = tuple((ids[k], ids[draw(st.integers(0, k - 1))]) for k in range(1, n))
    x0 = {i: (draw(st.floats(-3, 3)), draw(st.floats(-3, 3))) for i in ids}
    agents = tuple(_agent(i, x0[i], draw(st.integers(0, 2)), draw(st.sampled_from([0.5, 1.0]))) for i in ids)
    tasks = []
    for k, i in enumerate(ids):
        target = (x0[i][0] + draw(st.floats(-2, 2)), x0[i][1] + draw(st.floats(-2, 2)))
        lits = [stl.ball(i, target, draw(st.floats(1.0, 4.0)), squared=True)]
        # relative conjuncts only towards agents earlier in the order: the task graph stays acyclic (Assumption 3)
        # (a non-neighbour is estimated by the k-hop observer)
        if k > 0 and draw(st.booleans()):
            j = ids[draw(st.integers(0, k - 1))]
            gap = float(np.hypot(x0[i][0] - x0[j][0], x0[i][1] - x0[j][1]))
            lits.append(stl.near(i, j, (gap + draw(st.floats(1.0, 3.0))) ** 2, dimension=2))
        a = draw(st.floats(0.5, 1.5))
        kind = draw(st.sampled_from(["G", "F", "FG"]))
        if kind == "G":
            formula = stl.always(a, a + 0.5, *lits)
        elif kind == "F":
            formula = stl.eventually(a, a + 0.5, *lits)
        else:
            formula = stl.eventually_always(a, a + 0.3, 0.0, 0.4, *lits)
        tasks.append(Task(i, formula))
    dist = Disturbance("uniform", draw(st.sampled_from([0.0, 0.5, 1.0])), seed=draw(st.integers(0, 100)))
    # initial estimates near the truth (within 0.3 per component, as `stlgen scenario` writes them)
    est = {(i, r): (x0[r][0] + draw(st.floats(-0.3, 0.3)), x0[r][1] + draw(st.floats(-0.3, 0.3)))
           for i in ids for r in ids if i != r}
    return Problem("gen", agents, edges, tuple(tasks), disturbance=dist, initial_estimates=est,
                   simulation=SimulationSettings(t_end=2.5, dt=1e-3, save_every=10))


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(problems())
def test_design_ok_is_never_followed_by_a_funnel_violation(tmp_path_factory, problem):
    cache = tmp_path_factory.mktemp("generated-cache")  # its own build cache: no other test shares it
    assert not _absurd(design(problem, analyse(problem), strict=False))  # refused or not: no absurd number
    try:
        comp = compile_problem(problem, cache_dir=cache)
    except AssumptionError as err:
        assert 1 <= err.number <= 9 and str(err).startswith(f"Assumption {err.number}:")
        return
    _keeps_the_promise(comp, cache, problem.disturbance.seed + 1)


def _keeps_the_promise(comp, cache, seed: int) -> None:
    """The design passed without simulating: no absurd number, and some step size holds (then a replay holds)."""
    assert not _absurd(comp.design), _absurd(comp.design)
    cert = certify_step_size(comp, cache_dir=cache, budget_s=60.0)
    assert cert.recommended_dt is not None, f"design passed, no step size holds: {cert.message()}"
    res = run_compiled(comp.design, comp.built, dt=cert.recommended_dt, seed=seed)
    assert res.ok, f"design passed, simulation at the recommended dt failed: {res.violation}"
    assert verify(comp.design, res).satisfied


_NUMBER = re.compile(r"(?<![\w.])-?\d+\.?\d*(?:e[-+]?\d+)?")


def _absurd(d) -> list[str]:
    """Design lines with a number above 1e6 in magnitude (a number no user can act on)."""
    return [c.detail for c in d.assumptions if any(abs(float(v)) > 1e6 for v in _NUMBER.findall(c.detail))]


def _family_agent(i: str, x0, kind: int, line: float):
    x = ca.SX.sym("x", 2)
    g = ca.SX.eye(2) if kind == 0 else ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, x[0] - line))
    f = ca.vertcat(0, 0.2 * x[1] ** 2) if kind == 2 else ca.SX.zeros(2)  # kind 2: the free coordinate may escape
    return make_agent(i, f, g if kind != 2 else ca.SX.eye(2), x, x0, model=f"f{kind}_{line:g}")


@st.composite
def assumption_problems(draw):
    """Two or three agents on a chain; agent a0 gets one of the issue's task shapes, the others balls."""
    n = draw(st.integers(2, 3))
    ids = [f"a{k}" for k in range(n)]
    x0 = {i: (draw(st.floats(-2, 2)), draw(st.floats(-2, 2))) for i in ids}
    kinds = {i: draw(st.integers(0, 2)) for i in ids}
    line = draw(st.sampled_from([-2.5, -1.0, 0.5, 2.0]))
    agents = tuple(_family_agent(i, x0[i], kinds[i], line) for i in ids)
    away = st.sampled_from([-2.0, -1.2, 1.0, 1.8])  # never zero: a start at the top breaks Assumption 9
    target = (x0["a0"][0] + draw(away), x0["a0"][1] + draw(away))
    shape = draw(st.sampled_from(["box", "half", "collision", "ball"]))
    if shape == "box":
        lits = [stl.linear({"a0": [s * float(k == c) for c in range(2)]}, s * target[k] + 0.5)
                for k in range(2) for s in (1.0, -1.0)]
    elif shape == "half":
        lits = [stl.linear({"a0": [-1.0, 0.0]}, -target[0])]
    else:
        lits = [stl.ball("a0", target, draw(st.floats(1.0, 3.0)))]
        if shape == "collision":
            xa, xb = ca.SX.sym("xa", 2), ca.SX.sym("xb", 2)
            lits.append(stl.predicate(ca.sqrt(ca.sumsqr(xa - xb) + 1e-4) - 0.5, {"a0": xa, ids[-1]: xb},
                                      "collision", lipschitz=1.0))
    tasks = [Task("a0", stl.always(1.0, 1.5, *lits))]
    for i in ids[1:]:
        goal = (x0[i][0] + draw(st.sampled_from([-0.6, 0.5])), x0[i][1] + draw(st.sampled_from([-0.4, 0.7])))
        tasks.append(Task(i, stl.always(1.0, 1.5, stl.ball(i, goal, 1.0, squared=True))))
    edges = tuple((ids[k], ids[k + 1]) for k in range(n - 1))
    est = {(i, r): x0[r] for i in ids for r in ids if i != r}
    return Problem("fam", agents, edges, tuple(tasks), initial_estimates=est,
                   simulation=SimulationSettings(t_end=2.0, dt=1e-3, save_every=10))


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(assumption_problems())
def test_the_assumptions_decide_on_the_issue_shapes(tmp_path_factory, problem):
    cache = tmp_path_factory.mktemp("family-cache")
    assert not _absurd(design(problem, analyse(problem), strict=False))
    try:
        comp = compile_problem(problem, cache_dir=cache)
    except AssumptionError as err:
        assert 1 <= err.number <= 9 and str(err).startswith(f"Assumption {err.number}:")
        return
    _keeps_the_promise(comp, cache, 1)
