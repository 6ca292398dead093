"""Writing one output file, and checking an output folder before any work.

- :func:`atomic_write`: one file, temporary sibling then ``os.replace``; mode ``0666 & ~umask`` (0644 under the
  usual umask), never the 0600 of ``mkstemp``; a failure (full disk) is an :class:`~stlgen.errors.OutputError`.
- :func:`check_output_dir`: an output folder must exist or be creatable and be writable (``--out`` under a
  file, or in a read-only folder, is refused at once).

The generated-C folder has its rules in :mod:`stlgen.generated_folder`, result folders in :mod:`stlgen.results`.
Tests stop the process at the named points of :data:`HOOK` (``os.kill`` in a monkeypatched hook).
"""
from __future__ import annotations

import hashlib
import os
import secrets
from pathlib import Path
from typing import Callable

from .errors import OutputError

__all__ = ["HOOK", "atomic_write", "check_output_dir", "file_mode", "process_alive", "sha256_file"]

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


def oserror(err: OSError, what: str, path) -> OutputError:
    return OutputError(f"cannot {what} {path}: {err.strerror or err}")


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine still runs (the owner of a temporary folder or a lock)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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
        raise oserror(err, "write", path) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
        digest = sha256_file(tmp)
        os.replace(tmp, path)
    except OSError as err:
        unlink_quietly(tmp)
        raise oserror(err, "write", path) from None
    except BaseException:
        unlink_quietly(tmp)
        raise
    return digest


def unlink_quietly(path: Path) -> None:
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
