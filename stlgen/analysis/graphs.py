"""Graph analysis (Sections 2.2-2.5): task graph, clusters, cluster-induced graph, k, k-hop sets, observer coupling.

``analyse(problem) -> Analysis`` computes everything the later stages need from the graphs, and the report of
Assumptions 2-4 (the paper's numbering). It never raises on a failed assumption; :func:`require_assumptions` does,
with an error that names the agents or edges at fault.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import networkx as nx
import numpy as np

from stlgen.analysis.assumptions import AssumptionCheck, _graph_assumptions
from stlgen.errors import AssumptionError, TaskGraphCycleError
from stlgen.problem.problem import Problem


@dataclass(frozen=True)
class ObserverCoupling:
    """The estimators of one agent r and their coupling M_r = L_r + H_r (text after eq. (observer dynamics)).

    L_r is the Laplacian of G_C restricted to N_r^{k-hop}; H_r = diag(|N_i^C cap N_r^C|). The stacked consensus
    error is xi_r = M_r x_tilde_r, so ||x_tilde_r|| <= ||xi_r|| / lambda_min(M_r).
    """

    estimated: str
    estimators: tuple[str, ...]
    matrix: tuple[tuple[float, ...], ...]
    lambda_min: float


@dataclass(frozen=True)
class EstimatorInputs:
    """What estimator i of r receives (eq. (observer dynamics)):

    ``peers``: l in N_i^C cap N_r^{k-hop}, l != i, each sending its own estimate x_hat_r^l;
    ``relays``: l in N_i^C cap N_r^C, each hearing r directly and relaying the true x_r.
    """

    estimator: str
    estimated: str
    peers: tuple[str, ...]
    relays: tuple[str, ...]


@dataclass(frozen=True)
class Analysis:
    agents: tuple[str, ...]
    communication: nx.Graph
    task_graph: nx.DiGraph
    clusters: tuple[tuple[str, ...], ...]
    cluster_of: Mapping[str, int]
    cluster_graph: nx.DiGraph
    hops: Mapping[tuple[str, str], int]   # D_ij for pairs within k hops and for every task pair
    k: int
    comm_neighbors: Mapping[str, tuple[str, ...]]
    task_neighbors: Mapping[str, tuple[str, ...]]
    khop_neighbors: Mapping[str, tuple[str, ...]]
    estimates: Mapping[str, tuple[str, ...]]
    estimated_in_task: Mapping[str, tuple[str, ...]]
    term_targets: Mapping[str, tuple[str, ...]]
    term_sources: Mapping[str, tuple[str, ...]]
    observers: Mapping[str, ObserverCoupling]
    estimator_inputs: Mapping[tuple[str, str], EstimatorInputs]
    assumptions: tuple[AssumptionCheck, ...]

    def comm_neighbours_excl(self, i: str) -> tuple[str, ...]:
        return tuple(j for j in self.comm_neighbors[i] if j != i)

    @property
    def estimator_pairs(self) -> tuple[tuple[str, str], ...]:
        """Every (estimator i, estimated r) that runs an observer, in agent order."""
        return tuple((i, r) for i in self.agents for r in self.estimates[i])

    def as_dict(self) -> dict:
        return {
            "agents": list(self.agents),
            "clusters": [list(c) for c in self.clusters],
            "cluster_graph": [[f"C{u + 1}", f"C{v + 1}"] for u, v in sorted(self.cluster_graph.edges)],
            "k": self.k,
            "agents_detail": {
                i: {
                    "cluster": f"C{self.cluster_of[i] + 1}",
                    "communication_neighbors": list(self.comm_neighbors[i]),
                    "task_neighbors": list(self.task_neighbors[i]),
                    "khop_neighbors": list(self.khop_neighbors[i]),
                    "estimates": list(self.estimates[i]),
                    "estimated_in_task": list(self.estimated_in_task[i]),
                }
                for i in self.agents
            },
            "observers": {
                r: {
                    "estimators": list(c.estimators),
                    "M": [list(row) for row in c.matrix],
                    "lambda_min": c.lambda_min,
                }
                for r, c in self.observers.items()
            },
            "assumptions": [a.as_dict() for a in self.assumptions],
        }


def _ordered(ids, order: Mapping[str, int]) -> tuple[str, ...]:
    return tuple(sorted(set(ids), key=order.__getitem__))


def analyse(problem: Problem) -> Analysis:
    """Analyse the graphs of ``problem`` (Sections 2.2-2.5). Pure: returns a new :class:`Analysis`."""
    agents = problem.agent_ids
    order = {a: n for n, a in enumerate(agents)}
    comm, task = _graphs(problem, agents)
    comm_nb = {i: _ordered([i, *comm.neighbors(i)], order) for i in agents}
    task_nb = {i: _ordered([i, *task.successors(i)], order) for i in agents}
    clusters, cluster_of, cgraph = _clusters(agents, order, comm, task)
    estimated_in_task = {i: tuple(j for j in task_nb[i] if j not in comm_nb[i]) for i in agents}
    hops, k, khop = _hops(agents, order, comm, estimated_in_task)
    # Which agents are estimated: those some task needs (observer_scope "task"), with every k-hop estimator of
    # them since the consensus error couples them; or every k-hop neighbour ("all", as the paper states it).
    needed = {r for i in agents for r in estimated_in_task[i]}
    scope_all = problem.design.observer_scope == "all"
    estimates = {i: tuple(r for r in khop[i] if scope_all or r in needed) for i in agents}
    observers, inputs = _observer_couplings(agents, estimates, comm_nb)
    term_targets, term_sources = _task_terms(problem, agents, order, comm_nb, task_nb)
    checks = _graph_assumptions(agents, comm, task, clusters, cluster_of, comm_nb, task_nb, observers)
    return Analysis(
        agents=agents,
        communication=nx.freeze(comm),
        task_graph=nx.freeze(task),
        clusters=tuple(clusters),
        cluster_of=cluster_of,
        cluster_graph=nx.freeze(cgraph),
        hops=hops,
        k=k,
        comm_neighbors=comm_nb,
        task_neighbors=task_nb,
        khop_neighbors=khop,
        estimates=estimates,
        estimated_in_task=estimated_in_task,
        term_targets=term_targets,
        term_sources=term_sources,
        observers=observers,
        estimator_inputs=inputs,
        assumptions=checks,
    )


def _graphs(problem: Problem, agents) -> tuple[nx.Graph, nx.DiGraph]:
    """G_C, and the task dependency graph G_T: (i, j) iff phi_i depends on x_j (self-loops kept, Assumption 3)."""
    comm = nx.Graph()
    comm.add_nodes_from(agents)
    comm.add_edges_from(problem.communication)
    task = nx.DiGraph()
    task.add_nodes_from(agents)
    for t in problem.tasks:
        for j in t.formula.body.agents:
            task.add_edge(t.agent, j)
    return comm, task


def _clusters(agents, order, comm: nx.Graph, task: nx.DiGraph):
    """The clusters: weakly connected components of G_T cap G_C (Definition 1), and the cluster-induced graph G'
    (Definition 2)."""
    inter = nx.DiGraph()
    inter.add_nodes_from(agents)
    for (i, j) in task.edges:
        if i != j and comm.has_edge(i, j):
            inter.add_edge(i, j)
    clusters = sorted(
        (_ordered(c, order) for c in nx.weakly_connected_components(inter)), key=lambda c: order[c[0]]
    )
    cluster_of = {a: n for n, c in enumerate(clusters) for a in c}
    cgraph = nx.DiGraph()
    cgraph.add_nodes_from(range(len(clusters)))
    for (i, j) in task.edges:
        if cluster_of[i] != cluster_of[j]:
            cgraph.add_edge(cluster_of[i], cluster_of[j])
    return clusters, cluster_of, cgraph


def _hops(agents, order, comm: nx.Graph, estimated_in_task):
    """D_ij for the pairs that need it, k (eq. (selection of k)) and N_i^{k-hop}."""
    # task neighbours that do not communicate, by breadth-first search on the sparse G_C; unreachable pairs are
    # reported by Assumption 2
    hops: dict[tuple[str, str], int] = {}
    for i in agents:
        for j in estimated_in_task[i]:
            try:
                hops[(i, j)] = nx.shortest_path_length(comm, i, j)
            except nx.NetworkXNoPath:
                pass
    k = max(hops.values()) if hops else 1
    # N_i^{k-hop}: agents at communication distance 2..k (docs/design-rules.md: the shortest-distance reading); the BFS
    # stops at depth k, so the cost is N times the size of a k-neighbourhood, not N^2.
    khop = {}
    for i in agents:
        near = nx.single_source_shortest_path_length(comm, i, cutoff=k)
        for j, d in near.items():
            hops[(i, j)] = d
        khop[i] = _ordered([j for j, d in near.items() if d >= 2], order)
    return hops, k, khop


def _observer_couplings(agents, estimates, comm_nb):
    """Per estimated agent r: its estimators, M_r = L_r + H_r and lambda_min(M_r) (eq. (observer dynamics))."""
    observers: dict[str, ObserverCoupling] = {}
    inputs: dict[tuple[str, str], EstimatorInputs] = {}
    estimators_of: dict[str, list[str]] = {}
    for i in agents:
        for r in estimates[i]:
            estimators_of.setdefault(r, []).append(i)
    for r in agents:
        ests = tuple(estimators_of.get(r, ()))
        if not ests:
            continue
        idx = {i: n for n, i in enumerate(ests)}
        m = np.zeros((len(ests), len(ests)))
        for i in ests:
            peers = tuple(nb for nb in comm_nb[i] if nb != i and nb in idx)
            relays = tuple(nb for nb in comm_nb[i] if nb != i and nb in comm_nb[r])
            inputs[(i, r)] = EstimatorInputs(i, r, peers, relays)
            for peer in peers:
                m[idx[i], idx[i]] += 1.0
                m[idx[i], idx[peer]] -= 1.0
            m[idx[i], idx[i]] += len(relays)
        lam = float(np.min(np.linalg.eigvalsh(m)))
        observers[r] = ObserverCoupling(r, ests, tuple(tuple(float(v) for v in row) for row in m), lam)
    return observers, inputs


def _task_terms(problem: Problem, agents, order, comm_nb, task_nb):
    """Task terms (eq. (agent's input)): i sends dRho_i/dx_j Gamma^-1 J eps to each j in N_i^T cap N_i^C."""
    has_task = {t.agent for t in problem.tasks}
    term_targets = {i: (tuple(j for j in task_nb[i] if j in comm_nb[i]) if i in has_task else ()) for i in agents}
    sources: dict[str, list[str]] = {j: [] for j in agents}
    for i in agents:
        for j in term_targets[i]:
            sources[j].append(i)
    term_sources = {j: _ordered(sources[j], order) for j in agents}
    return term_targets, term_sources


def require_assumptions(analysis: Analysis, numbers=(2, 3, 4)) -> None:
    """Raise an :class:`AssumptionError` for the first failed assumption among ``numbers``."""
    for check in analysis.assumptions:
        if check.number in numbers and check.holds is False:
            if check.number == 3:
                no_loops = nx.DiGraph(analysis.task_graph)
                no_loops.remove_edges_from(list(nx.selfloop_edges(no_loops)))
                cycle = [u for (u, _v) in nx.find_cycle(no_loops)]
                raise TaskGraphCycleError(cycle)
            raise AssumptionError(check.number, check.detail)
