"""Build: compile generated C with gcc and wrap it with cffi into an extension module, in a content-addressed cache.

The cache key is the generated code's content hash, the target, the compile flags, the compiler and the Python
ABI, so a changed problem never loads a stale module; the module name carries the key, so two problems (or two
versions of one) load side by side in one process. A build happens in a temporary directory that is renamed
into the cache only when it is complete: an interrupted or failed build leaves nothing a later run would trust.
A compiler failure raises :class:`BuildError` with the compiler's output and the failing file.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from .codegen import FAST_FLAGS, STRICT_FLAGS, GeneratedCode
from .errors import BuildError

PROFILES = {"strict": STRICT_FLAGS, "fast": FAST_FLAGS}
_LOADED: dict[str, ModuleType] = {}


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


def cache_root() -> Path:
    env = os.environ.get("STLGEN_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "stlgen"


def _compiler() -> str:
    return os.environ.get("CC", "gcc")


def _compiler_version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
        return out.splitlines()[0] if out else cc
    except (OSError, subprocess.CalledProcessError) as exc:
        raise BuildError(f"C compiler {cc!r} is not usable: {exc}") from exc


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
    lines = []
    for agent, prefix in code.agent_prefixes.items():
        h = code.files[f"agent_{code.manifest['agents'][agent]['c_name']}.h"]
        if f"{prefix}_observer(" in h:
            lines.append(f"int {prefix}_observer(double t, const double *xhat, const double *peer_estimates, "
                         "const double *relayed_states, double *xhat_dot, double *observer_error, double *work);")
        if f"{prefix}_task_terms(" in h:
            lines.append(f"int {prefix}_task_terms(double t, const double *x_own, const double *x_neighbors, "
                         "const double *xhat, double *terms, double *diagnostics, double *work);")
        lines.append(f"int {prefix}_input(const double *x_own, const double *terms_in, double *u, double *work);")
    return "\n".join(lines)


def build(code: GeneratedCode, *, target: str = "sim", profile: str = "strict",
          cache_dir: str | os.PathLike | None = None) -> BuiltModule:
    """Compile ``code`` (``target`` "sim": the simulation; "agents": the per-agent embedded functions) and load it."""
    if profile not in PROFILES:
        raise BuildError(f"unknown compile profile {profile!r} (strict, fast)")
    if target == "sim":
        sources, header, cdef = code.sim_sources, code.sim_header, sim_cdef(code)
    elif target == "agents":
        if not code.agent_prefixes:
            raise BuildError("the generated code has no per-agent files (generated with embedded=False)")
        sources = code.agent_sources
        header = None
        cdef = agents_cdef(code)
    else:
        raise BuildError(f"unknown build target {target!r}")
    flags = PROFILES[profile]
    cc = _compiler()
    key = hashlib.sha256("\0".join([
        code.content_hash, target, " ".join(flags), _compiler_version(cc), sys.implementation.cache_tag,
        sysconfig.get_config_var("EXT_SUFFIX") or "", "cffi-" + _cffi_version(),
    ]).encode()).hexdigest()[:20]
    module_name = f"_stlgen_{code.cname[:40]}_{key}"
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    entry = root / key
    start = time.perf_counter()
    cached = _complete(entry, module_name)
    if not cached:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"tmp-{key}-", dir=root))
        try:
            _build_into(tmp, code, sources, header, cdef, module_name, flags, cc, target)
            (tmp / "COMPLETE").write_text(module_name + "\n")
            try:
                os.rename(tmp, entry)
            except OSError:
                if not _complete(entry, module_name):  # a concurrent build won the race only if it completed
                    shutil.rmtree(entry, ignore_errors=True)
                    os.rename(tmp, entry)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    seconds = time.perf_counter() - start
    module = _load(entry, module_name)
    return BuiltModule(code=code, target=target, key=key, path=entry, module=module, flags=tuple(flags),
                       compile_seconds=seconds, cached=cached)


def _cffi_version() -> str:
    import cffi

    return cffi.__version__


def _so_path(entry: Path, module_name: str) -> Path | None:
    for p in entry.glob(f"{module_name}*.so"):
        return p
    return None


def _complete(entry: Path, module_name: str) -> bool:
    marker = entry / "COMPLETE"
    return marker.is_file() and marker.read_text().strip() == module_name and _so_path(entry, module_name) is not None


def _build_into(tmp: Path, code: GeneratedCode, sources, header, cdef, module_name, flags, cc, target) -> None:
    import cffi

    src = tmp / "src"
    src.mkdir()
    for rel, text in code.files.items():
        (src / rel).write_text(text, encoding="utf-8")
    objs = []

    def compile_one(rel: str) -> Path:
        obj = tmp / (Path(rel).stem + ".o")
        cmd = [cc, *flags, "-fPIC", "-c", str(src / rel), "-o", str(obj)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"{cc} failed on {rel} (exit {proc.returncode}): {' '.join(cmd)}",
                             output=proc.stdout + proc.stderr, path=str(src / rel))
        return obj

    with ThreadPoolExecutor(max_workers=max(1, min(len(sources), os.cpu_count() or 1))) as pool:
        objs = list(pool.map(compile_one, sources))
    ffi = cffi.FFI()
    ffi.cdef(cdef)
    if header is not None:
        include = f'#include "{header}"\n'
    else:
        include = "".join(f'#include "{p}"\n' for p in sorted(code.files) if p.startswith("agent_") and p.endswith(".h"))
    ffi.set_source(module_name, include, include_dirs=[str(src)], extra_objects=[str(o) for o in objs],
                   extra_compile_args=["-g0", "-O1"], libraries=["m"])
    log = tmp / "cffi.log"
    try:
        with open(log, "w") as fh:
            fd = os.dup(2)
            os.dup2(fh.fileno(), 2)
            try:
                ffi.compile(tmpdir=str(tmp), verbose=False)
            finally:
                os.dup2(fd, 2)
                os.close(fd)
    except Exception as exc:  # cffi / setuptools report compiler errors as several exception types
        raise BuildError(f"cffi could not build the {target} wrapper: {exc}", output=log.read_text(),
                         path=str(tmp)) from exc
    so = _so_path(tmp, module_name)
    if so is None:
        raise BuildError("cffi reported success but produced no extension module", path=str(tmp))


def _load(entry: Path, module_name: str) -> ModuleType:
    if module_name in _LOADED:
        return _LOADED[module_name]
    so = _so_path(entry, module_name)
    if so is None:
        raise BuildError(f"cache entry {entry} has no module {module_name}")
    spec = importlib.util.spec_from_file_location(module_name, so)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _LOADED[module_name] = module
    return module
