"""Reading the other sections of a spec: the communication graph, the disturbance, the simulation settings and the
design options."""
from __future__ import annotations

from typing import Mapping

import casadi as ca
from yaml.nodes import Node, ScalarNode

from stlgen.errors import SpecError
from stlgen.limits import check_run_settings
from stlgen.names import symbol_fragment
from stlgen.problem.agent import Agent
from stlgen.problem.disturbance import DISTURBANCE_KIND_TABLE, DISTURBANCE_KINDS, Disturbance
from stlgen.problem.settings import INTEGRATORS, SimulationSettings
from stlgen.spec.agents import ESTIMATE_KEYS, EXPLICIT_ESTIMATE_KEYS
from stlgen.spec.yaml_nodes import _line, _Values

DISTURBANCE_KEYS = ("kind", "bound", "seed", "hold", "frequency", "expressions", "values")


SIMULATION_KEYS = ("t_end", "dt", "save_every", "method")


class _GraphReader(_Values):
    """``communication`` (the graph G_C, Assumption 2) and ``initial_estimates`` (Assumption 9)."""

    def communication(self, node: Node, agents: Mapping[str, Agent]) -> tuple[tuple[str, str], ...]:
        if isinstance(node, ScalarNode) and self.scalar(node, "communication") is None:
            return ()
        edges: list[tuple[str, str]] = []
        seen: dict[frozenset, Node] = {}
        for k, edge_node in enumerate(self.sequence(node, "communication")):
            ends = self.sequence(edge_node, f"communication[{k}]")
            if len(ends) != 2:
                raise self.error(edge_node, f"communication[{k}]: an edge is a pair [i, j], got {len(ends)} entries")
            u = self.agent_id(ends[0], f"communication[{k}]")
            v = self.agent_id(ends[1], f"communication[{k}]")
            for end, end_node in ((u, ends[0]), (v, ends[1])):
                if end not in agents:
                    raise self.error(
                        end_node,
                        f"communication edge ({u}, {v}) names agent {end!r}, which does not exist"
                        f" (agents: {', '.join(agents)})",
                    )
            if u == v:
                raise self.error(edge_node, f"communication edge ({u}, {v}) is a self-edge")
            key = frozenset((u, v))
            if key in seen:
                raise self.error(
                    edge_node, f"communication edge ({u}, {v}) is listed twice (first on line {_line(seen[key])})"
                )
            seen[key] = edge_node
            edges.append((u, v))
        return tuple(edges)

    def initial_estimates(self, node: Node | None, agents: Mapping[str, Agent]):
        entries = self.mapping(node, "initial_estimates", ESTIMATE_KEYS)
        default = "own"
        if "default" in entries:
            default = self.string(entries["default"][1], "initial_estimates: default", ("own", "zero"))
        estimates: dict[tuple[str, str], tuple[float, ...]] = {}
        if "explicit" in entries:
            for k, item in enumerate(self.sequence(entries["explicit"][1], "initial_estimates: explicit")):
                what = f"initial_estimates: explicit[{k}]"
                e = self.mapping(item, what, EXPLICIT_ESTIMATE_KEYS, required=EXPLICIT_ESTIMATE_KEYS)
                i = self.known_agent(e["estimator"][1], f"{what}: estimator", agents)
                r = self.known_agent(e["estimated"][1], f"{what}: estimated", agents)
                if i == r:
                    raise self.error(item, f"{what}: agent {i} does not estimate its own state")
                if (i, r) in estimates:
                    raise self.error(item, f"{what}: the estimate of agent {r} by agent {i} is given twice")
                value_node = e["value"][1]
                value = self.vector(value_node, f"{what}: value")
                if len(value) != agents[r].n:
                    raise self.error(
                        value_node,
                        f"{what}: the estimate of agent {r} by agent {i} has {len(value)} components,"
                        f" the state of agent {r} has {agents[r].n}",
                    )
                estimates[(i, r)] = value
        return estimates, default


