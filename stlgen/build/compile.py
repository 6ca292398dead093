"""Build: compile generated C with gcc and wrap it with cffi into an extension module, in a verified cache.

The cache key is the generated code's content hash, the target, the compile flags, the compiler and the Python
ABI, so a changed problem never loads a stale module; the module name carries the key, so two problems (or two
versions of one) load side by side in one process. A build happens in a temporary folder that is sealed with the
digest of every file and renamed into the cache only when it is complete (:mod:`stlgen.build.cache`); an entry is
verified before its module is loaded, and one that fails is rebuilt with a warning.

Thread-safe (:mod:`stlgen.build.gcc` compiles in subprocesses); loading is serialised per module. What each target
compiles and declares: :mod:`stlgen.build.targets`.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from stlgen.build import cache
from stlgen.build.cache import cache_root
from stlgen.build.gcc import WRAPPER_FLAGS, BuildJob, compile_and_link
from stlgen.build.targets import target_parts
from stlgen.codegen.flags import FAST_FLAGS, STRICT_FLAGS
from stlgen.codegen.generate import GeneratedCode
from stlgen.errors import BuildError

__all__ = ["BuiltModule", "PROFILES", "build", "cache_root", "compiler_version"]

PROFILES = {"strict": STRICT_FLAGS, "fast": FAST_FLAGS}
#: the per-agent files and the deployment harness check with isfinite(), which -ffinite-math-only folds away, so
#: their fast builds keep NaN/Inf semantics. Not the simulation: its checks read the bits of the doubles, and
#: -fno-finite-math-only there would undefine __FAST_MATH__, which hides glibc's vector libm (libmvec) declarations
#: from the lane kernels and makes every exp, log, ... a scalar call (2.5x slower at N = 5000)
KEEP_NAN_CHECKS = ("-fno-finite-math-only",)
_LOADED: dict[str, ModuleType] = {}
_LOCK = threading.Lock()                    # guards _LOADED and _KEY_LOCKS
_KEY_LOCKS: dict[str, threading.Lock] = {}  # one build of a key at a time in this process


@dataclass(frozen=True, eq=False)
class BuiltModule:
    code: GeneratedCode
    target: str
    key: str
    path: Path
    module: ModuleType
    flags: tuple[str, ...]
    compile_seconds: float
    cached: bool

    @property
    def ffi(self):
        return self.module.ffi

    @property
    def lib(self):
        return self.module.lib


def _compiler() -> str:
    return os.environ.get("CC", "gcc")


@functools.lru_cache(maxsize=None)
def compiler_version(cc: str) -> str:
    """The first line of ``cc --version``; :class:`BuildError` when the compiler cannot be run."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True, timeout=60).stdout
        return out.splitlines()[0] if out else cc
    except (OSError, subprocess.SubprocessError) as exc:
        raise BuildError(f"C compiler {cc!r} is not usable: {exc}") from None


@functools.lru_cache(maxsize=None)
def native_target(cc: str) -> str:
    """What ``-march=native`` means for ``cc`` on this machine (its ``-march=`` and ``-mtune=`` resolution): part of
    the cache key of a build that uses it, so a cache shared by machines of other CPUs never loads code built for
    instructions this one lacks. Empty when the compiler does not say."""
    try:
        out = subprocess.run([cc, "-march=native", "-Q", "--help=target"], capture_output=True, text=True,
                             timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    found = [line.split() for line in out.splitlines() if line.strip().startswith(("-march=", "-mtune="))]
    return " ".join(" ".join(words) for words in found)


def build(code: GeneratedCode, *, target: str = "sim", profile: str = "strict",
          cache_dir: str | os.PathLike | None = None) -> BuiltModule:
    """Compile ``code`` (``target`` "sim": the simulation; "agents": the per-agent embedded functions; "deploy":
    the deployment harness with every agent's own file) and load it."""
    if profile not in PROFILES:
        raise BuildError(f"unknown compile profile {profile!r} (strict, fast)")
    sources, include, cdef = target_parts(code, target)
    flags = PROFILES[profile] + (KEEP_NAN_CHECKS if profile == "fast" and target != "sim" else ())
    cc = _compiler()
    version, native = compiler_version(cc), (native_target(cc) if "-march=native" in flags else "")
    key = hashlib.sha256("\0".join([
        code.content_hash, target, " ".join(flags), version, sys.implementation.cache_tag, native,
        sysconfig.get_config_var("EXT_SUFFIX") or "", "cffi-" + _cffi_version(), "wrapper " + " ".join(WRAPPER_FLAGS),
    ]).encode()).hexdigest()[:20]
    module_name = f"_stlgen_{code.cname[:40]}_{key}"
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    entry = root / key
    start = time.perf_counter()
    with _LOCK:
        key_lock = _KEY_LOCKS.setdefault(module_name, threading.Lock())
    with key_lock:
        try:
            job = BuildJob(root, code, target, tuple(sources), include, cdef, module_name, tuple(flags), cc,
                           version + "\0" + native)
            so, cached = _verified_entry(job, entry)
        except OSError as exc:  # a read-only or full disk, a vanished folder
            raise BuildError(f"cannot use the build cache {root}: {exc.strerror or exc}",
                             path=getattr(exc, "filename", None)) from None
        module = _LOADED.get(module_name) or _load(so, module_name)  # loaded once per process, after verifying
    return BuiltModule(code=code, target=target, key=key, path=entry, module=module, flags=tuple(flags),
                       compile_seconds=time.perf_counter() - start, cached=cached)


def _verified_entry(job: BuildJob, entry: Path) -> tuple[Path, bool]:
    """The module file of a verified cache entry (built first if missing or untrusted), and whether it was cached."""
    root, module_name = job.root, job.module_name
    cache.open_cache(root)
    so, reason = cache.verify_entry(root, entry, module_name)
    if so is not None:
        return so, True
    if reason is not None:
        cache.rebuild_warning(entry, reason)
        cache.discard(root, entry)
    _build_entry(job, entry)
    so, reason = cache.verify_entry(root, entry, module_name)
    if so is None:
        raise BuildError(f"the cache entry just built does not verify: {reason}", path=str(entry))
    return so, False


def _cffi_version() -> str:
    import cffi

    return cffi.__version__


def _build_entry(job: BuildJob, entry: Path) -> None:
    tmp = cache.new_folder(job.root, entry.name)
    try:
        compile_and_link(job, tmp)
        cache.seal(job.root, tmp, job.module_name)
        cache.publish(job.root, tmp, entry, job.module_name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _load(so: Path, module_name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(module_name, so)
    if spec is None or spec.loader is None:
        raise BuildError(f"cannot load the extension module {so}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with _LOCK:
        _LOADED[module_name] = module
    return module
