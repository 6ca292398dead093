"""The README and docs name code by its dotted path (``stlgen.sim.trajectory.load_trajectory``); every such name
must still exist, so a move or a rename cannot leave the documentation pointing at nothing."""
from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", ROOT / "benchmarks" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NAME = re.compile(r"(?<![\w/.])stlgen(?:\.[A-Za-z_]\w*)+")


def resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        try:
            for attribute in parts[k:]:
                obj = getattr(obj, attribute)
        except AttributeError:
            return False
        return True
    return False


def test_every_dotted_name_in_the_docs_exists():
    missing = sorted({f"{doc.relative_to(ROOT)}: {m.group(0)}" for doc in DOCS
                      for m in NAME.finditer(doc.read_text(encoding="utf-8")) if not resolves(m.group(0))})
    assert not missing, missing


def test_a_stale_name_is_caught():
    assert resolves("stlgen.sim.trajectory.load_trajectory")
    assert not resolves("stlgen.simulate.load_trajectory") and not resolves("stlgen.sim.compiled.no_such_name")
