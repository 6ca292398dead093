"""The build cache: a private folder of complete entries that are verified before anything in them is loaded.

An entry ``<root>/<key>/`` is built in a temporary folder ``tmp-<key>-<pid>@<host>-<random>`` and renamed into
place only when it is complete; its last file, ``COMPLETE``, records the SHA-256 digest of every other file of the
entry, sealed with an HMAC under a secret ``cache.key`` that only the owner of the cache can read. Before an
extension module is loaded, :func:`verify_entry` recomputes every digest and the seal: a truncated, patched or planted
module (even one carrying a well-formed marker with the right digests) fails it, and :mod:`stlgen.build.compile` then
discards the entry and rebuilds it with a :class:`CacheWarning`, instead of loading it.

The cache folder is created mode 0700 and refused (:class:`~stlgen.errors.BuildError`) when it belongs to another
user or is writable by group or others. Temporary folders left by a killed build are removed by
:func:`clean_stale` when their owner process is dead (same host) or they are older than :data:`STALE_AFTER_S`.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import shutil
import socket
import stat
import tempfile
import time
import warnings
from pathlib import Path

from stlgen.errors import BuildError, OutputError
from stlgen.files.atomic import process_alive, sha256_file
from stlgen.files.secret import KEY_FILE, cache_root, secret_key  # noqa: F401 (cache_root, KEY_FILE: this module's API)

MARKER = "COMPLETE"
STALE_AFTER_S = 6 * 3600.0  # a temporary folder whose owner cannot be checked is removed after this long
_TMP_NAME = re.compile(r"^tmp-[0-9a-f]+-(\d+)@(.+)-[A-Za-z0-9_]+$")


class CacheWarning(UserWarning):
    """A cache entry failed verification and is rebuilt."""


def open_cache(root: Path) -> Path:
    """Create ``root`` private (0700) if needed, refuse it if another user could write into it, clean it."""
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = root.stat()
    except OSError as exc:
        raise BuildError(f"cannot create the build cache {root}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise BuildError(f"the build cache {root} is not a folder")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise BuildError(f"the build cache {root} belongs to another user (uid {st.st_uid}); refusing to load "
                         "code from it (set STLGEN_CACHE or --cache to a folder of your own)")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise BuildError(f"the build cache {root} is writable by others (mode {stat.S_IMODE(st.st_mode):o}); "
                         f"refusing to load code from it (chmod 700 {root})")
    clean_stale(root)
    return root


def _secret(root: Path) -> bytes:
    """The cache's sealing key (:func:`stlgen.files.secret.secret_key`: created whole, then linked into place)."""
    return secret_key(root)


def _mac(root: Path, module_name: str, files: dict[str, str]) -> str:
    body = json.dumps({"module": module_name, "files": files}, sort_keys=True).encode()
    return hmac.new(_secret(root), body, hashlib.sha256).hexdigest()


def seal(root: Path, folder: Path, module_name: str) -> None:
    """Write ``folder/COMPLETE``: the digest of every file in ``folder``, sealed (the last step of a build)."""
    files = {p.relative_to(folder).as_posix(): sha256_file(p) for p in sorted(folder.rglob("*")) if p.is_file()}
    text = json.dumps({"module": module_name, "files": files, "mac": _mac(root, module_name, files)}, indent=1)
    (folder / MARKER).write_text(text + "\n", encoding="utf-8")


def verify_record(root: Path, entry: Path, name: str) -> tuple[dict[str, str] | None, str | None]:
    """``(the sealed digests of the entry's files, None)`` if ``entry`` is complete, sealed under ``name`` by this
    cache's key and every file matches its digest, else ``(None, reason)``; ``(None, None)`` when there is no entry."""
    marker = entry / MARKER
    if not entry.exists():
        return None, None
    try:
        record = json.loads(marker.read_text(encoding="utf-8"))
        files, mac = dict(record["files"]), str(record["mac"])
        if record["module"] != name:
            return None, f"it holds module {record['module']!r}, not {name!r}"
    except FileNotFoundError:
        return None, "it has no COMPLETE marker (an interrupted build)"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return None, f"its COMPLETE marker is not a digest record ({type(exc).__name__})"
    if not hmac.compare_digest(mac, _mac(root, name, files)):
        return None, "its digest record is not sealed by this cache's key (copied or planted)"
    present = {p.relative_to(entry).as_posix() for p in entry.rglob("*") if p.is_file()} - {MARKER}
    if present != set(files):
        return None, f"its files differ from the record ({', '.join(sorted(present ^ set(files))[:3])})"
    for rel, want in files.items():
        try:
            same = sha256_file(entry / rel) == want
        except (OSError, OutputError) as exc:  # a FIFO, a device or a folder planted under a file's name
            return None, f"{rel} cannot be read as a file ({exc})"
        if not same:
            return None, f"{rel} does not match its recorded SHA-256 digest (truncated or modified)"
    return files, None


def verify_entry(root: Path, entry: Path, module_name: str) -> tuple[Path | None, str | None]:
    """``(extension module path, None)`` if ``entry`` verifies (:func:`verify_record`) and holds the module, else
    ``(None, reason)``; ``(None, None)`` when there is no entry at all."""
    files, reason = verify_record(root, entry, module_name)
    if files is None:
        return None, reason
    modules = [rel for rel in files if rel.startswith(module_name) and rel.endswith((".so", ".pyd"))]
    if len(modules) != 1:
        return None, "it has no extension module"
    return entry / modules[0], None


def new_folder(root: Path, key: str) -> Path:
    """A fresh temporary build folder whose name carries the owner (pid@host), for :func:`clean_stale`."""
    return Path(tempfile.mkdtemp(prefix=f"tmp-{key}-{os.getpid()}@{socket.gethostname()}-", dir=root))


def publish(root: Path, tmp: Path, entry: Path, module_name: str) -> None:
    """Rename the sealed ``tmp`` to ``entry``; a concurrent build that already published a valid entry wins."""
    for _ in range(3):
        try:
            os.rename(tmp, entry)
            return
        except OSError:
            if verify_record(root, entry, module_name)[0] is not None:
                shutil.rmtree(tmp, ignore_errors=True)
                return
            discard(root, entry)
    raise BuildError(f"could not publish the build into the cache entry {entry}")


def discard(root: Path, entry: Path) -> None:
    """Move ``entry`` out of the way (one rename, so no reader sees half of it) and delete it."""
    if not entry.exists():
        return
    trash = new_folder(root, "0")
    try:
        os.rename(entry, trash / "old")
    except OSError:
        pass  # someone else moved it already
    shutil.rmtree(trash, ignore_errors=True)


def rebuild_warning(entry: Path, reason: str) -> None:
    warnings.warn(f"cache entry {entry} is not trusted: {reason}; rebuilding it", CacheWarning, stacklevel=4)


def clean_stale(root: Path, *, now: float | None = None) -> list[Path]:
    """Remove the ``tmp-*`` folders of builds that can no longer finish; return them."""
    now = time.time() if now is None else now
    host = socket.gethostname()
    removed = []
    for p in root.glob("tmp-*"):
        try:
            age = now - p.lstat().st_mtime
        except OSError:
            continue
        m = _TMP_NAME.match(p.name)
        dead = m is not None and m.group(2) == host and not process_alive(int(m.group(1)))
        if dead or age > STALE_AFTER_S:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed
