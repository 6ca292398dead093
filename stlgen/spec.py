"""Reading a YAML spec file into a :class:`~stlgen.model.Problem` (the format is documented in docs/spec-format.md).

The YAML is *composed* (PyYAML's composer, safe tags only), not loaded, so that every node keeps its start mark:
each :class:`~stlgen.errors.SpecError` raised here carries the file and the 1-based line of the offending node.
Nothing else escapes for any input: YAML syntax errors, wrong types, missing or unknown keys, bad numbers,
unparsable expressions and formulas all become a ``SpecError``.

Dynamics strings are parsed by :func:`stlgen.parser.parse_expression`, tasks by :func:`stlgen.parser.parse_formula`.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
from dataclasses import dataclass
from typing import Callable, Mapping

import casadi as ca
import numpy as np
import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .errors import LimitError, NumericOverflowError, SpecError
from .limits import MAX_SPEC_BYTES, check_run_settings
from .model import (
    DISTURBANCE_KINDS,
    INTEGRATORS,
    Agent,
    ConjunctFunnel,
    DesignOptions,
    Disturbance,
    ObserverOptions,
    Problem,
    SimulationSettings,
    Task,
    TaskDesign,
    make_agent,
)
from .parser import CONSTANTS, SCALAR_FUNCTIONS, VECTOR_FUNCTIONS, parse_expression, parse_formula

__all__ = ["load_spec", "load_spec_text", "TOP_KEYS"]

#: libyaml's composer where PyYAML was built with it (same nodes and marks, an order of magnitude faster)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

TOP_KEYS = ("name", "models", "agents", "communication", "initial_estimates", "disturbance", "simulation", "design")
MODEL_KEYS = ("state", "input", "f", "g")
AGENT_KEYS = ("id", "model", "state", "input", "f", "g", "initial_state", "task", "lipschitz", "controller")
#: optional keys of a model (besides MODEL_KEYS): the input law its agents use unless they say otherwise
MODEL_OPTIONAL_KEYS = ("controller",)
ESTIMATE_KEYS = ("default", "explicit")
EXPLICIT_ESTIMATE_KEYS = ("estimator", "estimated", "value")
DISTURBANCE_KEYS = ("kind", "bound", "seed", "hold", "frequency", "expressions", "values")
#: the disturbance keys that mean something for each kind (besides ``kind``)
DISTURBANCE_KEYS_BY_KIND = {
    "none": (),
    "uniform": ("bound", "seed", "hold"),
    "sinusoidal": ("bound", "frequency"),
    "expression": ("bound", "expressions"),
    "uniform_interpolated": ("bound", "seed", "hold"),
    "table": ("bound", "hold", "values"),
}
SIMULATION_KEYS = ("t_end", "dt", "save_every", "method")
DESIGN_KEYS = (
    "smoothness", "observer", "observers", "rho_max_fraction", "margin_fraction", "initial_slack", "tasks",
    "observer_scope",
)
OBSERVER_KEYS = ("decay", "floor", "margin", "gain", "rho0", "funnel")
TASK_DESIGN_KEYS = ("rho_max", "t_star", "margin", "conjuncts")
CONJUNCT_KEYS = ("gamma0", "gamma_inf", "decay")

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NUMBER_TEXT = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?")
_RESERVED_STATE_NAMES = set(CONSTANTS) | set(SCALAR_FUNCTIONS) | set(VECTOR_FUNCTIONS)


def load_spec(path: "str | os.PathLike[str]") -> Problem:
    """Read the YAML spec at ``path``. Raises :class:`SpecError` (with file and line) for any problem."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as fh:
            data = fh.read(MAX_SPEC_BYTES + 1)  # never more: /dev/zero is not read to the end
        if len(data) > MAX_SPEC_BYTES:
            raise LimitError(f"the spec is larger than the limit of {MAX_SPEC_BYTES // 2**20} MiB", file=name)
        text = data.decode("utf-8")
    except OSError as err:
        raise SpecError(f"cannot read the spec: {err.strerror or err}", file=name) from None
    except UnicodeDecodeError as err:
        raise SpecError(f"the spec is not UTF-8 text ({err.reason} at byte {err.start})", file=name) from None
    return load_spec_text(text, filename=name)


def load_spec_text(text: str, filename: str = "<string>") -> Problem:
    """Read a YAML spec from ``text``; ``filename`` is used in error messages and as :attr:`Problem.source`."""
    if not isinstance(text, str):
        raise SpecError(f"the spec must be text, got {type(text).__name__}", file=filename)
    if len(text) > MAX_SPEC_BYTES:
        raise LimitError(f"the spec is larger than the limit of {MAX_SPEC_BYTES // 2**20} MiB", file=filename)
    try:
        return _Reader(filename, text).problem()
    except SpecError as err:
        raise err.located(filename, None) from None
    except RecursionError:
        raise SpecError("the spec is nested too deeply", file=filename) from None


