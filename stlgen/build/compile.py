"""Build: compile generated C with gcc and wrap it with cffi into an extension module, in a verified cache.

The cache key is the generated code's content hash, the target, the compile flags, the compiler and the Python
ABI, so a changed problem never loads a stale module; the module name carries the key, so two problems (or two
versions of one) load side by side in one process. A build happens in a temporary folder that is sealed with the
digest of every file and renamed into the cache only when it is complete (:mod:`stlgen.build.cache`); an entry is
verified before its module is loaded, and one that fails is rebuilt with a warning.

Thread-safe: the compiler runs as a subprocess with ``cwd=`` and captured pipes (nothing changes the process's
working directory or file descriptors); cffi only writes the wrapper's C source (under a lock: its C parser is
shared by the process); loading is serialised per module. A compiler failure raises :class:`BuildError` with the
compiler's output and the failing file.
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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from stlgen.build import cache, objects
from stlgen.build.cache import cache_root
from stlgen.codegen.c_text import REAL_TYPES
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
WRAPPER_FLAGS = ("-O1", "-g0", "-fPIC", "-fno-strict-aliasing", "-fwrapv", "-DNDEBUG")
_LOADED: dict[str, ModuleType] = {}
_LOCK = threading.Lock()                    # guards _LOADED and _KEY_LOCKS
_KEY_LOCKS: dict[str, threading.Lock] = {}  # one build of a key at a time in this process
_CFFI_LOCK = threading.Lock()               # cffi's C parser is one object per process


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


def sim_cdef(code: GeneratedCode) -> str:
    p = code.cname
    return f"""
typedef struct {{ int status; long step; double t; int agent; int index; double value; long saved; }} {p}_outcome;
int {p}_simulate(double dt, long steps, long save_every, int method, unsigned long long seed,
                 const double *z0, double *t_out, double *z_out, double *u_out, double *w_out,
                 double *diag_out, double *obs_out, const double *observer_p, const double *task_p,
                 double *work, {p}_outcome *outcome);
int {p}_rhs(double t, const double *z, const double *w, double *dz, double *u, double *diag,
            double *obs, const double *observer_p, const double *task_p, double *work, {p}_outcome *outcome);
void {p}_disturbance(double t, long step, double dt, unsigned long long seed, double *w);
int {p}_simulate_batch(long runs, double dt, long steps, long save_every, int method,
                       const unsigned long long *seeds, const double *z0, double *t_out, double *z_out,
                       double *u_out, double *w_out, double *diag_out, double *obs_out,
                       const double *observer_p, const double *task_p, double *work, {p}_outcome *outcomes);
long {p}_batch_work_size(long runs);
"""


def agents_cdef(code: GeneratedCode) -> str:
    """The pure per-agent functions (observer, task terms, input) in the code's precision."""

    r = REAL_TYPES[code.precision]
    lines = []
    for agent, prefix in code.agent_prefixes.items():
        h = code.files[f"agent_{code.manifest['agents'][agent]['c_name']}.h"]
        if f"{prefix}_observer(" in h:
            lines.append(f"int {prefix}_observer({r} t, const {r} *xhat, const {r} *peer_estimates, "
                         f"const {r} *relayed_states, const {r} *observer_p, {r} *xhat_dot, {r} *observer_error);")
        if f"{prefix}_task_terms(" in h:
            lines.append(f"int {prefix}_task_terms({r} t, const {r} *x_own, const {r} *x_neighbors, "
                         f"const {r} *xhat, const {r} *task_p, {r} *terms, {r} *diagnostics);")
        lines.append(f"int {prefix}_input(const {r} *x_own, const {r} *terms_in, {r} *u);")
    return "\n".join(lines)


