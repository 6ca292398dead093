"""docs/spec-format.md cannot drift from the code: every default its `simulation` and `design` tables state is the
default of the option class that reads it (stlgen.problem.settings, stlgen.problem.options), and every field of
those classes has a row. A changed default without the documentation fails here."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from stlgen.problem.options import DesignOptions, ObserverOptions
from stlgen.problem.settings import SimulationSettings

DOC = Path(__file__).resolve().parents[2] / "docs" / "spec-format.md"
#: how the tables write a default the code computes or leaves out
NOTHING = {"derived", "auto", "none"}


def _tables(section: str) -> list[dict[str, str]]:
    """The `| key | default | meaning |` tables of one `## section` of the document, key -> default text."""
    text = DOC.read_text(encoding="utf-8")
    start = text.index(f"## {section}\n")
    end = text.find("\n## ", start + 1)
    body = text[start:end if end >= 0 else None]
    tables, current = [], None
    for line in body.splitlines():
        if line.startswith("| key | default |"):
            current = {}
            tables.append(current)
        elif current is not None and line.startswith("| `"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            current[cells[0].strip("`")] = cells[1]
        elif not line.startswith("|"):
            current = None
    return tables


def _value(text: str):
    if text in NOTHING:
        return None
    if text == "{}":
        return {}
    if text.startswith("`") and text.endswith("`"):
        return text.strip("`")
    return float(text)


def _matches(documented: str, default) -> bool:
    value = _value(documented)
    if isinstance(default, bool) or isinstance(default, str) or value is None or isinstance(value, dict):
        return value == default or (value == {} and default == {})
    return isinstance(default, (int, float)) and math.isclose(value, float(default), rel_tol=0, abs_tol=0)


def _defaults(cls) -> dict:
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


@pytest.mark.parametrize("section, table, cls, skip", [
    ("`simulation`", 0, SimulationSettings, set()),
    ("`design`", 0, DesignOptions, {"observer"}),       # "see below": the observer table is the next one
    ("`design`", 1, ObserverOptions, set()),
], ids=["simulation", "design", "observer"])
def test_every_documented_default_is_the_code_default(section, table, cls, skip):
    documented = _tables(section)[table]
    defaults = _defaults(cls)
    assert set(defaults) == set(documented), ("fields without a row, or rows without a field",
                                              set(defaults) ^ set(documented))
    wrong = {k: (documented[k], defaults[k]) for k in defaults if k not in skip
             and not _matches(documented[k], defaults[k])}
    assert not wrong, f"docs/spec-format.md states other defaults than the code (doc, code): {wrong}"


def test_the_check_itself_fails_on_a_drifted_default():
    """Non-vacuous: a table that says 0.5 where the code says 0.8 is caught."""
    assert not _matches("0.5", DesignOptions().rho_max_fraction)
    assert not _matches("`printed`", ObserverOptions().gain)
    assert _matches("derived", DesignOptions().smoothness)
