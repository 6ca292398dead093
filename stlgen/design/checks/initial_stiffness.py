"""Assumption 9 with numerical room: the start must lie inside the task's funnel far enough from its edges that a
fixed-step run can follow the controller at all.

At t = 0 the task's own term of eq. (agent's input), u_i = -g_i^T d rho / d x_i J(e) eps(e) / Gamma_psi, moves rho
at the rate d rho / dt = -||g_i^T d rho / d x_i||^2 J eps / Gamma_psi; linearised in rho (e = (rho - rho_max) /
Gamma_psi), that is a mode of rate

    lambda_0 = ||g_i(x_0)^T d rho / d x_i (x_0)||^2 (J eps)'(e_0) / Gamma_psi(0)^2,
    (J eps)' = J' eps + J^2,  J = -1 / (e (e + 1)),  J' = (2 e + 1) / (e^2 (e + 1)^2)

(eq. (transformed erro definition)). The rest of the closed loop's Jacobian adds to it for a concave rho and a
constant g (the Hessian term has the same sign), so lambda_0 is a lower bound on the stiffness there. Classic RK4 is
stable on the negative real axis up to dt lambda = 2.785, so a run over [0, t_end] needs at least
t_end lambda_0 / 2.785 steps. When that exceeds :data:`stlgen.limits.MAX_STEPS` times :data:`GENEROUS` the design
refuses: a start within a hair of rho_opt (the room rho_max - rho(0) < rho_opt - rho(0)) makes Gamma_psi(0) tiny and
lambda_0 enormous, a funnel no run can follow (found by the generated sweep: rho_opt - rho(0) = 1e-12 gave
lambda_0 = 6e13 1/s, the design said "ok" and the step-size search found no step). Only the paper's controller
(``gradient``) is checked; the remark's controllers are said to be not checked.
"""
from __future__ import annotations

import math
import threading

import casadi as ca
import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck
from stlgen.limits import MAX_STEPS
from stlgen.problem.problem import Problem
from stlgen.stl.robustness import (
    literal_expression,
    literal_numbers,
    literal_shape,
    numbers_symbols,
    smooth_min_sx,
)
from stlgen.stl.syntax import literal_agents

#: RK4's stability interval on the negative real axis
RK4_REAL_STABILITY = 2.785
#: generous: refuse only when the lower bound lambda_0 alone asks for 100 times the step limit (the bound is exact
#: for the rank-one part and a lower bound for concave rho and constant g; the factor covers the other cases)
GENEROUS = 100.0


def initial_error(td, gamma0: float) -> float:
    """e(0) = (rho(0) - rho_max) / Gamma_psi(0) (eq. (transformed erro definition) at t = 0); -inf when
    Gamma_psi(0) <= 0 (Assumption 9 fails then)."""
    return (td.initial_robustness - td.rho_max) / gamma0 if gamma0 > 0 else -math.inf


def initial_rate(push: float, e0: float, room: float) -> float:
    """lambda_0 = push (J eps)'(e_0) / Gamma_psi(0)^2 with push = ||g^T d rho/dx||^2 and room = rho_max - rho(0),
    written so that no factor over- or underflows: (J eps)' = J^2 (1 + (2 e + 1) eps) and J / Gamma_psi(0) =
    1 / (room (1 + e)) (because e Gamma_psi(0) = -room), so lambda_0 = push (1 + (2 e + 1) eps) / (room (1 + e))^2.
    +inf when the start sits on an edge to within double precision."""
    eps = math.log1p(e0) - math.log(-e0)  # ln((1 + e) / -e), each log finite down to subnormal e
    try:
        return push * (1.0 + (2.0 * e0 + 1.0) * eps) / (room * (1.0 + e0)) ** 2
    except (ZeroDivisionError, OverflowError):
        return math.inf


_GRADIENTS = threading.local()


