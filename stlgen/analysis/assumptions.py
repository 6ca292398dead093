"""The checks of the paper's assumptions as values (AssumptionCheck: number, verdict, detail, margin, time), and the
three the analysis decides from the graphs alone: Assumption 2 (G_C connected and undirected), Assumption 3 (G_T
acyclic, self-loops allowed) and Assumption 4 (task neighbours inside a cluster communicate)."""
from __future__ import annotations

from dataclasses import dataclass

import networkx as nx


@dataclass(frozen=True)
class AssumptionCheck:
    """One line of the assumption report: the assumption's number, whether it holds, and the deciding detail."""

    number: int
    title: str
    holds: bool | None  # None: assumed, not checkable
    detail: str
    margin: float | None = None
    time: float | None = None
    hint: str | None = None  # one fix that works, for a failed check

    def as_dict(self) -> dict:
        return {
            "number": self.number,
            "title": self.title,
            "holds": self.holds,
            "detail": self.detail,
            "margin": self.margin,
            "time": self.time,
            "hint": self.hint,
        }


def _graph_assumptions(agents, comm, task, clusters, cluster_of, comm_nb, task_nb, observers):
    checks: list[AssumptionCheck] = []
    # Assumption 2: G_C connected and undirected (undirected by construction).
    components = list(nx.connected_components(comm))
    if len(components) == 1:
        checks.append(AssumptionCheck(2, "G_C connected, undirected", True,
                                      f"{comm.number_of_edges()} edges, connected"))
    else:
        parts = " | ".join("{" + ", ".join(sorted(c, key=agents.index)) + "}" for c in components)
        checks.append(AssumptionCheck(2, "G_C connected, undirected", False, "the communication graph falls apart "
                                      f"into {len(components)} components: {parts}"))
    # Assumption 3: G_T acyclic, self-loops allowed.
    no_loops = nx.DiGraph(task)
    no_loops.remove_edges_from(nx.selfloop_edges(no_loops))
    if nx.is_directed_acyclic_graph(no_loops):  # O(N + E); find_cycle only when there is one to name
        checks.append(AssumptionCheck(3, "G_T acyclic (self-loops allowed)", True, "no directed cycle"))
    else:
        path = [u for (u, _v) in nx.find_cycle(no_loops)]
        checks.append(AssumptionCheck(3, "G_T acyclic (self-loops allowed)", False,
                                      "tasks of agents " + " \u2192 ".join(path + [path[0]]) + " form a cycle"))
    # Assumption 4: task neighbours within a cluster communicate.
    bad = []
    for i in agents:
        for j in task_nb[i]:
            if j != i and cluster_of[j] == cluster_of[i] and j not in comm_nb[i]:
                bad.append((i, j))
    if bad:
        checks.append(AssumptionCheck(4, "intra-cluster task neighbours communicate", False,
                                      "task edges inside a cluster without a communication edge: "
                                      + ", ".join(f"{i} \u2192 {j}" for i, j in bad)))
    else:
        checks.append(AssumptionCheck(4, "intra-cluster task neighbours communicate", True, f"{len(clusters)} "
                                      "clusters, every intra-cluster task edge is a communication edge"))
    return tuple(checks)
