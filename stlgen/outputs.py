"""Writing outputs so that nothing stlgen did not write is lost and no reader pairs files of two runs.

- :func:`atomic_write`: one file, temporary sibling then ``os.replace``; mode ``0666 & ~umask`` (0644 under the
  usual umask), never the 0600 of ``mkstemp``.
- :func:`check_output_dir`: before any work, an output folder must be creatable and writable (``--out`` under a
  file, or in a read-only folder, is refused at once).
- :func:`write_generated`: the generated-C folder (see :mod:`stlgen.generated_folder`).
- :class:`ResultSet` / :func:`load_results`: a result folder (``simulate``, ``demo``, ``montecarlo``): every file
  is written atomically and its SHA-256 recorded; the record (``report.json``, ``summary.json``) is written last
  with a fresh run id and those digests. :func:`load_results` refuses a folder whose files do not match their
  record (:class:`~stlgen.errors.ResultMismatchError`), so a run killed between two writes is detected, never
  paired with an older one.

Tests stop the process at the named points of :data:`HOOK` (``os.kill`` in a monkeypatched hook).
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import secrets
import uuid
from pathlib import Path
from typing import Callable, Mapping

from .errors import OutputError, ResultMismatchError

__all__ = ["HOOK", "ResultSet", "atomic_write", "check_output_dir", "file_mode", "load_results", "sha256_file"]

#: called with the name of each point where a kill would leave a partial state (tests); None in normal runs
HOOK: Callable[[str], None] | None = None


def point(name: str) -> None:
    if HOOK is not None:
        HOOK(name)


def file_mode() -> int:
    """0666 minus the process umask (what ``open()`` would give a new file)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _oserror(err: OSError, what: str, path) -> OutputError:
    return OutputError(f"cannot {what} {path}: {err.strerror or err}")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def temporary_name(path: Path, kind: str = "tmp") -> Path:
    """A hidden sibling ``.<name>.<kind>-<pid>-<random>`` (the pid lets a later run clean what a killed one left)."""
    return path.parent / f".{path.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def atomic_write(path: str | os.PathLike, data: bytes | Callable) -> str:
    """Write ``data`` (bytes, or a function of a binary file object) to ``path`` atomically; return its SHA-256."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = temporary_name(path)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as err:
        raise _oserror(err, "write", path) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
        digest = sha256_file(tmp)
        os.replace(tmp, path)
    except OSError as err:
        _unlink(tmp)
        raise _oserror(err, "write", path) from None
    except BaseException:
        _unlink(tmp)
        raise
    return digest


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def check_output_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` as an absolute folder that exists or can be created and is writable; else :class:`OutputError`
    naming the reason (a file in the way, no write permission). Creates nothing."""
    target = Path(os.path.abspath(os.fspath(path)))
    probe = target
    while not probe.exists():
        if probe.is_symlink():
            raise OutputError(f"{what} {path}: {probe} is a dangling symbolic link")
        probe = probe.parent
    if not probe.is_dir():
        where = "is a file" if probe == target else f"is under the file {probe}"
        raise OutputError(f"{what} {path} {where}; give a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {path}: the folder {probe} is not writable")
    return target


# ----------------------------------------------------------------------------------------------------------
# Result folders
# ----------------------------------------------------------------------------------------------------------
class ResultSet:
    """The files of one run in one folder; :meth:`commit` writes the record that binds them (last).

    ``kind`` names the command ("simulate", "demo", "montecarlo"): files that the previous record of the same kind
    owned and this run did not write are removed at commit (a demo of 3 agents leaves no funnel_4.png of an
    earlier demo of 5)."""

    def __init__(self, out: str | os.PathLike, kind: str):
        self.out = Path(out)
        self.kind = kind
        self.run_id = uuid.uuid4().hex
        self.outputs: dict[str, str] = {}
        self.owned: set[str] = set()
        self.committed: dict | None = None  # the record as written, once committed

    def write(self, rel: str, data: bytes | Callable) -> Path:
        path = self.out / rel
        self.outputs[rel] = atomic_write(path, data)
        self.owned.add(rel)
        point(f"results:wrote:{rel}")
        return path

    def adopt(self, path: str | os.PathLike, *, owned: bool = True) -> None:
        """Record a file of this run written by another module (figures: ``owned``, given the normal file mode;
        the manifest of a generated folder: not owned, that folder has its own rules)."""
        path = Path(path)
        rel = path.relative_to(self.out).as_posix()
        try:
            if owned:
                os.chmod(path, file_mode())
                self.owned.add(rel)
            self.outputs[rel] = sha256_file(path)
        except OSError as err:
            raise _oserror(err, "read", path) from None

    def commit(self, record_name: str, record: Mapping, default=None) -> Path:
        """Write ``record`` plus the run id and every file's digest as ``record_name``, then remove the files the
        previous record of this kind owned that this run did not write."""
        stale = _previous_owned(self.out / record_name, self.kind) - set(self.outputs) - {record_name}
        body = {**record, "run_id": self.run_id, "record_kind": self.kind,
                "outputs": dict(sorted(self.outputs.items())), "owned": sorted(self.owned)}
        text = json.dumps(body, indent=2, sort_keys=True, default=default) + "\n"
        point("results:before-record")
        path = self.out / record_name
        atomic_write(path, text.encode())
        self.committed = json.loads(text)
        for rel in stale:
            p = self.out / rel
            if _plain_rel(rel) and p.is_file() and not p.is_symlink():
                _unlink(p)
        return path


def _plain_rel(rel: str) -> bool:
    p = Path(rel)
    return bool(rel) and not p.is_absolute() and ".." not in p.parts


def _previous_owned(record: Path, kind: str) -> set[str]:
    try:
        data = json.loads(record.read_text(encoding="utf-8"))
        if data.get("record_kind") != kind:
            return set()
        return {str(k) for k in data.get("owned", ())}
    except (OSError, ValueError, AttributeError, TypeError):
        return set()


def load_results(out: str | os.PathLike, record_name: str) -> dict:
    """The record of the result folder ``out`` after checking that every file it lists has the recorded digest
    (:class:`ResultMismatchError` naming the first that does not, or that is missing)."""
    path = Path(out) / record_name
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultMismatchError(f"{path} is missing: the folder holds no complete run") from None
    except (OSError, ValueError) as err:
        raise ResultMismatchError(f"{path} cannot be read: {err}") from None
    outputs = record.get("outputs") if isinstance(record, dict) else None
    if not isinstance(outputs, dict) or "run_id" not in record:
        raise ResultMismatchError(f"{path} has no run id and file digests (written by an older stlgen?)")
    for rel, digest in outputs.items():
        if not _plain_rel(str(rel)):
            raise ResultMismatchError(f"{path} lists {rel!r}, which is not a path inside {out}")
        p = Path(out) / rel
        try:
            actual = sha256_file(p)
        except OSError as err:
            if err.errno == errno.ENOENT:
                raise ResultMismatchError(f"{p} is missing; {path} (run {record['run_id']}) lists it") from None
            raise ResultMismatchError(f"{p} cannot be read: {err.strerror}") from None
        if actual != digest:
            raise ResultMismatchError(f"{p} does not belong to the run {path} records (run {record['run_id']}): "
                                      "its content hash differs; the run was interrupted or the file changed")
    return record
