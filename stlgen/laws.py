"""Per-agent symbolic laws in CasADi SX (Sections 2.5 and 4), with every number as a parameter.

For each agent i three functions, whose inputs are exactly what agent i can know:

- ``observer``  (eq. (observer dynamics)): t, its own estimates x_hat^i, its peers' estimates x_hat_r^l
  (l in N_i^C cap N_r^{k-hop}) and the states x_r relayed by the neighbours that hear r
  -> x_hat^i', observer normalized errors e_r^i;
- ``task_terms`` (eq. (agent's input), the summands): t, x_i, the states of its communicating task neighbours, its
  own estimates of its non-communicating task neighbours -> dRho^psi_i/dx_j Gamma_psi^-1 J eps for each
  j in N_i^T cap N_i^C (i first), e^psi_i, rho_hat^psi_i, Gamma_psi_i;
- ``input``: x_i and the terms received -> u_i = -g_i(x_i)^T sum terms.

Plus the plant x' = f(x) + g(x) u + w of each dynamics model. Numbers (targets, radii, funnel parameters,
error-bound coefficients) enter through a parameter vector ``p`` so agents of the same *structure* share one
kernel (the structure key says when two agents have the same structure); :func:`observer_parameters` and
:func:`task_parameters` pack the numbers of one agent in the kernel's order.
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from .design import AgentTaskDesign, Design
from .remark import check_controllers
from .stl import literal_expression, literal_numbers, literal_shape, numbers_symbols, smooth_min_sx


@dataclass(frozen=True, eq=False)
class Kernel:
    """One CasADi function shared by every agent of one structure, and its parameter count."""

    kind: str            # "observer" | "task" | "input" | "plant"
    key: str             # structure key (hash)
    function: ca.Function
    n_params: int
    #: observer and task kernels: the part that depends on t alone, (t, p) -> time values (observer: rho_r^i(t)
    #: per estimated agent; task: Gamma_psi(t), the smooth min of gamma_j(t) - rho^t_j(t)), and the rest,
    #: (time values, the other inputs but t) -> the outputs but Gamma_psi. ``function`` is their composition.
    time_function: ca.Function | None = None
    stage_function: ca.Function | None = None

    def split(self) -> tuple[ca.Function, ca.Function]:
        """(time function, stage function) of an observer or task kernel; an error naming the kernel if it has none."""
        if self.time_function is None or self.stage_function is None:
            raise ValueError(f"the {self.kind} kernel {self.key} is not split at its time values")
        return self.time_function, self.stage_function


@dataclass(frozen=True, eq=False)
class AgentLaws:
    """The kernels one agent uses and its own numbers for them."""

    agent: str
    observer: Kernel | None
    observer_params: np.ndarray
    task: Kernel | None
    task_params: np.ndarray
    input: Kernel
    plant: Kernel


@dataclass(frozen=True, eq=False)
class SystemLaws:
    design: Design
    agents: tuple[AgentLaws, ...]
    kernels: tuple[Kernel, ...]  # distinct kernels, in first-use order

    def of(self, agent: str) -> AgentLaws:
        return self._by_agent[agent]

    @functools.cached_property
    def _by_agent(self) -> dict[str, AgentLaws]:
        return {a.agent: a for a in self.agents}


@dataclass(frozen=True)
class Layout:
    """Where everything lives in the stacked closed-loop state z = [x_1..x_N, xhat^1..xhat^N] and the outputs.

    Shared by the generated simulation, the CasADi stacked right-hand side and the Python wrappers.
    """

    agents: tuple[str, ...]
    x_offset: Mapping[str, int]
    xhat_offset: Mapping[str, int]
    estimates: Mapping[tuple[str, str], int]  # (estimator, estimated) -> offset in z
    u_offset: Mapping[str, int]
    tasks: tuple[str, ...]
    n_x: int
    n_z: int
    n_u: int
    n_w: int
    n_obs: int
    work: int = 0


def make_layout(design: Design) -> Layout:
    problem, an = design.problem, design.analysis
    agents = problem.agent_ids
    n_of = {a.id: a.n for a in problem.agents}
    x_off, off = {}, 0
    for a in agents:
        x_off[a] = off
        off += n_of[a]
    n_x = off
    xh_off, est_off = {}, {}
    for a in agents:
        xh_off[a] = off
        for r in an.estimates[a]:
            est_off[(a, r)] = off
            off += n_of[r]
    u_off, uo = {}, 0
    for agent in problem.agents:
        u_off[agent.id] = uo
        uo += agent.m
    tasks = tuple(a for a in agents if a in design.tasks)
    return Layout(agents=agents, x_offset=x_off, xhat_offset=xh_off, estimates=est_off, u_offset=u_off,
                  tasks=tasks, n_x=n_x, n_z=off, n_u=uo, n_w=n_x, n_obs=off - n_x)


def _key(*parts) -> str:
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------------------
# Observer (eq. (observer dynamics))
# ----------------------------------------------------------------------------------------------------------
def observer_layout(design: Design, i: str):
    """[(r, n_r, number of peers, number of relays)] for each r in N_i^{k-hop}, in order."""
    an = design.analysis
    out = []
    for r in an.estimates[i]:
        inp = an.estimator_inputs[(i, r)]
        out.append((r, design.problem.agent(r).n, len(inp.peers), len(inp.relays)))
    return tuple(out)


def observer_parameters(design: Design, i: str) -> np.ndarray:
    """(rho0, rho_inf, decay) per estimated agent r, in N_i^{k-hop} order."""
    vals = []
    for r in design.analysis.estimates[i]:
        f = design.observer_funnels[(i, r)]
        vals += [f.rho0, f.rho_inf, f.decay]
    return np.array(vals, dtype=float)


def observer_gain(e, gain: str):
    """J(e): the paper's printed ln(2/(1-e^2)) or the derivative of eps, 2/(1-e^2) (docs/numerics.md)."""
    if gain == "derivative":
        return 2.0 / (1.0 - e * e)
    return ca.log(2.0 / (1.0 - e * e))


