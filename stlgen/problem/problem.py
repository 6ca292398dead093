"""The problem: agents with dynamics (eq. (agent's dynamic)), communication graph G_C, one STL task per agent,
disturbances, simulation settings and design options. Plain immutable values; built by the Python API or by
:mod:`stlgen.spec.reader` from a YAML file.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Mapping

from stlgen.errors import SpecError
from stlgen.problem.agent import CONTROLLERS, Agent
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.network import Network, check_links
from stlgen.problem.options import DesignOptions
from stlgen.problem.settings import SimulationSettings
from stlgen.stl.robustness import form_of
from stlgen.stl.syntax import Formula


@dataclass(frozen=True)
class Task:
    """phi_i: the STL task of one agent, with the text it was written as."""

    agent: str
    formula: Formula
    text: str = ""


@dataclass(frozen=True, eq=False)
class Problem:
    """The whole problem description: what a user writes (Python API or YAML spec)."""

    name: str
    agents: tuple[Agent, ...]
    communication: tuple[tuple[str, str], ...]
    tasks: tuple[Task, ...]
    disturbance: Disturbance = Disturbance()
    simulation: SimulationSettings = SimulationSettings()
    design: DesignOptions = DesignOptions()
    #: the exchange the deployment runs over (the spec's ``network:`` section); None: the paper's continuous loop
    network: Network | None = None
    initial_estimates: Mapping[tuple[str, str], tuple[float, ...]] = field(default_factory=dict)
    default_estimate: str = "own"
    source: str | None = None
    #: tasks whose formula is only ``true`` (eq. (definition of non temporal formula)): trivially satisfied, no
    #: funnel and no controller term; moved here from ``tasks`` on construction, so the analysis and the design
    #: never see them (the design report and the verification list them)
    trivial_tasks: tuple[Task, ...] = ()

    def __post_init__(self) -> None:
        if any(t.formula.body.trivial for t in self.tasks):
            object.__setattr__(self, "trivial_tasks",
                               tuple(self.trivial_tasks) + tuple(t for t in self.tasks if t.formula.body.trivial))
            object.__setattr__(self, "tasks", tuple(t for t in self.tasks if not t.formula.body.trivial))
        validate_problem(self)

    @functools.cached_property
    def agent_ids(self) -> tuple[str, ...]:
        return tuple(a.id for a in self.agents)

    @functools.cached_property
    def _by_id(self) -> dict[str, Agent]:
        return {a.id: a for a in self.agents}

    @functools.cached_property
    def _task_by_agent(self) -> dict[str, Task]:
        return {t.agent: t for t in self.tasks}

    @functools.cached_property
    def agent_index(self) -> dict[str, int]:
        """Position of each agent in spec order."""
        return {a.id: k for k, a in enumerate(self.agents)}

    def agent(self, agent_id: str) -> Agent:
        return self._by_id[agent_id]

    def task_of(self, agent_id: str) -> Task | None:
        return self._task_by_agent.get(agent_id)

    def required_task(self, agent_id: str) -> Task:
        """The task of an agent that must have one (a tasked agent of the design); an error naming it if not."""
        task = self._task_by_agent.get(agent_id)
        if task is None:
            raise ValueError(f"agent {agent_id!r} has no task")
        return task

    def initial_estimate(self, estimator: str, estimated: str) -> tuple[float, ...]:
        """x_hat_r^i(0): given explicitly, or the estimator's own initial state ("own"), or zero ("zero")."""
        if (estimator, estimated) in self.initial_estimates:
            return self.initial_estimates[(estimator, estimated)]
        n = self.agent(estimated).n
        if self.default_estimate == "zero":
            return (0.0,) * n
        own = self.agent(estimator).initial_state
        if len(own) != n:
            return (0.0,) * n
        return own


def validate_problem(p: Problem) -> None:
    """Structural checks that need no graph analysis; every message names the offending item."""
    ids = _agents_by_id(p)
    _check_edges(p, ids)
    _check_tasks(p, ids)
    _check_estimates_and_disturbance(p, ids)