def deploy_cdef(code: GeneratedCode) -> str:
    p = code.cname
    return f"""
typedef struct {{ int status; long step; double t; int agent; int index; double value; long saved;
    double max_age; long sent; long lost; long delivered; long stale; long refused; }} {p}_deploy_outcome;
typedef struct {{ long exchange_every; int delay_kind; int loss_kind; unsigned long long seed; long slots;
    const double *link_delay; const double *link_loss; const long *link_burst; const double *clock_offsets;
    double stale_periods; }} {p}_network;
int {p}_deploy(double dt, long periods, long period_steps, long save_every, unsigned long long seed,
               const double *z0, const double *observer_p, const double *task_p, const {p}_network *net,
               double *t_out, double *z_out, double *u_out, double *w_out, double *diag_out, double *obs_out,
               {p}_deploy_outcome *outcome);
typedef struct {{ int kind; int agent; long period; long count; }} {p}_deploy_fault;
int {p}_deploy_faults(double dt, long periods, long period_steps, long save_every, unsigned long long seed,
               const double *z0, const double *observer_p, const double *task_p, const {p}_network *net, double *t_out,
               double *z_out, double *u_out, double *w_out, double *diag_out, double *obs_out,
               {p}_deploy_outcome *outcome, const {p}_deploy_fault *faults, int n_faults, long *counts);
"""


def _target(code: GeneratedCode, target: str):
    if target == "sim":
        if not code.sim_sources:
            raise BuildError(f"the {code.precision}-precision code has no Runge-Kutta simulation (double only); "
                             "build the deployment harness (target 'deploy') instead")
        return code.sim_sources, f'#include "{code.sim_header}"\n', sim_cdef(code)
    if target == "deploy":
        if not code.deploy_sources:
            raise BuildError("the generated code has no deployment harness (generated with embedded=False)")
        return code.deploy_sources, f'#include "{code.deploy_header}"\n', deploy_cdef(code)
    if target == "agents":
        if not code.agent_prefixes:
            raise BuildError("the generated code has no per-agent files (generated with embedded=False)")
        headers = [p for p in sorted(code.files) if p.startswith("agent_") and p.endswith(".h")]
        include = "".join(f'#include "{p}"\n' for p in headers)
        return code.agent_sources, include, agents_cdef(code)
    raise BuildError(f"unknown build target {target!r}")


