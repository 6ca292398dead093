"""Result folders (``simulate``, ``demo``, ``montecarlo``): a reader never pairs files of two runs.

Every file of a run is written atomically (:func:`stlgen.outputs.atomic_write`) and its SHA-256 recorded; the
record (``report.json``, ``summary.json``) is written last, with a fresh run id, those digests and the files
the run owns. :func:`load_results` refuses a folder whose files do not match their record
(:class:`~stlgen.errors.ResultMismatchError`), so a run killed between two writes is detected, never read as the
pair of an older one.
"""
from __future__ import annotations

import errno
import json
import os
import uuid
from pathlib import Path
from typing import Callable, Mapping

from .errors import ResultMismatchError
from .outputs import atomic_write, file_mode, oserror, point, sha256_file, unlink_quietly

__all__ = ["ResultSet", "load_results"]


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
            raise oserror(err, "read", path) from None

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
                unlink_quietly(p)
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
