"""Opening files that stlgen reads or deletes so that a planted link, a FIFO or a device cannot turn it.

- :func:`read_regular`: a whole regular file, at most ``limit`` bytes, opened ``O_NONBLOCK`` (a FIFO never
  blocks ``open()``) and checked with ``fstat`` before any byte is read (a FIFO, ``/dev/zero`` or a folder is a
  named :class:`~stlgen.errors.OutputError`, never a hang or a read until memory runs out).
- :func:`open_inside`: a file of a folder, reached component by component with ``O_NOFOLLOW`` directory file
  descriptors (``openat``-style): a symbolic link anywhere below the folder is refused, so a path a record lists
  can never lead out of the folder.
- :func:`sha256_inside` and :func:`unlink_if_digest`: the digest of such a file, and its deletion only when its
  content is the one stlgen recorded (a foreign file is never deleted).
"""
from __future__ import annotations

import errno
import hashlib
import os
import stat
from pathlib import Path, PurePosixPath

from stlgen.errors import OutputError

__all__ = ["open_inside", "plain_rel", "read_regular", "sha256_fd", "sha256_inside", "unlink_if_digest"]

_BLOCK = 1 << 20


def describe_mode(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a folder"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | os.PathLike, what: str, *, nofollow: bool = False, dir_fd: int | None = None) -> int:
    """A read-only descriptor of the regular file ``path`` (``O_NONBLOCK``: a FIFO never blocks); else
    :class:`OutputError` naming ``what`` and the kind of file found."""
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | (os.O_NOFOLLOW if nofollow else 0)
    try:
        fd = os.open(path, flags, dir_fd=dir_fd)
    except OSError as err:
        if err.errno == errno.ELOOP and nofollow:
            raise OutputError(f"{what} is a symbolic link: refused (stlgen never follows a link inside a "
                              "result folder)") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{what} is {describe_mode(st.st_mode)}, not a regular file: refused")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(path: str | os.PathLike, limit: int, what: str | None = None, *, nofollow: bool = False) -> bytes:
    """The bytes of the regular file ``path``; :class:`OutputError` when it is a FIFO, device or folder, or
    larger than ``limit`` bytes (checked on its size before reading, and again while reading)."""
    name = what or str(path)
    fd = open_regular(path, name, nofollow=nofollow)
    with os.fdopen(fd, "rb") as fh:
        if os.fstat(fd).st_size > limit:
            raise OutputError(f"{name} is larger than the limit of {limit} bytes")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OutputError(f"{name} is larger than the limit of {limit} bytes")
    return data


def sha256_fd(fd: int) -> str:
    h = hashlib.sha256()
    while block := os.read(fd, _BLOCK):
        h.update(block)
    return h.hexdigest()


def plain_rel(rel: str) -> bool:
    """A relative path of plain names (no ``..``, no absolute part, no empty or ``.`` component)."""
    if not isinstance(rel, str) or not rel or "\x00" in rel or rel.startswith("/"):
        return False
    parts = PurePosixPath(rel).parts
    return bool(parts) and all(p not in ("", ".", "..") for p in parts) and "\\" not in rel


class _Inside:
    """The folder descriptor of ``rel``'s parent, opened component by component without following links."""

    def __init__(self, folder: Path, rel: str):
        if not plain_rel(rel):
            raise OutputError(f"{rel!r} is not a plain path inside {folder}")
        *dirs, self.name = PurePosixPath(rel).parts
        flags = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
        try:
            for d in dirs:
                try:
                    nxt = os.open(d, flags, dir_fd=fd)
                except OSError as err:
                    if err.errno in (errno.ELOOP, errno.ENOTDIR):
                        raise OutputError(f"{folder / rel}: {d} is a symbolic link or not a folder: refused "
                                          "(stlgen never follows a link inside a result folder)") from None
                    raise
                os.close(fd)
                fd = nxt
        except BaseException:
            os.close(fd)
            raise
        self.dir_fd = fd

    def __enter__(self) -> "_Inside":
        return self

    def __exit__(self, *exc) -> None:
        os.close(self.dir_fd)


def open_inside(folder: str | os.PathLike, rel: str) -> int:
    """A read-only descriptor of the regular file ``folder/rel``, no link followed below ``folder``."""
    folder = Path(folder)
    with _Inside(folder, rel) as parent:
        return open_regular(parent.name, str(folder / rel), nofollow=True, dir_fd=parent.dir_fd)


def sha256_inside(folder: str | os.PathLike, rel: str) -> str:
    fd = open_inside(folder, rel)
    try:
        return sha256_fd(fd)
    finally:
        os.close(fd)


def unlink_if_digest(folder: str | os.PathLike, rel: str, digest: str) -> bool:
    """Delete ``folder/rel`` only if it is a regular file below ``folder`` (no link followed) whose SHA-256 is
    ``digest``; True if it was deleted. Anything else (a link, another content, a folder) is kept."""
    folder = Path(folder)
    try:
        with _Inside(folder, rel) as parent:
            fd = open_regular(parent.name, str(folder / rel), nofollow=True, dir_fd=parent.dir_fd)
            try:
                same = sha256_fd(fd) == digest
                st = os.fstat(fd)
            finally:
                os.close(fd)
            now = os.stat(parent.name, dir_fd=parent.dir_fd, follow_symlinks=False)
            if not same or (now.st_ino, now.st_dev) != (st.st_ino, st.st_dev):
                return False
            os.unlink(parent.name, dir_fd=parent.dir_fd)
            return True
    except (OSError, OutputError):
        return False
