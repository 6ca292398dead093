"""Problems built with the Python API, shared by the tests (the paper's case study and small variants)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np

from stlgen import stl
from stlgen.model import Disturbance, ObserverOptions, Problem, Task, make_agent

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"


def paper_agent(aid, x0, model="paper"):
    """The case study's dynamics (Section 5): f(x) nonlinear drift, g(x) a rotation by 0.5 x_2."""
    x = ca.SX.sym("x", 2)
    f = [x[0] + 2 * x[1] + 0.6 * ca.atan(x[0]) + 0.3 * ca.tanh(0.8 * x[1]),
         3 * x[0] + 4 * x[1] + 0.5 * ca.sin(0.7 * x[0] + 0.2 * x[1]) + 0.4 * ca.atan(0.5 * x[1])]
    g = [[ca.cos(0.5 * x[1]), -ca.sin(0.5 * x[1])], [ca.sin(0.5 * x[1]), ca.cos(0.5 * x[1])]]
    return make_agent(aid, f, g, x, x0, ("p1", "p2"), model)


def integrator_agent(aid, x0):
    """x' = u in R^n (any n)."""
    n = len(x0)
    x = ca.SX.sym("x", n)
    return make_agent(aid, ca.SX.zeros(n), ca.SX.eye(n), x, x0, tuple(f"q{k}" for k in range(n)), f"integrator{n}")


X0 = {"1": (-4.0, 5.0), "2": (-6.0, -2.0), "3": (0.0, -5.0), "4": (6.0, -3.0), "5": (5.0, 4.0)}
EDGES = (("1", "2"), ("1", "3"), ("2", "3"), ("3", "4"), ("4", "5"))


def case_study_tasks():
    def near(a, b, c):
        return stl.near(a, b, c, squared=True, dimension=2)
    return (
        Task("1", stl.always(1, 2, stl.ball("1", [0, 2], 7), near("1", "2", 26.75), near("1", "3", 70.05))),
        Task("2", stl.always(1, 2, near("2", "3", 26.75), near("2", "4", 70.05), near("2", "5", 70.05))),
        Task("3", stl.always(1, 2, stl.ball("3", [-1.175, -1.618], 7, squared=True))),
        Task("4", stl.always(1, 2, near("4", "5", 26.75))),
        Task("5", stl.always(1, 2, stl.ball("5", [1.9, 0.618], 7, squared=True))),
    )


def initial_estimates(agents, khop, scale=0.5):
    """True initial state plus a deterministic offset of length ``scale`` per estimator."""
    est, k = {}, 0
    for i in agents:
        for r in khop[i]:
            x = np.array(X0[r])
            off = scale * np.array([np.cos(1.3 * k + 0.4), np.sin(1.3 * k + 0.4)])
            est[(i, r)] = tuple(float(v) for v in np.round(x + off, 2))
            k += 1
    return est


def case_study(scale=0.5, **changes) -> Problem:
    """The paper's case study through the Python API (graph per docs/numerics.md: 1-2, 1-3, 2-3, 3-4, 4-5)."""
    from stlgen.analysis import analyse

    agents = tuple(paper_agent(a, X0[a]) for a in "12345")
    p = Problem("zaccherini2025", agents, EDGES, case_study_tasks(), disturbance=Disturbance("uniform", 6.0, 1))
    est = initial_estimates(p.agent_ids, analyse(p).khop_neighbors, scale)
    return dataclasses.replace(p, initial_estimates=est, **changes)


def slow_observer(problem: Problem, decay=0.5) -> Problem:
    return dataclasses.replace(problem, design=dataclasses.replace(
        problem.design, observer=ObserverOptions(decay=decay, floor=problem.design.observer.floor)))
