"""One writer per output folder: an advisory lock held for the whole write.

:func:`folder_lock` takes ``fcntl.flock(LOCK_EX | LOCK_NB)`` on a lock file (``.stlgen.lock`` inside a result
folder; ``.stlgen.<name>.lock`` beside a generated-C folder, which is renamed as a whole) and writes the owner's
pid into it. A second stlgen on the same folder stops at once with an :class:`~stlgen.errors.OutputError`
"... is in use by pid N"; the kernel releases the lock when its owner exits, however it exits (a SIGKILL leaves
no stale lock, only an unlocked file that the next writer takes). The holder removes the file before it lets go;
a writer that locked a file removed meanwhile sees that its path names another file, and retries.
Within one process the lock is re-entrant (a ``demo`` holds its folder and writes through
``simulate``'s code).
"""
from __future__ import annotations

import errno
import fcntl
import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from stlgen.errors import OutputError

__all__ = ["LOCK_NAME", "folder_lock", "holds", "lock_path"]

LOCK_NAME = ".stlgen.lock"
_HELD: dict[str, tuple[int, int]] = {}  # lock path -> (fd, depth), this process
_GUARD = threading.Lock()


def lock_path(folder: Path, *, beside: bool = False) -> Path:
    return folder.parent / f".stlgen.{folder.name}.lock" if beside else folder / LOCK_NAME


def holds(folder: str | os.PathLike, *, beside: bool = False) -> bool:
    """Whether this process holds the lock of ``folder``."""
    return str(lock_path(Path(os.path.abspath(folder)), beside=beside)) in _HELD


def _owner(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "another process"


@contextmanager
def folder_lock(folder: str | os.PathLike, *, beside: bool = False, what: str = "--out") -> Iterator[Path]:
    """Hold the writer's lock of ``folder`` (created if needed) for the body of the ``with``."""
    folder = Path(os.path.abspath(folder))
    path = lock_path(folder, beside=beside)
    key = str(path)
    with _GUARD:
        if key in _HELD:
            fd, depth = _HELD[key]
            _HELD[key] = (fd, depth + 1)
        else:
            fd = _acquire(folder, path, what)
            _HELD[key] = (fd, 1)
    try:
        yield folder
    finally:
        with _GUARD:
            fd, depth = _HELD[key]
            if depth > 1:
                _HELD[key] = (fd, depth - 1)
            else:
                del _HELD[key]
                try:
                    os.unlink(path)  # while still held: a waiter that opened it retries on the new file
                except OSError:
                    pass
                os.close(fd)  # closing releases the flock


def _acquire(folder: Path, path: Path, what: str) -> int:
    for _ in range(100):
        fd = _open_lock(folder, path, what)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            owner = _owner(fd)
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(f"{what} {folder} is in use by {owner} (another stlgen is writing into it); wait "
                                  "for it to finish or choose another folder") from None
            raise OutputError(f"{what} {folder}: cannot lock {path}: {err.strerror or err}") from None
        try:
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # its holder removed it as we opened it: take the new one
            os.close(fd)
            continue
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # the lock holds without the pid; the message then says "another process"
        return fd
    raise OutputError(f"{what} {folder}: its lock file {path} keeps changing; is another stlgen looping on it?")


def _open_lock(folder: Path, path: Path, what: str) -> int:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0),
                       0o666)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise OutputError(f"{what} {folder}: its lock file {path.name} is a symbolic link: refused") from None
        raise OutputError(f"{what} {folder}: cannot create its lock file {path}: {err.strerror or err}") from None
