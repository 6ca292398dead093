"""Reading the design section of a spec: the smoothness, the observer options and the per-task funnel overrides (the
option classes of stlgen.problem.problem check the values)."""
from __future__ import annotations

import dataclasses
from typing import Mapping

import casadi as ca
from yaml.nodes import Node, ScalarNode

from stlgen.errors import SpecError
from stlgen.problem.agent import Agent
from stlgen.problem.options import ConjunctFunnel, DesignOptions, ObserverOptions, TaskDesign
from stlgen.problem.problem import Task
from stlgen.spec.yaml_nodes import _Values

DESIGN_KEYS = (
    "smoothness", "observer", "observers", "rho_max_fraction", "margin_fraction", "initial_slack", "tasks",
    "observer_scope", "psi_bound",
)


OBSERVER_KEYS = ("decay", "floor", "margin", "gain", "rho0", "funnel")


TASK_DESIGN_KEYS = ("rho_max", "t_star", "margin", "conjuncts")


CONJUNCT_KEYS = ("gamma0", "gamma_inf", "decay")


_POSITIVE = (lambda v: v > 0, "> 0")
_FRACTION = (lambda v: 0 < v < 1, "in (0, 1)")

#: the reader of each number or word of the design section, in reading order; the observer, the per-agent
#: observers and the per-task designs follow (:meth:`_DesignReader.design`)
DESIGN_VALUE_READERS = {
    "smoothness": lambda reader, node: reader.number(node, "design: smoothness", check=_POSITIVE),
    "rho_max_fraction": lambda reader, node: reader.number(node, "design: rho_max_fraction", check=_FRACTION),
    "margin_fraction": lambda reader, node: reader.number(node, "design: margin_fraction", check=_FRACTION),
    "initial_slack": lambda reader, node: reader.number(node, "design: initial_slack", check=_POSITIVE),
    "observer_scope": lambda reader, node: reader.observer_scope(node),
    "psi_bound": lambda reader, node: reader.string(node, "design: psi_bound", ("auto", "none")),
}


class _DesignReader(_Values):
    """``design``: observer funnels (Section 3) and task funnels (Section 4) chosen by hand."""

    def design(self, node: Node | None, agents: Mapping[str, Agent], tasks: Mapping) -> DesignOptions:
        """The design section: its numbers and words (:data:`DESIGN_VALUE_READERS`), then the observer, the
        per-agent observers (based on it) and the per-task designs."""
        if node is None:
            return DesignOptions()
        entries = self.mapping(node, "design", DESIGN_KEYS)
        args: dict = {}
        for key, read in DESIGN_VALUE_READERS.items():
            if key in entries:
                args[key] = read(self, entries[key][1])
        observer = ObserverOptions()
        if "observer" in entries:
            observer = self.observer(entries["observer"][1], "design: observer", observer)
        args["observer"] = observer
        if "observers" in entries:
            args["observers"] = self.observers(entries["observers"][1], agents, observer)
        if "tasks" in entries:
            args["tasks"] = self.task_designs(entries["tasks"][1], agents, tasks)
        try:
            return DesignOptions(**args)
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None

    def observer_scope(self, node: Node) -> str:
        scope = getattr(node, "value", None)
        if scope not in ("task", "all"):
            raise self.error(node, f"design: observer_scope must be 'task' or 'all', not {scope!r}")
        return scope

    def observers(self, node: Node, agents: Mapping[str, Agent], base: ObserverOptions) -> dict:
        """``design: observers``: per agent, observer options on top of ``design: observer``."""
        observers = {}
        for aid, (key_node, value_node) in self.mapping(node, "design: observers").items():
            what = f"design: observers: {aid}"
            if aid not in agents:
                raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
            observers[aid] = self.observer(value_node, what, base)
        return observers

    def task_designs(self, node: Node, agents: Mapping[str, Agent], tasks: Mapping) -> dict:
        """``design: tasks``: per tasked agent, its funnel overrides (:meth:`task_design`)."""
        designs = {}
        for aid, (key_node, value_node) in self.mapping(node, "design: tasks").items():
            what = f"design: tasks: {aid}"
            if aid not in agents:
                raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
            if aid not in tasks:
                raise self.error(key_node, f"{what}: agent {aid} has no task")
            designs[aid] = self.task_design(value_node, what, tasks[aid][0])
        return designs

    def observer(self, node: Node, what: str, base: ObserverOptions) -> ObserverOptions:
        entries = self.mapping(node, what, OBSERVER_KEYS)
        args: dict = {}
        if "decay" in entries:
            args["decay"] = self.number(entries["decay"][1], f"{what}: decay", check=(lambda v: v >= 0, ">= 0"))
        for key in ("floor", "margin"):
            if key in entries:
                args[key] = self.number(entries[key][1], f"{what}: {key}", check=(lambda v: v > 0, "> 0"))
        if "gain" in entries:
            args["gain"] = self.string(entries["gain"][1], f"{what}: gain", ("printed", "derivative"))
        if "rho0" in entries:
            args["rho0"] = self.number(entries["rho0"][1], f"{what}: rho0", null=True, check=(lambda v: v > 0, "> 0"))
        if "funnel" in entries:
            t = ca.SX.sym("t")
            rho = self.expression(entries["funnel"][1], f"{what}: funnel", {"t": t})
            args["funnel"] = ca.Function("observer_funnel", [t], [rho], ["t"], ["rho"])
        try:
            return dataclasses.replace(base, **args)
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None

    def task_design(self, node: Node, what: str, task: Task) -> TaskDesign:
        entries = self.mapping(node, what, TASK_DESIGN_KEYS)
        positive = (lambda v: v > 0, "> 0")
        args: dict = {}
        if "rho_max" in entries:
            args["rho_max"] = self.number(entries["rho_max"][1], f"{what}: rho_max", null=True, check=positive)
        if "t_star" in entries:
            args["t_star"] = self.number(
                entries["t_star"][1], f"{what}: t_star", null=True, check=(lambda v: v >= 0, ">= 0")
            )
        if "margin" in entries:
            args["margin"] = self.number(entries["margin"][1], f"{what}: margin", null=True, check=positive)
        if "conjuncts" in entries:
            conj_node = entries["conjuncts"][1]
            items = self.sequence(conj_node, f"{what}: conjuncts")
            p = len(task.formula.body.literals)
            if len(items) != p:
                raise self.error(
                    conj_node,
                    f"{what}: {len(items)} conjunct entries, the task of agent {task.agent} has {p} conjunct"
                    f"{'s' if p != 1 else ''}",
                )
            funnels = []
            for k, item in enumerate(items):
                cw = f"{what}: conjuncts[{k}]"
                if isinstance(item, ScalarNode) and self.scalar(item, cw) is None:
                    funnels.append(ConjunctFunnel())
                    continue
                e = self.mapping(item, cw, CONJUNCT_KEYS)
                c: dict = {}
                for key in ("gamma0", "gamma_inf"):
                    if key in e:
                        c[key] = self.number(e[key][1], f"{cw}: {key}", null=True, check=positive)
                if "decay" in e:
                    c["decay"] = self.number(e["decay"][1], f"{cw}: decay", null=True, check=(lambda v: v >= 0, ">= 0"))
                funnels.append(ConjunctFunnel(**c))
            args["conjuncts"] = tuple(funnels)
        return TaskDesign(**args)
