"""Where each agent's parts live in the reference closed loop of :mod:`stlgen.reference.simulate`: its slots in the
stacked state, and the routing of the task terms of Section 3 (eq. (agent's input)) to their receivers, as the
generated C's TERM_DEST.
"""
from __future__ import annotations

from dataclasses import dataclass

from stlgen.design.assembly import Design
from stlgen.laws.layout import task_roles
from stlgen.reference.agent import AgentLaws
from stlgen.reference.observer import ObserverLaw
from stlgen.reference.task import TaskLaw


@dataclass
class AgentRef:
    """One agent's laws and where its parts live in the stacked state and the terms buffer."""

    agent: str
    index: int
    n: int
    m: int
    x_offset: int
    u_offset: int
    laws: AgentLaws
    observer: ObserverLaw | None = None
    task: TaskLaw | None = None
    term_dest: tuple = ()   # (offset in the terms buffer, offset in this task's terms, size) per receiver
    terms_in_start: int = 0  # this agent's received terms in the buffer
    terms_in_stop: int = 0

    @property
    def n_hat(self) -> int:
        return 0 if self.observer is None else self.observer.n_hat


def route_terms(design: Design, lay, agents: dict[str, AgentRef], n_of) -> int:
    """Routing of the task terms (as the C's TERM_DEST): one buffer grouped by receiver, in term_sources order;
    the term of task agent i for receiver b goes to slot term_sources[b].index(i) of b's group. Sets each agent's
    slots and returns the buffer's size."""
    an = design.analysis
    start, pos = {}, 0
    for b in lay.agents:
        start[b] = pos
        ref = agents[b]
        ref.terms_in_start, ref.terms_in_stop = pos, pos + len(an.term_sources[b]) * n_of[b]
        pos = ref.terms_in_stop
    for i in lay.tasks:
        comm, _est = task_roles(design, i)
        dest, src = [], 0
        for b in comm:
            dest.append((start[b] + an.term_sources[b].index(i) * n_of[b], src, n_of[b]))
            src += n_of[b]
        agents[i].term_dest = tuple(dest)
    return pos
