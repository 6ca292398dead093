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
from dataclasses import dataclass

import casadi as ca
import numpy as np

from stlgen.design.assembly import Design
from stlgen.laws.kernel import Kernel
from stlgen.laws.layout import _key, observer_layout
from stlgen.laws.observer import _serial, build_observer, observer_funnels_of
from stlgen.laws.parameters import observer_parameters, task_parameters
from stlgen.laws.task import _task_signature, build_task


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
    ``remark_sign`` s_i (agents with ``controller: remark``, hypothesis checked by :mod:`stlgen.design.checks.remark`),
    the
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
    remark_signs = design.controllers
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
