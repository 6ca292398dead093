"""Small problems for every operator of the fragment (G, F, F∘G), built with the Python API: three single
integrators in R^2 on the path a -- b -- c; agent a's task involves c, which it cannot hear (estimated, 2 hops)."""
from __future__ import annotations

import dataclasses

import casadi as ca

from stlgen import stl
from stlgen.problem.agent import make_agent
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.options import DesignOptions, ObserverOptions
from stlgen.problem.problem import Problem, Task
from stlgen.problem.settings import SimulationSettings

X0 = {"a": (-2.0, -2.0), "b": (3.0, 0.0), "c": (6.0, 0.0)}
ESTIMATES = {("a", "c"): (6.3, 0.2), ("c", "a"): (-1.8, -2.3)}


def integrator(aid: str):
    x = ca.SX.sym(f"x_{aid}", 2)
    return make_agent(aid, ca.SX.zeros(2), ca.SX.eye(2), x, X0[aid], ("q0", "q1"), "integrator2")


def body_a():
    """psi_a: reach the disc around (3, 3) and stay within sqrt(30) of c (estimated)."""
    return (stl.ball("a", [3.0, 3.0], 1.0, squared=True), stl.near("a", "c", 30.0, dimension=2))


def operator_problem(operator: str, *, scope: str = "task", t_end: float | None = None, dt: float = 2e-4,
                     formula=None) -> Problem:
    """``operator``: "G" (G[1,2]), "F" (F[1,2]) or "FG" (F[0.5,1]G[0,1], inner window of 1 s)."""
    if formula is None:
        formula = {"G": lambda: stl.always(1.0, 2.0, *body_a()),
                   "F": lambda: stl.eventually(1.0, 2.0, *body_a()),
                   "FG": lambda: stl.eventually_always(0.5, 1.0, 0.0, 1.0, *body_a())}[operator]()
    window_end = {"G": 2.0, "F": 2.0, "FG": 2.0}.get(operator, 2.0)
    tasks = (Task("a", formula), Task("c", stl.always(0.5, 2.0, stl.ball("c", [6.0, 1.0], 1.0, squared=True))))
    return Problem(
        f"op_{operator.lower()}", tuple(integrator(a) for a in "abc"), (("a", "b"), ("b", "c")), tasks,
        disturbance=Disturbance("uniform", 0.3, seed=3),
        simulation=SimulationSettings(t_end=t_end if t_end is not None else window_end + 0.2, dt=dt, save_every=5),
        design=DesignOptions(observer=ObserverOptions(decay=5.0, floor=0.02), observer_scope=scope),
        initial_estimates=dict(ESTIMATES))


def with_formula(problem: Problem, agent: str, formula) -> Problem:
    tasks = tuple(Task(t.agent, formula) if t.agent == agent else t for t in problem.tasks)
    return dataclasses.replace(problem, tasks=tasks)