# ----------------------------------------------------------------------------------------------------------
# Node access with line numbers
# ----------------------------------------------------------------------------------------------------------
def _line(node: Node | None) -> int | None:
    if node is None or node.start_mark is None:
        return None
    return node.start_mark.line + 1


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


Entries = dict  # key -> (key node, value node), in file order


class _Nodes:
    """YAML nodes with their lines: errors located at a node, mappings with checked keys, lists, scalars."""

    def __init__(self, filename: str):
        self.file = filename
        self.constructor = SafeConstructor()
        self._overflow_fns: dict = {}

    def error(self, node: Node | None, message: str) -> SpecError:
        return SpecError(message, file=self.file, line=_line(node))

    def relocate(self, err: SpecError, node: Node | None) -> SpecError:
        return err.located(self.file, _line(node))

    @staticmethod
    def kind(node: Node) -> str:
        if isinstance(node, MappingNode):
            return "a mapping"
        if isinstance(node, SequenceNode):
            return "a list"
        return repr(_short(node.value)) if isinstance(node, ScalarNode) else "a node"

    def scalar(self, node: Node, what: str):
        if not isinstance(node, ScalarNode):
            raise self.error(node, f"{what}: expected a single value, got {self.kind(node)}")
        try:
            return self.constructor.construct_object(node, deep=True)
        except Exception as err:  # PyYAML raises ValueError/AttributeError/ConstructorError for odd tagged scalars
            detail = _short(str(err), 80)
            raise self.error(node, f"{what}: cannot read the value {_short(node.value)!r} ({detail})") from None

    def mapping(
        self, node: Node | None, what: str, allowed: tuple[str, ...] | None = None, required: tuple[str, ...] = ()
    ) -> Entries:
        """The entries of a mapping node; ``allowed=None`` accepts any scalar key (agent ids, model names)."""
        if node is None:
            return {}
        out: Entries = {}
        if isinstance(node, ScalarNode) and node.tag == "tag:yaml.org,2002:null":
            pairs = []  # `key:` left empty reads as an empty mapping
        elif isinstance(node, MappingNode):
            pairs = node.value
        else:
            raise self.error(node, f"{what}: expected a mapping (key: value), got {self.kind(node)}")
        for key_node, value_node in pairs:
            if isinstance(key_node, ScalarNode) and key_node.tag == "tag:yaml.org,2002:merge":
                raise self.error(key_node, f"{what}: merge keys (<<) are not supported")
            key = self.scalar(key_node, f"{what}: key")
            if key is None or isinstance(key, bool) or not isinstance(key, (str, int)):
                raise self.error(key_node, f"{what}: key {key_node.value!r} is not a name or an integer")
            key = str(key)
            if key in out:
                raise self.error(key_node, f"{what}: key {key!r} appears twice (first on line {_line(out[key][0])})")
            if allowed is not None and key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise self.error(key_node, f"{what}: unknown key {key!r}{hint} (allowed keys: {', '.join(allowed)})")
            out[key] = (key_node, value_node)
        for key in required:
            if key not in out:
                raise self.error(node, f"{what}: missing key {key!r}")
        return out

    def sequence(self, node: Node, what: str) -> list[Node]:
        if not isinstance(node, SequenceNode):
            raise self.error(node, f"{what}: expected a list, got {self.kind(node)}")
        return list(node.value)

    def locate_by_key(self, err: SpecError, entries: Entries, fallback: Node | None) -> SpecError:
        """Give a dataclass validation error the line of the key its message names (else of ``fallback``)."""
        best = None
        for key, (key_node, _value) in entries.items():
            m = re.search(rf"(?<![A-Za-z0-9_]){re.escape(key)}(?![A-Za-z0-9_])", err.bare_message)
            if m and (best is None or m.start() < best[0]):
                best = (m.start(), key_node)
        return self.relocate(err, best[1] if best else fallback)


