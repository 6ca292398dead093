"""Compiled objects shared between builds: a module whose sources are mostly unchanged compiles only the changed ones.

A worst-case campaign (:mod:`stlgen.montecarlo.worst_case`) builds one simulation per disturbance, and its members
differ only in the disturbance's file (``<name>_disturbance.c``); the simulation loop, the lane kernels (the largest
file) and every kernel file are the same. Each object file is an entry ``<root>/objects/<key>/`` of the build cache
(:mod:`stlgen.build.cache`): built in a temporary folder, sealed with the digest of its file under the cache's key,
and renamed into place whole. Its key is the SHA-256 of the source's name and text, the name and text of every
generated file it includes (directly or not, by ``#include "..."``), the compile flags and the compiler's identity.
A source that includes a quoted header the generated folder does not hold is never shared (the key could not cover
it). An object is taken only as a copy whose digest matches the sealed record: a planted, truncated or patched object
is discarded with a :class:`~stlgen.build.cache.CacheWarning` and compiled again. The cache is an economy, never a
condition: when an entry cannot be written (a full disk), the build goes on with the object it compiled.
"""
from __future__ import annotations

import hashlib
import posixpath
import re
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

from stlgen.build import cache
from stlgen.errors import BuildError, OutputError
from stlgen.files.atomic import sha256_file

__all__ = ["OBJECTS", "fetch", "include_closure", "object_key", "store"]

OBJECTS = "objects"          # the subfolder of the cache root that holds the object entries
_OBJECT_FILE = "object.o"
_INCLUDE = re.compile(r'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"', re.MULTILINE)


def include_closure(files: Mapping[str, str], rel: str) -> tuple[str, ...] | None:
    """The generated files that ``rel`` includes, directly or through others, sorted; ``None`` when one of its
    quoted includes is not a generated file."""
    seen: set[str] = set()
    todo = [rel]
    while todo:
        name = todo.pop()
        for included in _INCLUDE.findall(files[name]):
            path = posixpath.normpath(posixpath.join(posixpath.dirname(name), included))
            if path not in files:
                return None
            if path not in seen and path != rel:
                seen.add(path)
                todo.append(path)
    return tuple(sorted(seen))


def object_key(files: Mapping[str, str], rel: str, flags: Sequence[str], compiler: str) -> str | None:
    """The cache key of ``rel``'s object compiled with ``flags`` by ``compiler`` (its identity: version and what
    ``-march=native`` means), or ``None`` when the object is not shared (:func:`include_closure`)."""
    closure = include_closure(files, rel)
    if closure is None:
        return None
    digest = hashlib.sha256()
    for part in ("stlgen object 1", rel, files[rel], *(f"{n}\n{files[n]}" for n in closure), " ".join(flags), compiler):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()[:32]


def _name(key: str) -> str:
    return f"object {key}"


def fetch(root: Path, key: str, dest: Path) -> bool:
    """Copy the verified object of ``key`` to ``dest``; ``False`` (and nothing at ``dest``) when there is none or it
    fails verification (then discarded with a warning)."""
    entry = root / OBJECTS / key
    files, reason = cache.verify_record(root, entry, _name(key))
    if files is not None and set(files) != {_OBJECT_FILE}:
        reason = f"it holds {', '.join(sorted(files))}, not one object"
        files = None
    try:
        if files is not None:
            shutil.copyfile(entry / _OBJECT_FILE, dest)
            if sha256_file(dest) == files[_OBJECT_FILE]:
                return True
            reason = f"{_OBJECT_FILE} changed while it was copied"
    except (OSError, OutputError) as exc:
        reason = f"{_OBJECT_FILE} cannot be copied ({exc})"
    dest.unlink(missing_ok=True)
    if reason is not None:
        cache.rebuild_warning(entry, reason)
        cache.discard(root, entry)
    return False


def store(root: Path, key: str, obj: Path) -> None:
    """Publish a copy of the compiled ``obj`` as the entry of ``key`` (a concurrent build's valid entry wins)."""
    try:
        (root / OBJECTS).mkdir(mode=0o700, exist_ok=True)
        tmp = cache.new_folder(root, key)
    except OSError:
        return
    try:
        shutil.copyfile(obj, tmp / _OBJECT_FILE)
        cache.seal(root, tmp, _name(key))
        cache.publish(root, tmp, root / OBJECTS / key, _name(key))
    except (OSError, OutputError, BuildError):
        pass
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
