"""Writing one output file, and checking an output folder before any work.

- :func:`atomic_write`: one file, temporary sibling then ``os.replace``; mode ``0666 & ~umask`` (0644 under the
  usual umask), never the 0600 of ``mkstemp``; a failure (full disk) is an :class:`~stlgen.errors.OutputError`.
- :func:`check_output_dir`: an output folder must exist or be creatable and be writable (``--out`` under a
  file, or in a read-only folder, is refused at once).

The generated-C folder has its rules in :mod:`stlgen.codegen.folder`, result folders in :mod:`stlgen.files.result_set`.
Tests stop the process at the named points of :data:`HOOK` (``os.kill`` in a monkeypatched hook).
"""
from __future__ import annotations

import os
import re
import secrets
import stat
from pathlib import Path
from typing import Callable

from stlgen.errors import OutputError
from stlgen.files.safe_open import describe_mode, open_regular, sha256_fd

__all__ = ["HOOK", "atomic_write", "check_output_dir", "clean_temporaries", "file_mode", "process_alive",
           "sha256_file"]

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
    """The SHA-256 of the regular file ``path`` (opened non-blocking: a FIFO or a device is an
    :class:`OutputError`, never a hang or an endless read)."""

    fd = open_regular(path, str(path))
    try:
        return sha256_fd(fd)
    finally:
        os.close(fd)


_TEMPORARY = re.compile(r"^\.(.+)\.tmp-(\d+)-[0-9a-f]{8}$")


def clean_temporaries(folder: Path, names: Callable[[str], bool], *, depth: int = 2) -> list[Path]:
    """Remove the temporary files (:func:`temporary_name`) a killed writer left in ``folder`` and its sub-folders
    down to ``depth`` (links are not followed): only those of a dead process, and only for a file name ``names``
    accepts (a relative path, e.g. ``figures/funnel_a.png``: a name stlgen writes there), so that a file of
    another program is never removed. The caller holds the folder's lock. Returns what was removed."""
    removed: list[Path] = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        here = Path(root)
        rel_dir = here.relative_to(folder)
        if len(rel_dir.parts) >= depth:
            dirs[:] = []
        for name in files:
            m = _TEMPORARY.match(name)
            if (m and not process_alive(int(m.group(2))) and names((rel_dir / m.group(1)).as_posix())
                    and not os.path.islink(here / name)):
                unlink_quietly(here / name)
                removed.append(here / name)
    return removed


def temporary_name(path: Path, kind: str = "tmp") -> Path:
    """A hidden sibling ``.<name>.<kind>-<pid>-<random>`` (the pid lets a later run clean what a killed one left)."""
    return path.parent / f".{path.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def atomic_write(path: str | os.PathLike, data: bytes | Callable) -> str:
    """Write ``data`` (bytes, or a function of a binary file object) to ``path`` atomically; return its SHA-256."""
    path = Path(path)
    _refuse_special(path)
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
        point(f"atomic:before-replace:{path.name}")
        os.replace(tmp, path)
    except OSError as err:
        unlink_quietly(tmp)
        raise oserror(err, "write", path) from None
    except BaseException:
        unlink_quietly(tmp)
        raise
    return digest


def _refuse_special(path: Path) -> None:
    """An output never replaces a device, a FIFO, a socket or a folder (``--out /dev/zero`` as root would
    otherwise turn the device into a file); a link is replaced itself, never followed."""
    try:
        mode = os.lstat(path).st_mode
    except OSError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):

        raise OutputError(f"cannot write {path}: it is {describe_mode(mode)}, not a regular file; refused")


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