class _Values(_Nodes):
    """Typed values of single nodes: numbers with range checks, vectors, texts, agent ids, expressions."""

    def number(
        self,
        node: Node,
        what: str,
        *,
        integer: bool = False,
        null: bool = False,
        check: tuple[Callable[[float], bool], str] | None = None,
    ):
        value = self.scalar(node, what)
        if value is None:
            if null:
                return None
            raise self.error(node, f"{what}: expected a number, got nothing")
        if isinstance(value, str) and _NUMBER_TEXT.fullmatch(value.strip()):
            # YAML 1.1 reads 1e-4 (no dot) as text; accept it
            text = value.strip()
            try:
                value = int(text) if re.fullmatch(r"[-+]?\d+", text) else float(text)
            except ValueError:  # more digits than int() converts
                raise self.error(node, f"{what}: {_short(text)} is too large") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(node, f"{what}: expected a number, got {_short(str(node.value))!r}")
        try:
            as_float = float(value)
        except OverflowError:
            raise self.error(node, f"{what}: {_short(str(node.value))} is too large") from None
        if not math.isfinite(as_float):
            raise self.error(node, f"{what}: expected a finite number, got {_short(str(node.value))!r}")
        if integer:
            if as_float != int(as_float):
                raise self.error(node, f"{what}: expected an integer, got {_short(str(node.value))!r}")
            result: int | float = int(value)
        else:
            result = as_float
        if check is not None and not check[0](result):
            raise self.error(node, f"{what} must be {check[1]}, got {result:g}")
        return result

    def vector(self, node: Node, what: str) -> tuple[float, ...]:
        return tuple(self.number(item, f"{what}[{k}]") for k, item in enumerate(self.sequence(node, what)))

    def string(self, node: Node, what: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.scalar(node, what)
        if not isinstance(value, str):
            raise self.error(node, f"{what}: expected a text, got {_short(str(node.value))!r}")
        if choices is not None and value not in choices:
            raise self.error(node, f"{what}: {value!r} is not one of {', '.join(choices)}")
        return value

    def agent_id(self, node: Node, what: str) -> str:
        value = self.scalar(node, what)
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise self.error(node, f"{what}: an agent id is an integer or a name, got {_short(str(node.value))!r}")
        value = str(value)
        if not value.strip():
            raise self.error(node, f"{what}: empty agent id")
        return value

    def known_agent(self, node: Node, what: str, agents: Mapping[str, Agent]) -> str:
        aid = self.agent_id(node, what)
        if aid not in agents:
            raise self.error(node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
        return aid

    def expression(self, node: Node, what: str, symbols: Mapping[str, ca.SX]) -> ca.SX:
        value = self.scalar(node, what)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:
                raise self.error(node, f"{what}: {node.value} is too large") from None
            if not math.isfinite(number):
                raise self.error(node, f"{what}: expected a finite number, got {_short(str(node.value))!r}")
            return ca.SX(number)
        if not isinstance(value, str):
            raise self.error(
                node, f"{what}: expected an expression (text) or a number, got {_short(str(node.value))!r}"
            )
        try:
            return parse_expression(value, symbols, what=what)
        except SpecError as err:
            raise self.relocate(err, node) from None


class _Reader(_Values):
    """The whole document: composes the YAML and reads each top-level section with its reader."""

    def __init__(self, filename: str, text: str):
        super().__init__(filename)
        self.text = text

    def compose(self) -> Node:
        try:
            root = yaml.compose(self.text, Loader=_LOADER)
        except yaml.MarkedYAMLError as err:
            mark = err.problem_mark or err.context_mark
            problem = err.problem or "syntax error"
            context = f" ({err.context})" if err.context else ""
            raise SpecError(
                f"invalid YAML: {problem}{context}", file=self.file, line=mark.line + 1 if mark else None
            ) from None
        except yaml.YAMLError as err:
            position = getattr(err, "position", None)
            line = self.text.count("\n", 0, position) + 1 if isinstance(position, int) else None
            reason = getattr(err, "reason", None) or str(err)
            raise SpecError(f"invalid YAML: {reason}", file=self.file, line=line) from None
        if root is None:
            raise SpecError("the spec is empty", file=self.file, line=1)
        return root

    def problem(self) -> Problem:
        root_node = self.compose()
        root = self.mapping(root_node, "spec", TOP_KEYS, required=("name", "agents"))
        name = self.name(root["name"][1])
        agent_reader = _AgentReader(self.file)
        models = agent_reader.models(root["models"][1]) if "models" in root else {}
        agents, task_nodes = agent_reader.agents(root["agents"][1], models)
        tasks = agent_reader.tasks(task_nodes, agents)
        graph = _GraphReader(self.file)
        communication = graph.communication(root["communication"][1], agents) if "communication" in root else ()
        estimates, default = graph.initial_estimates(root.get("initial_estimates", (None, None))[1], agents)
        disturbance = _DisturbanceReader(self.file).disturbance(root.get("disturbance", (None, None))[1], agents)
        simulation = _SimulationReader(self.file).simulation(root.get("simulation", (None, None))[1])
        design = _DesignReader(self.file).design(root.get("design", (None, None))[1], agents, tasks)
        try:
            return Problem(
                name=name,
                agents=tuple(agents.values()),
                communication=communication,
                tasks=tuple(t for t, _node in tasks.values()),
                disturbance=disturbance,
                simulation=simulation,
                design=design,
                initial_estimates=estimates,
                default_estimate=default,
                source=self.file,
            )
        except SpecError as err:
            raise self.relocate(err, root["agents"][0]) from None

    def name(self, node: Node) -> str:
        value = self.scalar(node, "name")
        if value is None or isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise self.error(node, f"name: expected a text, got {self.kind(node)}")
        value = str(value)
        if not value.strip():
            raise self.error(node, "name: empty")
        return value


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
        from .remark import CONTROLLERS

        return self.string(entries["controller"][1], f"{what}: controller", CONTROLLERS)


class _AgentReader(_DynamicsReader):
    """``agents``: each agent's dynamics, initial state and STL task (Section 2.1)."""

    def check_overflow(self, dyn: _Dynamics, point, what: str, node: Node) -> None:
        """f, g and their derivatives at ``point`` (the initial state): +-inf is a :class:`NumericOverflowError`
        naming the entry (NaN is left to the run, which stops at once naming the agent)."""
        fn = self._overflow_fns.get(id(dyn))
        if fn is None:
            entries = [(f"f[{k}]", e) for k, e in enumerate(dyn.f)]
            entries += [(f"g[{r}][{c}]", e) for r, row in enumerate(dyn.g) for c, e in enumerate(row)]
            exprs = ca.vertcat(*[e for _n, e in entries])
            fn = self._overflow_fns[id(dyn)] = (
                [n for n, _e in entries], ca.Function("overflow_check", [dyn.x], [exprs, ca.jacobian(exprs, dyn.x)]))
        labels, f = fn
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
        relevant = DISTURBANCE_KEYS_BY_KIND[kind]
        for key, (key_node, _v) in entries.items():
            if key != "kind" and key not in relevant:
                keys = ", ".join(relevant) if relevant else "none"
                raise self.error(
                    key_node, f"disturbance: key {key!r} does not apply to kind {kind!r} (its keys: {keys})"
                )
        required = {"uniform": ("bound",), "sinusoidal": ("bound",), "expression": ("expressions",),
                    "uniform_interpolated": ("bound", "hold"), "table": ("bound", "hold", "values")}.get(kind, ())
        for key in required:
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
            out[aid] = ca.Function(f"w_{_c_name(aid)}", [t], [ca.vertcat(*w)], ["t"], ["w"])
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
            args["method"] = self.string(entries["method"][1], "simulation: method", INTEGRATORS)
        try:
            settings = SimulationSettings(**args)
            check_run_settings(settings.dt, settings.t_end, settings.save_every, settings.method, 0,
                               names={k: f"simulation: {k}" for k in SIMULATION_KEYS})
            return settings
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None


class _DesignReader(_Values):
    """``design``: observer funnels (Section 3) and task funnels (Section 4) chosen by hand."""

    def design(self, node: Node | None, agents: Mapping[str, Agent], tasks: Mapping) -> DesignOptions:
        if node is None:
            return DesignOptions()
        entries = self.mapping(node, "design", DESIGN_KEYS)
        args: dict = {}
        positive = (lambda v: v > 0, "> 0")
        fraction = (lambda v: 0 < v < 1, "in (0, 1)")
        if "smoothness" in entries:
            args["smoothness"] = self.number(entries["smoothness"][1], "design: smoothness", check=positive)
        for key in ("rho_max_fraction", "margin_fraction"):
            if key in entries:
                args[key] = self.number(entries[key][1], f"design: {key}", check=fraction)
        if "initial_slack" in entries:
            args["initial_slack"] = self.number(entries["initial_slack"][1], "design: initial_slack", check=positive)
        if "observer_scope" in entries:
            scope_node = entries["observer_scope"][1]
            scope = getattr(scope_node, "value", None)
            if scope not in ("task", "all"):
                raise self.error(scope_node, f"design: observer_scope must be 'task' or 'all', not {scope!r}")
            args["observer_scope"] = scope
        observer = ObserverOptions()
        if "observer" in entries:
            observer = self.observer(entries["observer"][1], "design: observer", observer)
        args["observer"] = observer
        if "observers" in entries:
            observers = {}
            for aid, (key_node, value_node) in self.mapping(entries["observers"][1], "design: observers").items():
                what = f"design: observers: {aid}"
                if aid not in agents:
                    raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
                observers[aid] = self.observer(value_node, what, observer)
            args["observers"] = observers
        if "tasks" in entries:
            designs = {}
            for aid, (key_node, value_node) in self.mapping(entries["tasks"][1], "design: tasks").items():
                what = f"design: tasks: {aid}"
                if aid not in agents:
                    raise self.error(key_node, f"{what}: agent {aid!r} does not exist (agents: {', '.join(agents)})")
                if aid not in tasks:
                    raise self.error(key_node, f"{what}: agent {aid} has no task")
                designs[aid] = self.task_design(value_node, what, tasks[aid][0])
            args["tasks"] = designs
        try:
            return DesignOptions(**args)
        except SpecError as err:
            raise self.locate_by_key(err, entries, node) from None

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


def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _c_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_") or "agent"