def observer_coordinate(xi, rho, gain: str):
    """One coordinate of eq. (observer dynamics) from its consensus error xi_r^i and funnel rho_r^i(t):
    e = xi / rho, eps = ln((1 + e) / (1 - e)), x_hat' = -J(e) eps / rho. Returns (x_hat', e)."""
    e = xi / rho
    eps = ca.log((1.0 + e) / (1.0 - e))
    jac = observer_gain(e, gain)
    return -jac * eps / rho, e


def observer_coordinate_function(gain: str) -> ca.Function:
    """:func:`observer_coordinate` as a function, (xi, rho) -> (x_hat', e): the same for every coordinate of every
    estimator, so the simulation evaluates all of them as the lanes of one kernel."""
    xi, rho = ca.SX.sym("xi"), ca.SX.sym("rho")
    dot, e = observer_coordinate(xi, rho, gain)
    return ca.Function("observer_coordinate", [xi, rho], [dot, e], ["xi", "rho"], ["xhat_dot", "observer_error"],
                       {"cse": True})


def _serial(f) -> str | None:
    return None if f is None else f.serialize()


def observer_funnels_of(design: Design, i: str) -> tuple:
    """The user-given funnel function (or None: exponential) of each agent i estimates, in layout order."""
    return tuple(design.observer_funnels[(i, r)].funnel for r in design.analysis.estimates[i])


def build_observer(layout, gain: str, funnels: tuple = ()) -> Kernel:
    n_hat = sum(n for _, n, _, _ in layout)
    n_peer = sum(n * p for _, n, p, _ in layout)
    n_relay = sum(n * q for _, n, _, q in layout)
    t = ca.SX.sym("t")
    xhat = ca.SX.sym("xhat", n_hat)
    peers = ca.SX.sym("peer_estimates", n_peer)
    relays = ca.SX.sym("relayed_states", n_relay)
    par = ca.SX.sym("p", 3 * len(layout))
    rhos = []
    for k in range(len(layout)):
        rho0, rho_inf, decay = par[3 * k], par[3 * k + 1], par[3 * k + 2]
        custom = funnels[k] if funnels else None
        if custom is not None:
            rhos.append(custom(t))                                     # a user-given rho_r^i(t)
        else:
            rhos.append((rho0 - rho_inf) * ca.exp(-decay * t) + rho_inf)  # rho_r^i(t)
    rho_of_t = ca.SX.sym("rho", len(layout))
    dots, errs = [], []
    oh = op = oq = 0
    for k, (_r, n, np_, nq) in enumerate(layout):
        rho = rho_of_t[k]
        own = xhat[oh:oh + n]
        xi = ca.SX.zeros(n)                                            # xi_r^i, per coordinate
        for peer in range(np_):
            xi += own - peers[op + peer * n: op + (peer + 1) * n]
        for q in range(nq):
            xi += own - relays[oq + q * n: oq + (q + 1) * n]
        dot, e = observer_coordinate(xi, rho, gain)
        dots.append(dot)
        errs.append(e)
        oh += n
        op += n * np_
        oq += n * nq
    time_f = ca.Function("observer_time", [t, par], [ca.vertcat(*rhos) if rhos else ca.SX(0, 1)], ["t", "p"],
                         ["rho"], {"cse": True})
    stage_f = ca.Function(
        "observer_stage", [rho_of_t, xhat, peers, relays],
        [ca.vertcat(*dots) if dots else ca.SX(0, 1), ca.vertcat(*errs) if errs else ca.SX(0, 1)],
        ["rho", "xhat", "peer_estimates", "relayed_states"], ["xhat_dot", "observer_error"], {"cse": True})
    f = ca.Function(
        "observer", [t, xhat, peers, relays, par], stage_f.call([time_f(t, par), xhat, peers, relays]),
        ["t", "xhat", "peer_estimates", "relayed_states", "p"], ["xhat_dot", "observer_error"],
        {"cse": True})
    shape = tuple((n, p, q) for _r, n, p, q in layout)
    return Kernel("observer", _key("observer", shape, gain, tuple(_serial(c) for c in funnels)), f, 3 * len(layout),
                  time_f, stage_f)


