"""The user's private stlgen key: 32 random bytes, mode 0600, in the build cache folder (``cache.key``).

It seals the build cache's digest records (:mod:`stlgen.build.cache`) and the result records
(:mod:`stlgen.files.result_set`): a record stlgen did not write itself cannot make it load code or delete a file.
The key is created atomically (written whole into a temporary file, then ``link``-ed to its name), so two
processes that open a fresh cache at once both read the same complete key, never an empty one.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
from pathlib import Path

from stlgen.errors import BuildError, OutputError
from stlgen.files.atomic import temporary_name, unlink_quietly
from stlgen.files.safe_open import read_regular

__all__ = ["KEY_FILE", "cache_root", "secret_key", "seal"]

KEY_FILE = "cache.key"


def cache_root() -> Path:
    """``$STLGEN_CACHE``, else ``$XDG_CACHE_HOME/stlgen``, else ``~/.cache/stlgen``."""
    env = os.environ.get("STLGEN_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "stlgen"


def secret_key(root: Path) -> bytes:
    """The key in ``root`` (a private folder), created on first use; :class:`BuildError` when it is damaged or
    readable by others."""
    path = root / KEY_FILE
    if not os.path.lexists(path):
        tmp = temporary_name(path)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(os.urandom(32))
            try:
                os.link(tmp, path)  # publishes the complete key, or fails if another process published one
            except FileExistsError:
                pass
        finally:
            unlink_quietly(tmp)
    try:
        data = read_regular(path, 32, str(path), nofollow=True)
        mode = os.stat(path, follow_symlinks=False).st_mode
    except (OSError, OutputError) as err:
        raise BuildError(f"the cache key {path} cannot be read ({err}); delete it and the cache rebuilds") from None
    if len(data) != 32 or stat.S_IMODE(mode) & 0o077:
        raise BuildError(f"the cache key {path} is damaged or readable by others; delete it and the cache "
                         "rebuilds")
    return data


def seal(key: bytes, domain: str, body) -> str:
    """HMAC-SHA256 of the canonical JSON of ``body`` under ``key``, for ``domain`` ("cache", "record")."""
    text = json.dumps([domain, body], sort_keys=True, separators=(",", ":")).encode()
    return hmac.new(key, text, hashlib.sha256).hexdigest()


def record_key() -> bytes | None:
    """The key that seals result records, or None when the user's cache folder is not private (then no record
    is trusted, and nothing is deleted)."""
    root = cache_root()
    try:
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = root.stat()
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return None
        return secret_key(root)
    except (OSError, BuildError):
        return None