def _own_gradient(problem: Problem, owner: str, literals, eta: float, values) -> np.ndarray:
    """d rho_hat / d x_owner at ``values``; one CasADi function per structure (the literals' numbers and eta are
    parameters, as for rho^opt's solver in :mod:`stlgen.design.optimum`), cached per thread: the tasks of a
    scenario share a few structures, and building one function per task cost a sixth of the design at N = 2000."""
    agents = literal_agents(literals)
    roles = {a: k for k, a in enumerate(agents)}
    dims = {a: problem.agent(a).n for a in agents}
    key = (roles[owner], tuple(dims[a] for a in agents), tuple(literal_shape(lit, roles) for lit in literals))
    cache = getattr(_GRADIENTS, "cache", None)
    if cache is None:
        cache = _GRADIENTS.cache = {}
    if key not in cache:
        states = {a: ca.SX.sym(f"x_{roles[a]}", dims[a]) for a in agents}
        par = ca.SX.sym("p", 1 + sum(len(literal_numbers(lit)) for lit in literals))
        pos, rows = 1, []
        for lit in literals:
            nums, pos = numbers_symbols(lit, par, pos, dims.__getitem__)
            rows.append(literal_expression(lit, states, nums))
        rho = smooth_min_sx(ca.vertcat(*rows), par[0])
        cache[key] = ca.Function("own_gradient", [*[states[a] for a in agents], par], [ca.gradient(rho, states[owner])])
    numbers = [eta, *[v for lit in literals for v in literal_numbers(lit)]]
    out = cache[key](*[np.asarray(values[a], float) for a in agents], np.asarray(numbers, float))
    return np.asarray(out, dtype=float).reshape(-1)


def initial_stiffness(problem: Problem, td, literals, values, gamma0: float) -> AssumptionCheck | None:
    """The line of Assumption 9's numerical room for the task designed as ``td`` (None for the remark's
    controllers and when e(0) is outside (-1, 0), which the first line of Assumption 9 reports)."""
    agent = problem.agent(td.agent)
    e0 = initial_error(td, gamma0)
    if agent.controller != "gradient" or not -1.0 < e0 < 0.0:
        return None
    grad = _own_gradient(problem, td.agent, literals, td.smoothness, values)
    g = np.array(agent.input_matrix(np.asarray(agent.initial_state, float)), dtype=float)
    room = td.rho_max - td.initial_robustness
    rate = initial_rate(float(np.sum((g.T @ grad) ** 2)), e0, room)
    t_end = problem.simulation.t_end
    dt_need = RK4_REAL_STABILITY / rate if rate > 0 else math.inf       # RK4 stable for dt lambda_0 <= 2.785
    dt_least = t_end / (GENEROUS * MAX_STEPS)                           # the finest step a run may take
    ok = bool(dt_need >= dt_least)
    # every number of the line is a step, a room or a width: no rate (it can be 1e13) reaches the report
    return AssumptionCheck(
        9, f"task of agent {td.agent}: the start leaves the funnel numerical room",
        ok, f"rho_max - rho(0) = {room:.3g} in Gamma_psi(0) = {gamma0:.3g}: the own term's initial rate "
            f"||g^T d rho/dx||^2 (J eps)'(e(0)) / Gamma_psi(0)^2 needs an RK4 step dt <= {dt_need:.3g} s, a run to "
            f"t_end = {t_end:g} may take dt >= {dt_least:.3g} s (the step limit, generously x {GENEROUS:g}; the "
            "margin is in decades)",
        margin=_decades(dt_need, dt_least), time=0.0,
        hint=None if ok else ("the start is too close to the top of the task's robustness (rho_opt - rho(0) = "
                              f"{td.rho_opt - td.initial_robustness:.3g}): move the start or the target"))


def _decades(dt_need: float, dt_least: float) -> float:
    """log10(dt_need / dt_least), +-inf at the ends (no step needed, or none possible)."""
    if dt_need <= 0:
        return -math.inf
    return math.log10(dt_need / dt_least) if math.isfinite(dt_need) else math.inf