# ----------------------------------------------------------------------------------------------------------
# Task terms (Section 3 and eq. (agent's input))
# ----------------------------------------------------------------------------------------------------------
def task_roles(design: Design, i: str):
    """The agents of i's task by role: (communicated task neighbours incl. i, i first; estimated ones)."""
    an = design.analysis
    comm = tuple([i] + [j for j in an.term_targets[i] if j != i])
    est = an.estimated_in_task[i]
    return comm, est


def task_parameters(design: Design, i: str) -> np.ndarray:
    """Numbers of agent i's task kernel: rho_max, eta; per conjunct its predicate numbers, (gamma0, gamma_inf,
    decay), its tightening radius and weights; per estimated agent its error-bound coefficients."""
    td = design.tasks[i]
    task = design.problem.required_task(i)
    vals = [td.rho_max, td.smoothness]
    for lit, cd in zip(task.formula.body.literals, td.conjuncts, strict=True):
        vals += literal_numbers(lit)
        vals += [cd.funnel.gamma0, cd.funnel.gamma_inf, cd.funnel.decay]
        if cd.tightening.kind != "none":
            if cd.tightening.kind.startswith("radius"):
                vals.append(cd.tightening.radius)
            vals += [w for _a, w in cd.tightening.weights]
    for r in design.analysis.estimated_in_task[i]:
        b = design.error_bounds[r]
        vals += [b.scale, b.quadratic, b.linear, b.constant, b.decay]
    return np.array(vals, dtype=float)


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
    problem = design.problem
    task = problem.required_task(i)
    td: AgentTaskDesign = design.tasks[i]
    comm, est = task_roles(design, i)
    dims = {a: problem.agent(a).n for a in (*comm, *est)}
    t = ca.SX.sym("t")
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

    sig = _task_signature(design, i)
    n_par = len(task_parameters(design, i))
    par = ca.SX.sym("p", n_par)
    rho_max, eta = par[0], par[1]
    pos = 2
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
    assert pos == n_par, (pos, n_par)
    tightened = []
    for gamma, (kind, radius, weights) in zip(gammas, tight_specs, strict=True):
        rt: ca.SX | float
        if kind == "none":
            rt = 0.0
        else:
            d: ca.SX | float = 0.0
            for a, w in weights:
                d = d + w * deltas[a]
            if kind == "radius_squared":
                assert radius is not None, kind
                rt = radius**2 - ca.fmax(radius - d, 0) ** 2
            elif kind == "radius_squared_outside":
                assert radius is not None, kind
                rt = 2 * radius * d + d * d
            else:
                rt = d
        tightened.append(gamma - rt)                                 # Gamma_j = gamma_j - rho^t_j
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


# ----------------------------------------------------------------------------------------------------------
# Input (eq. (agent's input)) and plant (eq. (agent's dynamic))
# ----------------------------------------------------------------------------------------------------------
def _model_key(agent) -> str:
    """Structure key of an agent's dynamics: the serialized f and g, rebuilt over canonical symbols so that the
    names the user gave the state symbols or functions do not split agents of the same model."""
    x = ca.SX.sym("x", agent.n)
    f = ca.Function("drift", [x], [agent.drift(x)])
    g = ca.Function("input_matrix", [x], [agent.input_matrix(x)])
    return _key(f.serialize(), g.serialize())


def build_input(agent, n_sources: int, remark_sign: int | None = None) -> Kernel:
    """u_i from the sum of the received task terms: eq. (agent's input), u = -g_i(x_i)^T sum; or, with
    ``remark_sign`` s_i (agents with ``controller: remark``, hypothesis checked by :mod:`stlgen.remark`), the
    controller of the remark after the proof of Theorem 1, u = -s_i sum (g_i square, symmetric, of sign s_i)."""
    x = ca.SX.sym("x_own", agent.n)
    terms = ca.SX.sym("terms_in", agent.n * n_sources)
    total = ca.SX.zeros(agent.n)
    for k in range(n_sources):
        total += terms[k * agent.n:(k + 1) * agent.n]
    if remark_sign is None:
        u = -ca.mtimes(agent.input_matrix(x).T, total)
        key = _key("input", _model_key(agent), n_sources)
    else:
        u = -float(remark_sign) * total
        key = _key("input", "remark", agent.n, n_sources, int(remark_sign))
    f = ca.Function("input", [x, terms], [u], ["x_own", "terms_in"], ["u"], {"cse": True})
    return Kernel("input", key, f, 0)


