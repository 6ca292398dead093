"""Reading a YAML spec file into a :class:`~stlgen.problem.problem.Problem` (the format is documented in
docs/spec-format.md).

The YAML is *composed* (PyYAML's composer, safe tags only), not loaded, so that every node keeps its start mark:
each :class:`~stlgen.errors.SpecError` raised here carries the file and the 1-based line of the offending node.
Nothing else escapes for any input: YAML syntax errors, wrong types, missing or unknown keys, bad numbers,
unparsable expressions and formulas all become a ``SpecError``.

Dynamics strings are parsed by :func:`stlgen.spec.text.parse_expression`, tasks by
:func:`stlgen.spec.text.parse_formula`.
"""
from __future__ import annotations

import os

import yaml
from yaml.nodes import Node

from stlgen.errors import LimitError, OutputError, SpecError
from stlgen.files.safe_open import open_regular
from stlgen.limits import MAX_SPEC_BYTES
from stlgen.problem.problem import (
    Problem,
)
from stlgen.spec.agents import _AgentReader
from stlgen.spec.design_section import _DesignReader
from stlgen.spec.network_section import read_network
from stlgen.spec.sections import _DisturbanceReader, _GraphReader, _SimulationReader
from stlgen.spec.yaml_nodes import _LOADER, _Values

__all__ = ["load_spec", "load_spec_text", "read_spec_text", "TOP_KEYS"]


TOP_KEYS = ("name", "models", "agents", "communication", "initial_estimates", "disturbance", "simulation", "design",
            "network")


def load_spec(path: "str | os.PathLike[str]") -> Problem:
    """Read the YAML spec at ``path``. Raises :class:`SpecError` (with file and line) for any problem."""
    name = os.fspath(path)
    return load_spec_text(read_spec_text(name), filename=name)


def read_spec_text(path: "str | os.PathLike[str]") -> str:
    """The text of the spec file ``path``: a regular file (opened non-blocking, so a FIFO or a device is refused
    at once, never waited on or read without end) of at most :data:`~stlgen.limits.MAX_SPEC_BYTES`, UTF-8."""
    name = os.fspath(path)
    try:
        fd = open_regular(name, name)
    except OutputError as err:
        raise SpecError(f"cannot read the spec: {str(err).removeprefix(name + ' ')}", file=name) from None
    except OSError as err:
        raise SpecError(f"cannot read the spec: {err.strerror or err}", file=name) from None
    try:
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(MAX_SPEC_BYTES + 1)  # never more
        if len(data) > MAX_SPEC_BYTES:
            raise LimitError(f"the spec is larger than the limit of {MAX_SPEC_BYTES // 2**20} MiB", file=name)
        return data.decode("utf-8")
    except OSError as err:
        raise SpecError(f"cannot read the spec: {err.strerror or err}", file=name) from None
    except UnicodeDecodeError as err:
        raise SpecError(f"the spec is not UTF-8 text ({err.reason} at byte {err.start})", file=name) from None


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
        network = read_network(_Values(self.file), root.get("network", (None, None))[1], agents, communication)
        try:
            return Problem(
                name=name,
                agents=tuple(agents.values()),
                communication=communication,
                tasks=tuple(t for t, _node in tasks.values()),
                disturbance=disturbance,
                simulation=simulation,
                design=design,
                network=network,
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
