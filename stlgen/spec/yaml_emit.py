"""A spec as YAML text, deterministic (the same value gives the same text): numbers with DIGITS significant digits,
scalars quoted only where YAML would misread them, short lists in flow style."""
from __future__ import annotations

import json
import re

import yaml

DIGITS = 4


_PLAIN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


_YAML_WORDS = {"null", "true", "false", "yes", "no", "on", "off", "y", "n", "nan", "inf"}


def _scalar(v) -> str:
    """One scalar in YAML (flow) syntax: ints, floats with a dot, null, quoted strings where needed."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = repr(v)
        return text if ("." in text and "e" not in text) else f"{v:.{DIGITS + 2}f}"
    if _PLAIN.fullmatch(v) and v.lower() not in _YAML_WORDS:
        return v
    return json.dumps(v)  # a JSON string is a YAML double-quoted scalar


def _flow(v) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_flow(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_flow(x) for x in v) + "]"
    return _scalar(v)


def _emit(spec: dict) -> str:
    """The spec as YAML. The small sections go through PyYAML; the long lists (agents, edges, estimates) are
    written one entry a line, which is much faster and keeps large files readable."""
    lines = []
    for key, value in spec.items():
        if key == "agents":
            lines.append("agents:")
            for a in value:
                lines.append(f"- id: {_scalar(a['id'])}")
                for k, x in a.items():
                    if k != "id":
                        lines.append(f"  {k}: {_flow(x)}")
        elif key == "communication":
            lines.append("communication:")
            lines += [f"- {_flow(e)}" for e in value]
        elif key == "initial_estimates":
            lines.append("initial_estimates:")
            lines.append(f"  default: {_scalar(value['default'])}")
            if "explicit" in value:
                lines.append("  explicit:")
                lines += [f"  - {_flow(e)}" for e in value["explicit"]]
        elif not isinstance(value, (dict, list)):
            lines.append(f"{key}: {_scalar(value)}")
        else:
            lines.append(yaml.safe_dump({key: value}, sort_keys=False, default_flow_style=None, width=1 << 16).rstrip())
    return "\n".join(lines) + "\n"
