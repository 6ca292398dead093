"""The build cache trusts what it verified, not what it finds: planted, truncated and patched modules are never
loaded (rebuilt with a warning), the folder is private, and killed builds leave nothing behind for good."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from stlgen.analysis.graphs import analyse
from stlgen.build import cache, objects
from stlgen.build.cache import CacheWarning, clean_stale, verify_entry
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.errors import BuildError
from stlgen.files.atomic import sha256_file
from stlgen.laws.kernels import build_laws
from stlgen.spec.reader import load_spec

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"


@pytest.fixture(scope="module")
def code():
    problem = load_spec(EXAMPLE)
    return generate(build_laws(design(problem, analyse(problem))))


def fresh(code):
    """The same C under a content hash of its own: a module name this process has not loaded yet."""
    return dataclasses.replace(code, content_hash=uuid.uuid4().hex * 2)


def so_of(entry: Path) -> Path:
    return next(entry.glob("*.so"))


def damage(path: Path, data: bytes) -> None:
    """Put ``data`` in place of ``path`` as a new file: this process has the old one mapped (it loaded it), and
    changing a mapped file in place would crash this process, not test the cache."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def test_a_build_is_sealed_with_the_digest_of_every_file(code, tmp_path):
    built = build(fresh(code), cache_dir=tmp_path / "c")
    record = json.loads((built.path / "COMPLETE").read_text())
    files = {p.relative_to(built.path).as_posix() for p in built.path.rglob("*") if p.is_file()} - {"COMPLETE"}
    assert set(record["files"]) == files and so_of(built.path).name in files
    assert verify_entry(tmp_path / "c", built.path, built.module.__name__) == (so_of(built.path), None)
    assert stat.S_IMODE((tmp_path / "c").stat().st_mode) == 0o700
    assert stat.S_IMODE((tmp_path / "c" / "cache.key").stat().st_mode) == 0o600


@pytest.mark.parametrize("fault", ["truncated", "patched", "planted", "forged-marker"])
def test_a_damaged_or_planted_module_is_refused_and_rebuilt(code, tmp_path, fault):
    root, c = tmp_path / "cache", fresh(code)
    good = build(c, cache_dir=root)
    name, so = good.module.__name__, so_of(good.path)
    original = so.read_bytes()
    if fault == "truncated":
        damage(so, original[: len(original) // 3])
    elif fault == "patched":
        data = bytearray(original)
        data[len(data) // 2: len(data) // 2 + 8] = b"\x00\x01\x02\x03\x04\x05\x06\x07"
        damage(so, bytes(data))
    elif fault == "planted":  # an entry built elsewhere (another cache, another key), copied in whole
        other = build(c, cache_dir=tmp_path / "elsewhere")
        shutil.rmtree(good.path)
        shutil.copytree(other.path, good.path)
    else:  # a marker listing the right digests of the files present, but not sealed with this cache's key
        record = json.loads((good.path / "COMPLETE").read_text())
        damage(so, original[:-16] + b"\x90" * 16)
        record["files"][so.name] = sha256_file(so)
        record["mac"] = "0" * 64
        (good.path / "COMPLETE").write_text(json.dumps(record))
    path, reason = verify_entry(root, good.path, name)
    assert path is None and reason
    with pytest.warns(CacheWarning, match="not trusted"):
        again = build(c, cache_dir=root)
    assert not again.cached
    assert verify_entry(root, again.path, name)[0] == so_of(again.path)
    assert so_of(again.path).read_bytes() == original                   # the genuine module again


def test_a_truncated_module_does_not_crash_a_later_run(code, tmp_path):
    """In a fresh process (nothing loaded yet): the truncated module is rebuilt and the run gives the numbers of
    the intact module."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "STLGEN_CACHE": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "stlgen", "simulate", str(EXAMPLE), "--t-end", "0.5", "--out"]
    first = subprocess.run([*cmd, str(tmp_path / "a")], env=env, capture_output=True, text=True)
    # the runs complete (the 0.5 s horizon ends before the tasks' window, so simulate exits 1)
    assert first.returncode == 1 and "c: ok," in first.stdout, first.stderr
    so = so_of(next(p for p in (tmp_path / "cache").iterdir() if p.is_dir() and p.name != objects.OBJECTS))
    so.write_bytes(so.read_bytes()[:4096])
    second = subprocess.run([*cmd, str(tmp_path / "b")], env=env, capture_output=True, text=True)
    assert second.returncode == 1 and "c: ok," in second.stdout, second.stderr
    assert "not trusted" in second.stderr and "rebuilding" in second.stderr
    a, b = np.load(tmp_path / "a" / "trajectory.npz"), np.load(tmp_path / "b" / "trajectory.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        if k != "run_id":  # each run has its own id (stlgen.files.result_set)
            assert np.array_equal(a[k], b[k]), k


def test_a_cache_folder_others_can_write_is_refused(code, tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(BuildError, match=r"writable by others.*chmod 700"):
        build(fresh(code), cache_dir=shared)
    assert list(shared.iterdir()) == []


def test_stale_temporary_folders_are_cleaned(tmp_path):
    host = socket.gethostname()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    folders = {
        "dead owner": tmp_path / f"tmp-abc-{dead.pid}@{host}-x1",
        "live owner": tmp_path / f"tmp-abc-{os.getpid()}@{host}-x2",
        "other host, recent": tmp_path / "tmp-abc-1@elsewhere.example-x3",
        "other host, old": tmp_path / "tmp-abc-1@elsewhere.example-x4",
        "no owner, old": tmp_path / "tmp-abc-x5",
    }
    for p in folders.values():
        p.mkdir()
        (p / "part.o").write_bytes(b"x")
    old = time.time() - cache.STALE_AFTER_S - 60
    for k in ("other host, old", "no owner, old"):
        os.utime(folders[k], (old, old))
    removed = set(clean_stale(tmp_path))
    assert removed == {folders["dead owner"], folders["other host, old"], folders["no owner, old"]}
    assert folders["live owner"].exists() and folders["other host, recent"].exists()


def test_a_killed_build_leaves_no_entry_and_its_folder_is_cleaned(tmp_path):
    root = tmp_path / "cache"
    script = ("import sys; from stlgen.spec.reader import load_spec; from stlgen.pipeline import compile_problem; "
              f"compile_problem(load_spec(sys.argv[1]), cache_dir={str(root)!r})")
    proc = subprocess.Popen([sys.executable, "-c", script, str(EXAMPLE)], env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 60
        while not any(p.name.startswith("tmp-") and (p / "src").exists() for p in root.glob("tmp-*")):
            assert proc.poll() is None and time.monotonic() < deadline, "the build finished before it was killed"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    left = [p for p in root.iterdir() if p.is_dir() and p.name != objects.OBJECTS]
    assert [p.name.startswith("tmp-") for p in left] == [True]          # only the killed build's folder
    problem = load_spec(EXAMPLE)
    built = build(generate(build_laws(design(problem, analyse(problem)))), cache_dir=root)
    assert sorted(p.name for p in root.iterdir() if p.is_dir() and p.name != objects.OBJECTS) == [built.key]
