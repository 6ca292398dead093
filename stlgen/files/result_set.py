"""Result folders (``simulate``, ``demo``, ``montecarlo``): a reader never pairs files of two runs, and a writer
deletes nothing it did not write.

- One writer: a :class:`ResultSet` holds the folder's lock (:func:`stlgen.files.lock.folder_lock`) while it
  writes; a second stlgen on the folder is refused ("in use by pid N").
- Every file of a run is written atomically (:func:`stlgen.files.atomic.atomic_write`) and its SHA-256 recorded; the
  record (``report.json``, ``summary.json``), written last, carries a fresh run id, those digests, the files the
  run owns and a seal (HMAC under the user's private key, :mod:`stlgen.files.secret`).
- What a writer deletes (files the previous record of its kind owned that this run did not write) is taken only
  from a record it sealed itself, and each file only if its content still has the digest that record lists,
  reached without following any link (:func:`stlgen.files.safe_open.unlink_if_digest`).
- Before the first write, the previous complete run is hard-linked into ``.stlgen-previous/``; a run killed
  before its record leaves it there (:func:`restore_previous` puts it back) and the temporary files of a killed
  writer are removed by the next one.
- :func:`load_results` refuses a folder whose files do not match their record, or whose JSON files carry another
  campaign id (:class:`~stlgen.errors.ResultMismatchError`).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from pathlib import Path
from typing import Callable, Mapping

from stlgen.errors import OutputError, ResultMismatchError
from stlgen.files.atomic import atomic_write, clean_temporaries, file_mode, oserror, point, temporary_name
from stlgen.files.lock import folder_lock
from stlgen.files.safe_open import plain_rel, read_regular, sha256_inside, unlink_if_digest
from stlgen.files.secret import record_key, seal

__all__ = ["PREVIOUS", "RECORD_BYTES", "ResultSet", "load_results", "restore_previous"]

PREVIOUS = ".stlgen-previous"
RECORD_BYTES = 256 * 2**20  # a record or a JSON file it binds is read up to this size
RECORDS = {"simulate": "report.json", "demo": "report.json", "montecarlo": "summary.json"}


class ResultSet:
    """The files of one run in one folder; :meth:`commit` writes the record that binds them (last).

    ``kind`` names the command ("simulate", "demo", "montecarlo"): files that the previous record of the same kind
    owned and this run did not write are removed at commit (a demo of 3 agents leaves no funnel_4.png of an
    earlier demo of 5). ``campaign_id``: the id every JSON file of the run carries (a Monte Carlo campaign)."""

    def __init__(self, out: str | os.PathLike, kind: str, *, campaign_id: str | None = None):
        self.out = Path(os.path.abspath(out))
        self.kind = kind
        self.record_name = RECORDS.get(kind, "report.json")
        self.run_id = uuid.uuid4().hex
        self.campaign_id = campaign_id
        self.outputs: dict[str, str] = {}
        self.owned: set[str] = set()
        self.committed: dict | None = None  # the record as written, once committed
        self._begun = False

    def begin(self) -> None:
        """Once, under the lock: clean what a killed writer left, keep the previous complete run."""
        if self._begun:
            return
        with folder_lock(self.out):
            clean_temporaries(self.out, _written_here)
            _keep_previous(self.out, self.record_name)
        self._begun = True

    def write(self, rel: str, data: bytes | Callable) -> Path:
        self.begin()
        path = self.out / rel
        with folder_lock(self.out):
            self.outputs[rel] = atomic_write(path, data)
        self.owned.add(rel)
        point(f"results:wrote:{rel}")
        return path

    def adopt(self, path: str | os.PathLike, *, owned: bool = True) -> None:
        """Record a file of this run written by another module (figures: ``owned``, given the normal file mode;
        the manifest of a generated folder: not owned, that folder has its own rules)."""
        self.begin()
        path = Path(os.path.abspath(path))
        rel = path.relative_to(self.out).as_posix()
        try:
            digest = sha256_inside(self.out, rel)
            if owned:
                os.chmod(path, file_mode(), follow_symlinks=False)
                self.owned.add(rel)
            self.outputs[rel] = digest
        except OSError as err:
            raise oserror(err, "read", path) from None

    def commit(self, record_name: str, record: Mapping, default=None) -> Path:
        """Write ``record`` plus the run id, every file's digest and the seal as the record, then remove the files
        the previous (sealed) record of this kind owned that this run did not write and still hold its digest."""
        if record_name != self.record_name:
            raise ValueError(f"a {self.kind} record is {self.record_name}, not {record_name}")
        self.begin()
        with folder_lock(self.out):
            path = self.out / self.record_name
            key = record_key()
            stale = {rel: d for rel, d in _previous_owned(path, self.kind, key).items()
                     if rel not in self.outputs and rel != self.record_name}
            body = {**record, "run_id": self.run_id, "record_kind": self.kind,
                    "outputs": dict(sorted(self.outputs.items())), "owned": sorted(self.owned)}
            if self.campaign_id is not None:
                body["campaign_id"] = self.campaign_id
            body = json.loads(json.dumps(body, default=default))  # the record as a reader will see it
            if key is not None:
                body["seal"] = seal(key, "record", body)
            text = json.dumps(body, indent=2, sort_keys=True) + "\n"
            point("results:before-record")
            atomic_write(path, text.encode())
            self.committed = json.loads(text)
            for rel, digest in stale.items():
                unlink_if_digest(self.out, rel, digest)
            shutil.rmtree(self.out / PREVIOUS, ignore_errors=True)
        return path


#: the files a result folder's writers write (and so the only temporaries a later writer removes)
_WRITTEN = re.compile(r"^(report\.json|summary\.json|trajectory\.npz|timings\.json|runs\.csv|campaign\.json|"
                      r"histogram\.png|runs/run_\d+\.json|figures/[^/]+\.(png|pdf))$")


def _written_here(rel: str) -> bool:
    return _WRITTEN.match(rel) is not None


def _previous_owned(record: Path, kind: str, key: bytes | None) -> dict[str, str]:
    """``{path: digest}`` of the files the previous record owned, if stlgen sealed that record; else nothing."""
    if key is None:
        return {}
    try:
        data = json.loads(read_regular(record, RECORD_BYTES, str(record), nofollow=True))
    except (OSError, OutputError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("record_kind") != kind or not isinstance(data.get("outputs"), dict):
        return {}
    body = {k: v for k, v in data.items() if k != "seal"}
    if data.get("seal") != seal(key, "record", body):
        return {}  # planted or edited: trusted for nothing
    owned = data["owned"] if isinstance(data.get("owned"), list) else []
    return {rel: str(data["outputs"][rel]) for rel in owned
            if isinstance(rel, str) and plain_rel(rel) and rel in data["outputs"]}


def _keep_previous(out: Path, record_name: str) -> None:
    """Hard-link the complete run in ``out`` (if any) into ``out/.stlgen-previous``; a kept run of a killed
    writer stays when the folder holds no complete run."""
    if not out.is_dir():
        return
    try:
        record = load_results(out, record_name)
    except ResultMismatchError:
        return
    tmp = temporary_name(out / PREVIOUS)
    try:
        os.mkdir(tmp, 0o700)
        for rel in [*record["outputs"], record_name]:
            dst = tmp / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(out / rel, dst, follow_symlinks=False)
            except OSError:
                shutil.copy2(out / rel, dst, follow_symlinks=False)
        shutil.rmtree(out / PREVIOUS, ignore_errors=True)
        os.rename(tmp, out / PREVIOUS)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise oserror(err, "keep the previous run of", out) from None


def restore_previous(out: str | os.PathLike, record_name: str = "report.json") -> dict:
    """Put back the run a killed writer kept in ``out/.stlgen-previous``; return its record (as
    :func:`load_results` reads it). :class:`ResultMismatchError` when nothing complete is kept."""
    out = Path(os.path.abspath(out))
    kept = out / PREVIOUS
    with folder_lock(out):
        record = load_results(kept, record_name)
        for rel in [*record["outputs"], record_name]:  # the record last
            for parent in Path(rel).parents:
                if parent != Path(".") and (out / parent).is_symlink():
                    raise OutputError(f"{out / parent} is a symbolic link: refused")
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(kept / rel, out / rel)
        shutil.rmtree(kept, ignore_errors=True)
        clean_temporaries(out, _written_here)
    return load_results(out, record_name)


def _read_json(path: Path, what: str):
    try:
        return json.loads(read_regular(path, RECORD_BYTES, what, nofollow=True))
    except FileNotFoundError:
        raise ResultMismatchError(f"{path} is missing: the folder holds no complete run") from None
    except (OSError, OutputError, ValueError) as err:
        raise ResultMismatchError(f"{path} cannot be read: {getattr(err, 'strerror', None) or err}") from None


def load_results(out: str | os.PathLike, record_name: str) -> dict:
    """The record of the result folder ``out`` after checking that every file it lists has the recorded digest
    and that every JSON file it lists carries its campaign id (:class:`ResultMismatchError` naming the first
    that does not, or that is missing)."""
    out = Path(out)
    path = out / record_name
    try:
        record = _check(out, path, _read_json(path, str(path)))
    except ResultMismatchError as err:
        if (out / PREVIOUS / record_name).is_file() and out.name != PREVIOUS:
            raise ResultMismatchError(f"{err}; the previous complete run is kept in {out / PREVIOUS}: "
                                      f"stlgen.files.result_set.restore_previous({str(out)!r}) puts it back") from None
        raise
    return record


def _check(out: Path, path: Path, record) -> dict:
    outputs = record.get("outputs") if isinstance(record, dict) else None
    if not isinstance(outputs, dict) or "run_id" not in record:
        raise ResultMismatchError(f"{path} has no run id and file digests (written by an older stlgen?)")
    for rel, digest in outputs.items():
        if not plain_rel(str(rel)):
            raise ResultMismatchError(f"{path} lists {rel!r}, which is not a path inside {out}")
        p = out / rel
        try:
            actual = sha256_inside(out, str(rel))
        except FileNotFoundError:
            raise ResultMismatchError(f"{p} is missing; {path} (run {record['run_id']}) lists it") from None
        except (OSError, OutputError) as err:
            raise ResultMismatchError(f"{p} cannot be read: {getattr(err, 'strerror', None) or err}") from None
        if actual != digest:
            raise ResultMismatchError(f"{p} does not belong to the run {path} records (run {record['run_id']}): "
                                      "its content hash differs; the run was interrupted or the file changed")
        if str(rel).endswith(".json") and "campaign_id" in record:
            other = _read_json(p, str(p))
            if not isinstance(other, dict) or other.get("campaign_id") != record["campaign_id"]:
                raise ResultMismatchError(f"{p} belongs to another campaign than {path} (campaign "
                                          f"{record['campaign_id']}): the folder mixes two campaigns")
    return record