def build(code: GeneratedCode, *, target: str = "sim", profile: str = "strict",
          cache_dir: str | os.PathLike | None = None) -> BuiltModule:
    """Compile ``code`` (``target`` "sim": the simulation; "agents": the per-agent embedded functions; "deploy":
    the deployment harness with every agent's own file) and load it."""
    if profile not in PROFILES:
        raise BuildError(f"unknown compile profile {profile!r} (strict, fast)")
    sources, include, cdef = _target(code, target)
    flags = PROFILES[profile] + (KEEP_NAN_CHECKS if profile == "fast" and target != "sim" else ())
    cc = _compiler()
    native = native_target(cc) if "-march=native" in flags else ""
    key = hashlib.sha256("\0".join([
        code.content_hash, target, " ".join(flags), compiler_version(cc), sys.implementation.cache_tag, native,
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
            so, cached = _verified_entry(root, entry, code, sources, include, cdef, module_name, flags, cc, target,
                                         compiler_version(cc) + "\0" + native)
        except OSError as exc:  # a read-only or full disk, a vanished folder
            raise BuildError(f"cannot use the build cache {root}: {exc.strerror or exc}",
                             path=getattr(exc, "filename", None)) from None
        module = _LOADED.get(module_name) or _load(so, module_name)  # loaded once per process, after verifying
    return BuiltModule(code=code, target=target, key=key, path=entry, module=module, flags=tuple(flags),
                       compile_seconds=time.perf_counter() - start, cached=cached)


def _verified_entry(root, entry, code, sources, include, cdef, module_name, flags, cc, target,
                    compiler) -> tuple[Path, bool]:
    """The module file of a verified cache entry (built first if missing or untrusted), and whether it was cached."""
    cache.open_cache(root)
    so, reason = cache.verify_entry(root, entry, module_name)
    if so is not None:
        return so, True
    if reason is not None:
        cache.rebuild_warning(entry, reason)
        cache.discard(root, entry)
    _build_entry(root, entry, code, sources, include, cdef, module_name, flags, cc, target, compiler)
    so, reason = cache.verify_entry(root, entry, module_name)
    if so is None:
        raise BuildError(f"the cache entry just built does not verify: {reason}", path=str(entry))
    return so, False


def _cffi_version() -> str:
    import cffi

    return cffi.__version__


def _build_entry(root, entry, code, sources, include, cdef, module_name, flags, cc, target, compiler) -> None:
    tmp = cache.new_folder(root, entry.name)
    try:
        _build_into(root, tmp, code, sources, include, cdef, module_name, flags, cc, target, compiler)
        cache.seal(root, tmp, module_name)
        cache.publish(root, tmp, entry, module_name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _run(cmd: list[str], cwd: Path, what: str, path: Path) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    except OSError as exc:
        raise BuildError(f"could not run {cmd[0]!r} for {what}: {exc.strerror or exc}", path=str(path)) from None
    if proc.returncode != 0:
        raise BuildError(f"{cmd[0]} failed on {what} (exit {proc.returncode}): {' '.join(cmd)}",
                         output=proc.stdout + proc.stderr, path=str(path))


def _python_includes() -> list[str]:
    paths = sysconfig.get_paths()
    dirs = list(dict.fromkeys(p for p in (paths.get("include"), paths.get("platinclude")) if p))
    if not any((Path(d) / "Python.h").is_file() for d in dirs):
        raise BuildError(f"Python's C headers (Python.h) are not installed (looked in {', '.join(dirs)}); install "
                         "the python3-dev package of this Python")
    return dirs


def _build_into(root: Path, tmp: Path, code: GeneratedCode, sources, include, cdef, module_name, flags, cc, target,
                compiler: str) -> None:
    """Compile the sources (or take their verified objects from the cache, :mod:`stlgen.build.objects`) and the cffi
    wrapper in ``tmp``, and link ``<module_name><EXT_SUFFIX>``."""
    import cffi
    from cffi.recompiler import recompile

    src = tmp / "src"
    src.mkdir()
    for rel, text in code.files.items():
        (src / rel).write_text(text, encoding="utf-8")

    def compile_one(rel: str) -> str:
        obj = f"{Path(rel).stem}.o"
        key = objects.object_key(code.files, rel, (*flags, "-fPIC"), compiler)
        if key is not None and objects.fetch(root, key, tmp / obj):
            return obj
        _run([cc, *flags, "-fPIC", "-c", f"src/{rel}", "-o", obj], tmp, rel, src / rel)
        if key is not None:
            objects.store(root, key, tmp / obj)
        return obj

    with ThreadPoolExecutor(max_workers=max(1, min(len(sources), os.cpu_count() or 1))) as pool:
        objs = list(pool.map(compile_one, sources))
    wrapper = f"{module_name}.c"
    with _CFFI_LOCK:
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        recompile(ffi, module_name, include, c_file=str(tmp / wrapper), call_c_compiler=False,
                  uses_ffiplatform=False, compiler_verbose=False)
    includes = [f"-I{d}" for d in _python_includes()]
    _run([cc, *WRAPPER_FLAGS, *includes, "-Isrc", "-c", wrapper, "-o", f"{module_name}.o"], tmp,
         f"the cffi wrapper of the {target} target", tmp / wrapper)
    shared = ["-bundle", "-undefined", "dynamic_lookup"] if sys.platform == "darwin" else ["-shared"]
    so = module_name + (sysconfig.get_config_var("EXT_SUFFIX") or ".so")
    _run([cc, *shared, "-o", so, f"{module_name}.o", *objs, "-lm"], tmp, f"linking {so}", tmp / so)
    for obj in [*objs, f"{module_name}.o"]:
        (tmp / obj).unlink()


def _load(so: Path, module_name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(module_name, so)
    if spec is None or spec.loader is None:
        raise BuildError(f"cannot load the extension module {so}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with _LOCK:
        _LOADED[module_name] = module
    return module
