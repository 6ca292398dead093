"""The task terms of one agent as a CasADi kernel: the estimated robustness rho_hat of each conjunct, the smooth
minimum, the funnel error e^psi = (rho_hat - rho^max) / Gamma, eps^psi = ln(-(e + 1) / e), J^psi and the terms d
rho_hat / d x_j Gamma^-1 J eps sent to cluster-mates (eq. (agent's input))."""
from __future__ import annotations

import casadi as ca

from stlgen.design.assembly import AgentTaskDesign, Design
from stlgen.laws.kernel import Kernel
from stlgen.laws.layout import _key, task_roles
from stlgen.laws.observer import _serial
from stlgen.laws.parameters import task_parameters
from stlgen.stl.robustness import literal_expression, literal_shape, numbers_symbols, smooth_min_sx


def _task_signature(design: Design, i: str):
    task = design.problem.required_task(i)
    td = design.tasks[i]
    comm, est = task_roles(design, i)
    roles = {a: ("c", k) for k, a in enumerate(comm)}
    roles.update({a: ("e", k) for k, a in enumerate(est)})
    dims = tuple(design.problem.agent(a).n for a in comm) + tuple(design.problem.agent(a).n for a in est)
    lits = [literal_shape(lit, roles) + (cd.tightening.kind, tuple(roles[a] for a, _w in cd.tightening.weights))
            for lit, cd in zip(task.formula.body.literals, td.conjuncts, strict=True)]
    return (dims, len(comm), len(est), tuple(lits), tuple(_serial(design.error_bounds[a].funnel) for a in est))


def build_task(design: Design, i: str) -> Kernel:
    """The task kernel of agent ``i``: rho_hat^psi, e^psi, eps^psi, J^psi and the terms
    d rho_hat / d x_j Gamma^-1 J eps of eq. (agent's input), with every designed number a parameter."""
    task = design.problem.required_task(i)
    comm, est = task_roles(design, i)
    t = ca.SX.sym("t")
    x_own, x_nb, x_est, states, dims = _task_states(design, i, comm, est)
    sig = _task_signature(design, i)
    n_par = len(task_parameters(design, i))
    par = ca.SX.sym("p", n_par)
    rho_max, eta = par[0], par[1]
    rhos, gammas, tight_specs, pos = _conjuncts(design.tasks[i], task, states, dims, t, par, 2)
    deltas, pos = _error_bounds(design, est, t, par, pos)
    assert pos == n_par, (pos, n_par)
    tightened = [gamma - _tightening(kind, radius, weights, deltas)    # Gamma_j = gamma_j - rho^t_j
                 for gamma, (kind, radius, weights) in zip(gammas, tight_specs, strict=True)]
    robustness = smooth_min_sx(ca.vertcat(*rhos), eta)              # rho_hat^psi (smooth conjunction)
    time_f = ca.Function("task_time", [t, par], [smooth_min_sx(ca.vertcat(*tightened), eta)],  # Gamma_psi(t)
                         ["t", "p"], ["tightened_funnel"], {"cse": True})
    funnel = ca.SX.sym("tightened_funnel")
    e = (robustness - rho_max) / funnel                              # e^psi
    eps = ca.log(-(e + 1.0) / e)                                     # eps^psi = T(e)
    jac = -1.0 / (e * (e + 1.0))                                     # J^psi
    scale = jac * eps / funnel
    terms = [ca.gradient(robustness, states[a]) * scale for a in comm]
    stage_f = ca.Function(
        "task_stage", [funnel, x_own, x_nb, x_est, par], [ca.vertcat(*terms), e, robustness],
        ["tightened_funnel", "x_own", "x_neighbors", "xhat_task", "p"], ["terms", "funnel_error", "robustness"],
        {"cse": True})
    gamma = time_f(t, par)
    f = ca.Function(
        "task_terms", [t, x_own, x_nb, x_est, par], [*stage_f(gamma, x_own, x_nb, x_est, par), gamma],
        ["t", "x_own", "x_neighbors", "xhat_task", "p"], ["terms", "funnel_error", "robustness", "tightened_funnel"],
        {"cse": True})
    return Kernel("task", _key("task", sig), f, n_par, time_f, stage_f)


def _task_states(design: Design, i: str, comm, est):
    """The kernel's state arguments: x_i, the communicating task neighbours' x_j, the estimates x_hat_r^i."""
    problem = design.problem
    dims = {a: problem.agent(a).n for a in (*comm, *est)}
    x_own = ca.SX.sym("x_own", dims[i])
    x_nb = ca.SX.sym("x_neighbors", sum(dims[a] for a in comm[1:]))
    x_est = ca.SX.sym("xhat_task", sum(dims[a] for a in est))
    states = {i: x_own}
    o = 0
    for a in comm[1:]:
        states[a] = x_nb[o:o + dims[a]]
        o += dims[a]
    o = 0
    for a in est:
        states[a] = x_est[o:o + dims[a]]
        o += dims[a]
    return x_own, x_nb, x_est, states, dims


def _conjuncts(td: AgentTaskDesign, task, states, dims, t, par, pos: int):
    """Per conjunct: rho_j (eq. (robustness)), gamma_j(t) and its tightening's numbers, read from ``par``."""
    rhos, gammas, tight_specs = [], [], []
    for lit, cd in zip(task.formula.body.literals, td.conjuncts, strict=True):
        nums, pos = numbers_symbols(lit, par, pos, dims.__getitem__)
        rhos.append(literal_expression(lit, states, nums))
        g0, ginf, decay = par[pos], par[pos + 1], par[pos + 2]
        pos += 3
        gammas.append((g0 - ginf) * ca.exp(-decay * t) + ginf)     # gamma_j(t)
        radius = None
        if cd.tightening.kind.startswith("radius"):
            radius = par[pos]
            pos += 1
        weights = []
        for a, _w in cd.tightening.weights:
            weights.append((a, par[pos]))
            pos += 1
        tight_specs.append((cd.tightening.kind, radius, weights))
    return rhos, gammas, tight_specs, pos


def _error_bounds(design: Design, est, t, par, pos: int):
    """delta_r(t) of every estimated agent (the observer's guaranteed bound), read from ``par``."""
    deltas = {}
    for a in est:
        scale, quad, lin, const, decay = (par[pos + k] for k in range(5))
        pos += 5
        custom = design.error_bounds[a].funnel
        if custom is not None:
            deltas[a] = scale * custom(t)                               # delta_r(t) of a user-given funnel
            continue
        ex = ca.exp(-decay * t)
        deltas[a] = scale * ca.sqrt(quad * ex * ex + lin * ex + const)  # delta_r(t)
    return deltas, pos


def _tightening(kind: str, radius, weights, deltas) -> ca.SX | float:
    """rho^t_j(t) of one conjunct (Assumption 5, Example 1 and its variants)."""
    if kind == "none":
        return 0.0
    d: ca.SX | float = 0.0
    for a, w in weights:
        d = d + w * deltas[a]
    if kind == "radius_squared":
        assert radius is not None, kind
        return radius**2 - ca.fmax(radius - d, 0) ** 2
    if kind == "radius_squared_outside":
        assert radius is not None, kind
        return 2 * radius * d + d * d
    return d
