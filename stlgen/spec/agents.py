"""Reading the models (state names, f, g, the controller) and the agents (model, initial state, task, initial
estimates) of a spec."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np
from yaml.nodes import Node, ScalarNode

from stlgen.errors import LimitError, NumericOverflowError, SpecError
from stlgen.limits import MAX_AGENTS
from stlgen.problem.agent import CONTROLLERS, Agent, make_agent
from stlgen.problem.problem import Task
from stlgen.spec.expressions import CONSTANTS, SCALAR_FUNCTIONS, VECTOR_FUNCTIONS
from stlgen.spec.formulas import parse_formula
from stlgen.spec.yaml_nodes import _IDENTIFIER, Entries, _line, _Values

MODEL_KEYS = ("state", "input", "f", "g")


AGENT_KEYS = ("id", "model", "state", "input", "f", "g", "initial_state", "task", "lipschitz", "controller")


#: optional keys of a model (besides MODEL_KEYS): the input law its agents use unless they say otherwise
MODEL_OPTIONAL_KEYS = ("controller",)


ESTIMATE_KEYS = ("default", "explicit")


EXPLICIT_ESTIMATE_KEYS = ("estimator", "estimated", "value")


_RESERVED_STATE_NAMES = set(CONSTANTS) | set(SCALAR_FUNCTIONS) | set(VECTOR_FUNCTIONS)


@dataclass(frozen=True)
class _Dynamics:
    """A dynamics template: x' = f(x) + g(x) u over the named state components."""

    name: str
    state_names: tuple[str, ...]
    x: ca.SX
    f: tuple[ca.SX, ...]
    g: tuple[tuple[ca.SX, ...], ...]
    controller: str = "gradient"

    @property
    def n(self) -> int:
        return len(self.state_names)


class _DynamicsReader(_Values):
    """``models`` and inline dynamics: x_i' = f_i(x_i) + g_i(x_i) u_i (eq. (agent's dynamic))."""

    def models(self, node: Node) -> dict[str, _Dynamics]:
        out = {}
        for model_name, (_key_node, value_node) in self.mapping(node, "models").items():
            what = f"model {model_name!r}"
            entries = self.mapping(value_node, what, MODEL_KEYS + MODEL_OPTIONAL_KEYS, required=MODEL_KEYS)
            out[model_name] = self.dynamics(entries, what, model_name)
            if "controller" in entries:
                out[model_name] = dataclasses.replace(out[model_name], controller=self.controller(entries, what))
        return out

    def dynamics(self, entries: Entries, what: str, model_name: str) -> _Dynamics:
        state_node = entries["state"][1]
        names = []
        for k, item in enumerate(self.sequence(state_node, f"{what}: state")):
            name = self.string(item, f"{what}: state[{k}]")
            if not _IDENTIFIER.fullmatch(name):
                raise self.error(item, f"{what}: state component name {name!r} is not an identifier")
            if name in _RESERVED_STATE_NAMES:
                raise self.error(item, f"{what}: state component name {name!r} is reserved (a constant or function)")
            if name in names:
                raise self.error(item, f"{what}: state component {name!r} is listed twice")
            names.append(name)
        if not names:
            raise self.error(state_node, f"{what}: the state has no components")
        n = len(names)
        m = self.number(entries["input"][1], f"{what}: input", integer=True, check=(lambda v: v >= 1, ">= 1"))
        x = ca.SX.sym("x", n)
        symbols = {name: x[k] for k, name in enumerate(names)}
        f_node = entries["f"][1]
        f_items = self.sequence(f_node, f"{what}: f")
        if len(f_items) != n:
            raise self.error(
                f_node, f"{what}: f has {len(f_items)} entries, the state ({', '.join(names)}) has {n} components"
            )
        f = tuple(self.expression(item, f"{what}: f[{k}]", symbols) for k, item in enumerate(f_items))
        g_node = entries["g"][1]
        g_rows = self.sequence(g_node, f"{what}: g")
        if len(g_rows) != n:
            raise self.error(
                g_node, f"{what}: g has {len(g_rows)} rows, the state ({', '.join(names)}) has {n} components"
            )
        g = []
        for r, row_node in enumerate(g_rows):
            row = self.sequence(row_node, f"{what}: g[{r}]")
            if len(row) != m:
                raise self.error(row_node, f"{what}: g[{r}] has {len(row)} entries, the input has {m}")
            g.append(tuple(self.expression(item, f"{what}: g[{r}][{c}]", symbols) for c, item in enumerate(row)))
        return _Dynamics(model_name, tuple(names), x, f, tuple(g))

    def controller(self, entries: Entries, what: str) -> str:
        """``controller: gradient`` (eq. (agent's input)) or ``remark`` (the remark after the proof of Theorem 1)."""
        return self.string(entries["controller"][1], f"{what}: controller", CONTROLLERS)