def _agents_by_id(p: Problem) -> dict[str, Agent]:
    if not p.agents:
        raise SpecError("the problem has no agents")
    ids: dict[str, Agent] = {}
    for a in p.agents:
        if a.id in ids:
            raise SpecError(f"duplicate agent id {a.id!r}")
        if not a.id:
            raise SpecError("an agent has an empty id")
        if a.controller not in CONTROLLERS:
            raise SpecError(f"agent {a.id}: controller {a.controller!r} is not one of {', '.join(CONTROLLERS)}")
        ids[a.id] = a
    return ids


def _check_edges(p: Problem, ids: Mapping[str, Agent]) -> None:
    seen_edges: set[frozenset] = set()
    for (u, v) in p.communication:
        for end in (u, v):
            if end not in ids:
                raise SpecError(f"communication edge ({u}, {v}) names agent {end!r}, which does not exist")
        if u == v:
            raise SpecError(f"communication edge ({u}, {v}) is a self-edge")
        key = frozenset((u, v))
        if key in seen_edges:
            raise SpecError(f"communication edge ({u}, {v}) is listed twice")
        seen_edges.add(key)


def _check_tasks(p: Problem, ids: Mapping[str, Agent]) -> None:
    tasked: set[str] = set()
    for t in p.tasks:
        if t.agent not in ids:
            raise SpecError(f"task {t.text or t.formula.text!r} is assigned to agent {t.agent!r}, which does not exist")
        if t.agent in tasked:
            raise SpecError(f"agent {t.agent} has more than one task")
        tasked.add(t.agent)
        for lit in t.formula.body.literals:
            for other in lit.agents:
                if other not in ids:
                    raise SpecError(f"task of agent {t.agent}: predicate {lit.text!r} uses unknown agent {other!r}")
            check_literal_dimensions(lit, ids, t.agent)
        if t.agent not in t.formula.body.agents:
            raise SpecError(
                f"task of agent {t.agent}: no predicate uses x[{t.agent}]; a task must depend on its own agent's state"
                " (Assumption 7 (i))"
            )
    for t in p.trivial_tasks:
        if t.agent not in ids or t.agent in tasked:
            raise SpecError(f"trivially true task {t.text or t.formula.text!r} of agent {t.agent!r}: "
                            + ("the agent does not exist" if t.agent not in ids else "the agent has another task"))
        tasked.add(t.agent)


def _check_estimates_and_disturbance(p: Problem, ids: Mapping[str, Agent]) -> None:
    for (i, r), est in p.initial_estimates.items():
        if i not in ids or r not in ids:
            raise SpecError(f"initial estimate ({i}, {r}) names an unknown agent")
        if len(est) != ids[r].n:
            raise SpecError(f"initial estimate of agent {r} by agent {i} has {len(est)} components, "
                            f"expected {ids[r].n}")
    if p.default_estimate not in ("own", "zero"):
        raise SpecError(f"default_estimate {p.default_estimate!r} must be 'own' or 'zero'")
    if p.network is not None:
        if not isinstance(p.network, Network):
            raise SpecError(f"network must be a stlgen Network, got {type(p.network).__name__}")
        check_links(p.network, p.communication)
    for aid in p.disturbance.expressions:
        if aid not in ids:
            raise SpecError(f"disturbance expression for unknown agent {aid!r}")
    n_w = sum(a.n for a in p.agents)
    if p.disturbance.kind == "table" and len(p.disturbance.values[0]) != n_w:
        raise SpecError(f"disturbance table: knots have {len(p.disturbance.values[0])} entries, the agents' states "
                        f"have {n_w} components in all")


def check_literal_dimensions(lit, ids: Mapping[str, Agent], owner: str) -> None:

    where = f"task of agent {owner}: predicate {lit.text!r}"
    form_of(lit).check_dimensions({a: ids[a].n for a in form_of(lit).agents}, where)
