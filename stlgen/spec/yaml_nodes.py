"""YAML nodes with their line numbers: composing a spec keeps every node's position, and each reader asks for a typed
value (a number, an id, a list of a given length, an expression) of a node, raising a SpecError at its line."""
from __future__ import annotations

import difflib
import math
import re
from typing import Callable, Mapping

import casadi as ca
import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from stlgen.errors import SpecError
from stlgen.names import shortened
from stlgen.problem.agent import Agent
from stlgen.spec.expressions import parse_expression

#: libyaml's composer where PyYAML was built with it (same nodes and marks, an order of magnitude faster)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


_NUMBER_TEXT = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?")


# ----------------------------------------------------------------------------------------------------------
# Node access with line numbers
# ----------------------------------------------------------------------------------------------------------
def _line(node: Node | None) -> int | None:
    if node is None or node.start_mark is None:
        return None
    return node.start_mark.line + 1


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
        return repr(shortened(node.value, 40)) if isinstance(node, ScalarNode) else "a node"

    def scalar(self, node: Node, what: str):
        if not isinstance(node, ScalarNode):
            raise self.error(node, f"{what}: expected a single value, got {self.kind(node)}")
        try:
            return self.constructor.construct_object(node, deep=True)
        except Exception as err:  # PyYAML raises ValueError/AttributeError/ConstructorError for odd tagged scalars
            detail = shortened(str(err), 80)
            raise self.error(node, f"{what}: cannot read the value {shortened(node.value, 40)!r} ({detail})") from None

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
                raise self.error(node, f"{what}: {shortened(text, 40)} is too large") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(node, f"{what}: expected a number, got {shortened(str(node.value), 40)!r}")
        try:
            as_float = float(value)
        except OverflowError:
            raise self.error(node, f"{what}: {shortened(str(node.value), 40)} is too large") from None
        if not math.isfinite(as_float):
            raise self.error(node, f"{what}: expected a finite number, got {shortened(str(node.value), 40)!r}")
        if integer:
            if as_float != int(as_float):
                raise self.error(node, f"{what}: expected an integer, got {shortened(str(node.value), 40)!r}")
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
            raise self.error(node, f"{what}: expected a text, got {shortened(str(node.value), 40)!r}")
        if choices is not None and value not in choices:
            raise self.error(node, f"{what}: {value!r} is not one of {', '.join(choices)}")
        return value

    def agent_id(self, node: Node, what: str) -> str:
        value = self.scalar(node, what)
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise self.error(node, f"{what}: an agent id is an integer or a name, "
                                   f"got {shortened(str(node.value), 40)!r}")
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
                raise self.error(node, f"{what}: expected a finite number, got {shortened(str(node.value), 40)!r}")
            return ca.SX(number)
        if not isinstance(value, str):
            raise self.error(
                node, f"{what}: expected an expression (text) or a number, got {shortened(str(node.value), 40)!r}"
            )
        try:
            return parse_expression(value, symbols, what=what)
        except SpecError as err:
            raise self.relocate(err, node) from None