def build_plant(agent) -> Kernel:
    x = ca.SX.sym("x", agent.n)
    u = ca.SX.sym("u", agent.m)
    w = ca.SX.sym("w", agent.n)
    xdot = agent.drift(x) + ca.mtimes(agent.input_matrix(x), u) + w
    f = ca.Function("plant", [x, u, w], [xdot], ["x", "u", "w"], ["xdot"], {"cse": True})
    return Kernel("plant", _key("plant", _model_key(agent)), f, 0)


def actuation(input_kernel: Kernel, plant_kernel: Kernel) -> ca.Function:
    """Input and plant of one agent as one function, (x_i, terms received, w_i) -> (u_i, x_i'), so that g(x_i),
    which both use, is evaluated once (eqs. (agent's input) and (agent's dynamic))."""
    fi, fp = input_kernel.function, plant_kernel.function
    x = ca.SX.sym("x_own", fi.nnz_in(0))
    terms = ca.SX.sym("terms_in", fi.nnz_in(1))
    w = ca.SX.sym("w", fp.nnz_in(2))
    u = fi(x, terms)
    return ca.Function("actuation", [x, terms, w], [u, fp(x, u, w)], ["x_own", "terms_in", "w"], ["u", "xdot"],
                       {"cse": True})


def build_laws(design: Design) -> SystemLaws:
    """The kernels of every agent, each built once per structure."""
    cache: dict[tuple, Kernel] = {}
    order: list[Kernel] = []

    def shared(sig, make) -> Kernel:
        if sig not in cache:
            k = make()
            cache[sig] = k
            order.append(k)
        return cache[sig]

    problem, an = design.problem, design.analysis
    agents = []
    model_keys: dict[tuple[int, int], str] = {}
    remark_signs = check_controllers(problem) if any(a.controller == "remark" for a in problem.agents) else {}
    for a in problem.agents:
        i = a.id
        obs = None
        if an.estimates[i]:
            layout = observer_layout(design, i)
            shape = tuple((n, p, q) for _r, n, p, q in layout)  # which agents are estimated is data, not structure
            customs = observer_funnels_of(design, i)
            obs = shared(("observer", shape, design.gain, tuple(_serial(c) for c in customs)),
                         functools.partial(build_observer, layout, design.gain, customs))
        task = None
        if i in design.tasks:
            sig = _task_signature(design, i)
            task = shared(("task", sig), functools.partial(build_task, design, i))
        n_src = len(an.term_sources[i])
        dyn = (id(a.drift), id(a.input_matrix))
        if dyn not in model_keys:
            model_keys[dyn] = _model_key(a)
        mk = model_keys[dyn]
        if a.controller == "remark":
            sign = remark_signs[i].sign
            inp = shared(("input", "remark", a.n, n_src, sign), functools.partial(build_input, a, n_src, sign))
        else:
            inp = shared(("input", mk, n_src), functools.partial(build_input, a, n_src))
        plant = shared(("plant", mk), functools.partial(build_plant, a))
        agents.append(AgentLaws(
            agent=i, observer=obs, observer_params=observer_parameters(design, i) if obs else np.zeros(0),
            task=task, task_params=task_parameters(design, i) if task else np.zeros(0), input=inp, plant=plant))
    return SystemLaws(design=design, agents=tuple(agents), kernels=tuple(order))


def parameter_tables(laws: SystemLaws) -> tuple[np.ndarray, np.ndarray]:
    """The simulation's OBSERVER_P and TASK_P tables: every agent's observer numbers (agent order), then every
    tasked agent's task numbers (agent order), as the generated simulation lays them out."""
    obs = [al.observer_params for al in laws.agents]
    task = [al.task_params for al in laws.agents if al.task is not None]
    return (np.concatenate(obs) if obs else np.zeros(0), np.concatenate(task) if task else np.zeros(0))


def same_structure(a: SystemLaws, b: SystemLaws) -> bool:
    """Whether two designs use the same kernels agent by agent (so one build serves both)."""
    if len(a.agents) != len(b.agents):
        return False
    for x, y in zip(a.agents, b.agents, strict=True):
        for kx, ky in ((x.observer, y.observer), (x.task, y.task), (x.input, y.input), (x.plant, y.plant)):
            if kx is None or ky is None:
                if kx is not ky:
                    return False
            elif kx.key != ky.key:
                return False
    return True