class _DisturbanceReader(_Values):
    """``disturbance``: the w_i(t) of eq. (agent's dynamic) by kind."""

    def disturbance(self, node: Node | None, agents: Mapping[str, Agent]) -> Disturbance:
        if node is None:
            return Disturbance()
        entries = self.mapping(node, "disturbance", DISTURBANCE_KEYS)
        kind = "none"
        if "kind" in entries:
            kind = self.string(entries["kind"][1], "disturbance: kind", DISTURBANCE_KINDS)
        row = DISTURBANCE_KIND_TABLE[kind]
        relevant = row.keys
        for key, (key_node, _v) in entries.items():
            if key != "kind" and key not in relevant:
                keys = ", ".join(relevant) if relevant else "none"
                raise self.error(
                    key_node, f"disturbance: key {key!r} does not apply to kind {kind!r} (its keys: {keys})"
                )
        for key in row.required:
            if key not in entries:
                raise self.error(node, f"disturbance: kind {kind!r} needs the key {key!r}")
        args: dict = {"kind": kind}
        if "bound" in entries:
            args["bound"] = self.number(entries["bound"][1], "disturbance: bound", check=(lambda v: v >= 0, ">= 0"))
        if "seed" in entries:
            args["seed"] = self.number(
                entries["seed"][1], "disturbance: seed", integer=True, check=(lambda v: 0 <= v < 2**63, "in [0, 2^63)")
            )
        if "hold" in entries:
            args["hold"] = self.number(
                entries["hold"][1], "disturbance: hold", null=True, check=(lambda v: v > 0, "> 0")
            )
        if "frequency" in entries:
            args["frequency"] = self.number(entries["frequency"][1], "disturbance: frequency")
        if "expressions" in entries:
            args["expressions"] = self.disturbance_expressions(entries["expressions"][1], agents)
        if "values" in entries:
            args["values"] = self.disturbance_table(entries["values"][1], agents)
        try:
            return Disturbance(**args)
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None

    def disturbance_expressions(self, node: Node, agents: Mapping[str, Agent]) -> dict[str, ca.Function]:
        out = {}
        t = ca.SX.sym("t")
        for aid, (key_node, value_node) in self.mapping(node, "disturbance: expressions").items():
            what = f"disturbance: expressions of agent {aid}"
            if aid not in agents:
                raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
            items = self.sequence(value_node, what)
            n = agents[aid].n
            if len(items) != n:
                raise self.error(value_node, f"{what}: {len(items)} entries, the state of agent {aid} has {n}")
            w = [self.expression(item, f"{what}[{k}]", {"t": t}) for k, item in enumerate(items)]
            out[aid] = ca.Function(f"w_{symbol_fragment(aid)}", [t], [ca.vertcat(*w)], ["t"], ["w"])
        return out

    def disturbance_table(self, node: Node, agents: Mapping[str, Agent]) -> tuple[tuple[float, ...], ...]:
        """``values: {agent: [[w at knot 0], [w at knot 1], ...]}`` -> knots over all agents in agent order
        (an agent not listed gets zeros; every agent listed has the same number of knots)."""
        per_agent: dict[str, list] = {}
        for aid, (key_node, value_node) in self.mapping(node, "disturbance: values").items():
            what = f"disturbance: values of agent {aid}"
            if aid not in agents:
                raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
            rows = []
            for h, row_node in enumerate(self.sequence(value_node, what)):
                row = [self.number(v, f"{what}, knot {h}") for v in self.sequence(row_node, f"{what}, knot {h}")]
                if len(row) != agents[aid].n:
                    raise self.error(row_node, f"{what}, knot {h}: {len(row)} entries, the state of agent {aid} "
                                               f"has {agents[aid].n}")
                rows.append(row)
            per_agent[aid] = rows
        counts = {len(rows) for rows in per_agent.values()}
        if len(counts) != 1:
            raise self.error(node, "disturbance: values: every agent needs the same number of knots (got "
                                   + ", ".join(f"{a}: {len(r)}" for a, r in per_agent.items()) + ")")
        (n_knots,) = counts
        return tuple(tuple(v for aid, a in agents.items()
                           for v in (per_agent[aid][h] if aid in per_agent else [0.0] * a.n))
                     for h in range(n_knots))


class _SimulationReader(_Values):
    """``simulation``: horizon, step size, saving and integrator."""

    def simulation(self, node: Node | None) -> SimulationSettings:
        if node is None:
            return SimulationSettings()
        entries = self.mapping(node, "simulation", SIMULATION_KEYS)
        args: dict = {}
        if "t_end" in entries:
            args["t_end"] = self.number(entries["t_end"][1], "simulation: t_end", check=(lambda v: v > 0, "> 0"))
        if "dt" in entries:
            args["dt"] = self.number(entries["dt"][1], "simulation: dt", check=(lambda v: v > 0, "> 0"))
        if "save_every" in entries:
            args["save_every"] = self.number(
                entries["save_every"][1], "simulation: save_every", integer=True, check=(lambda v: v >= 1, ">= 1")
            )
        if "method" in entries:
            args["method"] = self.string(entries["method"][1], "simulation: method", tuple(INTEGRATORS))
        try:
            settings = SimulationSettings(**args)
            check_run_settings(settings.dt, settings.t_end, settings.save_every, settings.method, 0,
                               names={k: f"simulation: {k}" for k in SIMULATION_KEYS})
            return settings
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None
