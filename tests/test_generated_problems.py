"""Generated problems (random graphs, tasks and dynamics): a design that passes is a design that works.

Each drawn problem is designed strictly. Either the design refuses it (an AssumptionError naming the paper's
assumption), or the compiled closed loop satisfies every task at the step the design recommends (seen to hold at
dt and dt/2 by stlgen.certify), replayed with another disturbance seed: "design ok" followed by a funnel violation
is what this test exists to catch."""
from __future__ import annotations

import casadi as ca
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlgen import stl
from stlgen.certify import certify_step_size
from stlgen.errors import AssumptionError
from stlgen.model import Disturbance, Problem, SimulationSettings, Task, make_agent
from stlgen.pipeline import compile_problem
from stlgen.simulate import run_compiled
from stlgen.verify import verify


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
    try:
        comp = compile_problem(problem, cache_dir=cache)
    except AssumptionError as err:
        assert 1 <= err.number <= 9 and str(err).startswith(f"Assumption {err.number}:")
        return
    cert = certify_step_size(comp, cache_dir=cache, budget_s=60.0)
    assert cert.recommended_dt is not None, f"design passed, no step size holds: {cert.message()}"
    seed = problem.disturbance.seed + 1
    res = run_compiled(comp.design, comp.built, dt=cert.recommended_dt, seed=seed)
    assert res.ok, f"design passed, simulation at the recommended dt failed: {res.violation}"
    assert verify(comp.design, res).satisfied