class _AgentReader(_DynamicsReader):
    """``agents``: each agent's dynamics, initial state and STL task (Section 2.1)."""

    def check_overflow(self, dyn: _Dynamics, point, what: str, node: Node) -> None:
        """f, g and their derivatives at ``point`` (the initial state): +-inf is a :class:`NumericOverflowError`
        naming the entry (NaN is left to the run, which stops at once naming the agent)."""
        # keyed by id() and holding the model itself: an inline model is dropped after its agent, and without the
        # reference its id() came back for the next agent's model (another dimension: a CasADi shape error)
        cached = self._overflow_fns.get(id(dyn))
        if cached is None or cached[0] is not dyn:
            entries = [(f"f[{k}]", e) for k, e in enumerate(dyn.f)]
            entries += [(f"g[{r}][{c}]", e) for r, row in enumerate(dyn.g) for c, e in enumerate(row)]
            exprs = ca.vertcat(*[e for _n, e in entries])
            cached = self._overflow_fns[id(dyn)] = (
                dyn, [n for n, _e in entries],
                ca.Function("overflow_check", [dyn.x], [exprs, ca.jacobian(exprs, dyn.x)]))
        _dyn, labels, f = cached
        value, jac = (np.array(v, dtype=float) for v in f(np.array(point, dtype=float)))
        for k, label in enumerate(labels):
            bad = "value" if np.isinf(value[k, 0]) else "derivative" if np.any(np.isinf(jac[k, :])) else None
            if bad:
                source = f"model {dyn.name!r}" if dyn.name else what
                raise NumericOverflowError(
                    f"{what}: {source}: {label} overflows: its {bad} is infinite at the initial state "
                    f"{list(point)} (double precision ends at 1.8e308)", file=self.file, line=_line(node))

    # -- agents and tasks ----------------------------------------------------------------------------------
    def agents(self, node: Node, models: Mapping[str, _Dynamics]) -> tuple[dict[str, Agent], dict]:
        items = self.sequence(node, "agents")
        if not items:
            raise self.error(node, "agents: the list is empty")
        if len(items) > MAX_AGENTS:
            raise LimitError(f"agents: {len(items)} agents, more than the limit of {MAX_AGENTS}", line=_line(node))
        agents: dict[str, Agent] = {}
        id_lines: dict[str, int | None] = {}
        task_nodes: dict = {}
        built_models: dict[int, Agent] = {}
        for index, item in enumerate(items):
            entries = self.mapping(item, f"agents[{index}]", AGENT_KEYS, required=("id",))
            id_node = entries["id"][1]
            aid = self.agent_id(id_node, f"agents[{index}]: id")
            if aid in agents:
                raise self.error(id_node, f"duplicate agent id {aid!r} (first on line {id_lines[aid]})")
            what = f"agent {aid}"
            if "initial_state" not in entries:
                raise self.error(item, f"{what}: missing key 'initial_state'")
            dyn = self.agent_dynamics(entries, item, what, models)
            x0_node = entries["initial_state"][1]
            x0 = self.vector(x0_node, f"{what}: initial_state")
            if len(x0) != dyn.n:
                source = f"model {dyn.name!r}" if dyn.name else "its state"
                raise self.error(
                    x0_node,
                    f"{what}: initial_state has {len(x0)} components, {source} ({', '.join(dyn.state_names)})"
                    f" has {dyn.n}",
                )
            controller = self.controller(entries, what) if "controller" in entries else dyn.controller
            self.check_overflow(dyn, x0, f"{what}", item)
            try:
                shared = built_models.get(id(dyn))
                if shared is None:
                    agents[aid] = make_agent(aid, list(dyn.f), [list(r) for r in dyn.g], dyn.x, x0,
                                             dyn.state_names, model=dyn.name, controller=controller)
                    if dyn.name:
                        built_models[id(dyn)] = agents[aid]
                else:  # agents of one named model share its CasADi functions (and so one structure key)
                    agents[aid] = dataclasses.replace(shared, id=aid, initial_state=tuple(float(v) for v in x0),
                                                      controller=controller)
            except SpecError as err:
                raise self.relocate(err, item) from None
            id_lines[aid] = _line(id_node)
            lipschitz = None
            if "lipschitz" in entries:
                lipschitz = self.number(
                    entries["lipschitz"][1], f"{what}: lipschitz", null=True, check=(lambda v: v > 0, "> 0")
                )
            if "task" in entries:
                task_node = entries["task"][1]
                # `task:` left empty (null) means the agent has no task
                if not (isinstance(task_node, ScalarNode) and self.scalar(task_node, f"{what}: task") is None):
                    task_nodes[aid] = (task_node, lipschitz)
        return agents, task_nodes

    def agent_dynamics(self, entries: Entries, item: Node, what: str, models: Mapping[str, _Dynamics]) -> _Dynamics:
        """The agent's named model, or its dynamics given inline (state/input/f/g), never both."""
        inline = [k for k in MODEL_KEYS if k in entries]
        if "model" in entries:
            if inline:
                raise self.error(entries[inline[0]][0], f"{what}: give either model or state/input/f/g, not both")
            model_node = entries["model"][1]
            model_name = self.scalar(model_node, f"{what}: model")
            model_name = "" if model_name is None else str(model_name)
            if model_name not in models:
                known = ", ".join(models) or "none defined"
                raise self.error(model_node, f"{what}: unknown model {model_name!r} (models: {known})")
            return models[model_name]
        missing = [k for k in MODEL_KEYS if k not in entries]
        if missing:
            raise self.error(item, f"{what}: give a model, or the dynamics inline (missing {', '.join(missing)})")
        return self.dynamics(entries, what, "")

    def tasks(self, task_nodes: Mapping, agents: Mapping[str, Agent]) -> dict[str, tuple[Task, Node]]:
        out = {}
        for aid, (node, lipschitz) in task_nodes.items():
            text = self.string(node, f"agent {aid}: task")
            try:
                formula = parse_formula(text, agents, aid, lipschitz)
            except SpecError as err:
                raise self.relocate(err, node) from None
            if not formula.body.trivial and aid not in formula.body.agents:
                raise self.error(
                    node,
                    f"task of agent {aid}: no predicate uses x[{aid}]; a task must depend on its own agent's state"
                    " (Assumption 7 (i))",
                )
            out[aid] = (Task(agent=aid, formula=formula, text=text.strip()), node)
        return out
