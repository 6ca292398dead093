"""The layout of the closed loop's state vector z (every agent's x_i, then every estimator's x_hat_r^i) and the roles
of the agents a task names; shared by the CasADi laws, the code generator and the reference."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from stlgen.design.assembly import Design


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


# ----------------------------------------------------------------------------------------------------------
# Task terms (Section 3 and eq. (agent's input))
# ----------------------------------------------------------------------------------------------------------
def task_roles(design: Design, i: str):
    """The agents of i's task by role: (communicated task neighbours incl. i, i first; estimated ones)."""
    an = design.analysis
    comm = tuple([i] + [j for j in an.term_targets[i] if j != i])
    est = an.estimated_in_task[i]
    return comm, est


def initial_state(design) -> np.ndarray:
    """z(0): true initial states, then every estimator's initial estimates (Layout order)."""
    problem, an = design.problem, design.analysis
    parts = [np.array(a.initial_state, dtype=float) for a in problem.agents]
    for a in problem.agent_ids:
        for r in an.estimates[a]:
            parts.append(np.array(problem.initial_estimate(a, r), dtype=float))
    return np.concatenate(parts) if parts else np.zeros(0)
