"""Compiled objects shared between builds (stlgen.build.objects): a build compiles only the sources that changed, the
module it links is the bytes a build from nothing links, and an object the cache did not seal is never linked."""
from __future__ import annotations

import dataclasses
import json
import shutil
import uuid
from pathlib import Path

import pytest

from stlgen.analysis.graphs import analyse
from stlgen.build import gcc, objects
from stlgen.build.cache import CacheWarning, verify_record
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.laws.kernels import build_laws
from stlgen.montecarlo.adversarial import constant_family
from stlgen.spec.reader import load_spec

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "zaccherini2025.yaml"


@pytest.fixture(scope="module")
def code():
    problem = load_spec(EXAMPLE)
    return generate(build_laws(design(problem, analyse(problem))))


def member(code, note: str = ""):
    """The same code under a content hash of its own; with ``note``, its simulation file differs by a comment."""
    files = dict(code.files)
    if note:
        files[f"{code.cname}_sim.c"] += f"\n/* {note} */\n"
    return dataclasses.replace(code, files=files, content_hash=uuid.uuid4().hex * 2)


@pytest.fixture
def compiled(monkeypatch):
    """The names of the sources gcc compiles (the wrapper and the link are not sources)."""
    names: list[str] = []
    run = gcc.run

    def recording(cmd, cwd, what, path):
        if "-c" in cmd and what.endswith(".c") and not what.startswith("the cffi wrapper"):
            names.append(what)
        run(cmd, cwd, what, path)

    monkeypatch.setattr(gcc, "run", recording)
    return names


def so_bytes(built) -> bytes:
    return next(built.path.glob("*.so")).read_bytes()


def test_a_member_that_differs_in_the_simulation_file_compiles_only_that_file(code, tmp_path, compiled):
    root = tmp_path / "cache"
    first = build(member(code), cache_dir=root)
    assert sorted(compiled) == sorted(first.code.sim_sources)
    compiled.clear()
    second_code = member(code, "member 2")
    second = build(second_code, cache_dir=root)
    assert compiled == [f"{code.cname}_sim.c"]
    # the module it linked is the one a build from nothing links, byte for byte
    alone = build(second_code, cache_dir=tmp_path / "empty")
    assert so_bytes(second) == so_bytes(alone)


def test_worst_case_members_compile_only_their_disturbance(tmp_path, compiled):
    """Two members of the constant family (stlgen.montecarlo.adversarial): the disturbance is alone in its file, so
    the second member compiles that file only."""
    problem = load_spec(EXAMPLE)
    first, second = (generate(build_laws(design(p, analyse(p)))) for p in (
        dataclasses.replace(problem, disturbance=m.disturbance) for m in constant_family(problem)[:2]))
    build(first, cache_dir=tmp_path)
    compiled.clear()
    build(second, cache_dir=tmp_path)
    assert compiled == [f"{first.cname}_disturbance.c"]


def test_an_object_key_covers_every_header_the_source_includes(code):
    files = dict(code.files)
    key = objects.object_key(files, "agent_1.c", ("-O3",), "gcc 12")
    assert objects.include_closure(files, "agent_1.c") == tuple(sorted(
        ["agent_1.h", "kernel_0_observer.h", "kernel_1_task.h", "kernel_2_input.h", f"{code.cname}_protocol.h"]))
    # agent_1.h includes the protocol header: a change there is a new key, as are other flags and another compiler
    changed = {**files, f"{code.cname}_protocol.h": files[f"{code.cname}_protocol.h"] + "\n"}
    assert objects.object_key(changed, "agent_1.c", ("-O3",), "gcc 12") != key
    assert objects.object_key(files, "agent_1.c", ("-O2",), "gcc 12") != key
    assert objects.object_key(files, "agent_1.c", ("-O3",), "gcc 13") != key
    # a header that is not in the generated folder: the key could not cover it, so the object is not shared
    alien = {**files, "agent_1.c": '#include "elsewhere.h"\n' + files["agent_1.c"]}
    assert objects.include_closure(alien, "agent_1.c") is None
    assert objects.object_key(alien, "agent_1.c", ("-O3",), "gcc 12") is None


@pytest.mark.parametrize("fault", ["truncated", "planted", "forged-marker", "extra-file", "no-marker"])
def test_a_damaged_or_planted_object_is_refused_and_compiled_again(code, tmp_path, compiled, fault):
    root = tmp_path / "cache"
    build(member(code), cache_dir=root)
    entries = sorted((root / objects.OBJECTS).iterdir())
    assert len(entries) == len(code.sim_sources)
    original = {e.name: (e / "object.o").read_bytes() for e in entries}
    victim = entries[0]
    if fault == "truncated":
        (victim / "object.o").write_bytes(original[victim.name][:100])
    elif fault == "planted":   # an entry sealed by another cache (another key), copied in whole
        build(member(code), cache_dir=tmp_path / "elsewhere")
        shutil.rmtree(victim)
        shutil.copytree(tmp_path / "elsewhere" / objects.OBJECTS / victim.name, victim)
    elif fault == "forged-marker":
        record = json.loads((victim / "COMPLETE").read_text())
        record["mac"] = "0" * 64
        (victim / "COMPLETE").write_text(json.dumps(record))
    elif fault == "extra-file":
        (victim / "payload.o").write_bytes(b"\x7fELF")
    else:   # what an interrupted publish would look like if it were not a rename of a whole folder
        (victim / "COMPLETE").unlink()
    compiled.clear()
    with pytest.warns(CacheWarning, match="not trusted"):
        build(member(code), cache_dir=root)
    assert len(compiled) == 1                                  # the refused object, compiled again; the rest reused
    for e in sorted((root / objects.OBJECTS).iterdir()):
        assert verify_record(root, e, f"object {e.name}")[0] is not None
        assert (e / "object.o").read_bytes() == original[e.name]
