"""The messages of the deployed agents: what each agent sends once per control period and where each block of
its inbox comes from (Section 2.5: communication only over the edges of G_C, Assumption 2).

Every agent i broadcasts one outbox to its communication neighbours N_i^C:

- ``state``: x_i (for the task terms of its neighbours and for relaying);
- ``estimates``: its own estimates x_hat_r^i, r in N_i^{k-hop} (the peers' inputs of eq. (observer dynamics));
- ``relayed``: the states x_l of its communication neighbours as last received (the relayed inputs x_r of
  eq. (observer dynamics) for a neighbour that does not hear r);
- ``terms``: dRho^psi_i/dx_j Gamma^-1 J eps for every communicated task neighbour j != i (eq. (agent's input)).

Agent i's inbox holds exactly what it needs, each block copied from one sender's outbox: ``states`` (x_l of every
l in N_i^C), ``peer_estimates`` and ``relayed_states`` (in the layout of the observer kernel) and ``terms`` (from
every task source s != i, in the order of the input kernel). :func:`message_plan` lists the copies.
"""
from __future__ import annotations

from dataclasses import dataclass

from stlgen.design.assembly import Design
from stlgen.laws.layout import task_roles


@dataclass(frozen=True)
class Block:
    """A run of ``n`` reals at ``offset`` of one message field, about agent ``about``."""

    offset: int
    n: int
    about: str


@dataclass(frozen=True)
class Copy:
    """Receiver's ``field[offset:offset + n]`` <- ``sender``'s outbox ``source_field[source_offset:...]``."""

    field: str
    offset: int
    n: int
    sender: str
    source_field: str
    source_offset: int
    about: str


@dataclass(frozen=True)
class AgentMessages:
    """Sizes of one agent's inbox and outbox, and the copies that fill its inbox."""

    agent: str
    n_states_in: int          # inbox.states: x_l of every communication neighbour
    n_peer: int               # inbox.peer_estimates
    n_relay_in: int           # inbox.relayed_states
    n_terms_in: int           # inbox.terms: from every task source other than itself
    n_estimates: int          # outbox.estimates
    n_relay_out: int          # outbox.relayed (= n_states_in)
    n_terms_out: int          # outbox.terms: to every communicated task neighbour other than itself
    states: tuple[Block, ...]
    copies: tuple[Copy, ...]
    task_states: tuple[int, ...]     # offsets in inbox.states of the task kernel's x_neighbors, in its order
    terms_assembly: tuple[tuple[str, int, int], ...]  # per source: ("own" | "inbox", offset, n) in kernel order


def _offsets(items, size) -> dict[str, int]:
    out, o = {}, 0
    for it in items:
        out[it] = o
        o += size(it)
    return out


def message_plan(design: Design) -> dict[str, AgentMessages]:
    """Every agent's message sizes and inbox routing, derived from the analysis (deterministic, agent order)."""
    problem, an = design.problem, design.analysis
    n_of = {a.id: a.n for a in problem.agents}
    comm = {a: an.comm_neighbours_excl(a) for a in problem.agent_ids}
    est_off = {a: _offsets(an.estimates[a], n_of.__getitem__) for a in problem.agent_ids}
    state_off = {a: _offsets(comm[a], n_of.__getitem__) for a in problem.agent_ids}
    others = {a: (task_roles(design, a)[0][1:] if a in design.tasks else ()) for a in problem.agent_ids}
    term_off = {a: _offsets(others[a], n_of.__getitem__) for a in problem.agent_ids}
    plan = {}
    for i in problem.agent_ids:
        copies = [Copy("states", state_off[i][b], n_of[b], b, "state", 0, b) for b in comm[i]]
        po = qo = 0
        for r in an.estimates[i]:
            inp = an.estimator_inputs[(i, r)]
            for peer in inp.peers:
                copies.append(Copy("peer_estimates", po, n_of[r], peer, "estimates", est_off[peer][r], r))
                po += n_of[r]
            for relay in inp.relays:
                copies.append(Copy("relayed_states", qo, n_of[r], relay, "relayed", state_off[relay][r], r))
                qo += n_of[r]
        assembly, to = [], 0
        for s in an.term_sources[i]:
            if s == i:
                assembly.append(("own", 0, n_of[i]))
                continue
            copies.append(Copy("terms", to, n_of[i], s, "terms", term_off[s][i], s))
            assembly.append(("inbox", to, n_of[i]))
            to += n_of[i]
        task_states: list[int] = []
        for b in others[i]:
            task_states += [state_off[i][b] + c for c in range(n_of[b])]
        n_states = sum(n_of[b] for b in comm[i])
        plan[i] = AgentMessages(
            agent=i, n_states_in=n_states, n_peer=po, n_relay_in=qo, n_terms_in=to,
            n_estimates=sum(n_of[r] for r in an.estimates[i]), n_relay_out=n_states,
            n_terms_out=sum(n_of[b] for b in others[i]),
            states=tuple(Block(state_off[i][b], n_of[b], b) for b in comm[i]), copies=tuple(copies),
            task_states=tuple(task_states), terms_assembly=tuple(assembly))
    return plan
