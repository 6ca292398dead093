"""Compiling and linking one build in its folder: every source with gcc (or its verified object from the cache,
:mod:`stlgen.build.objects`), the cffi wrapper, and the link of ``<module_name><EXT_SUFFIX>``.

Thread-safe: the compiler runs as a subprocess with ``cwd=`` and captured pipes (nothing changes the process's
working directory or file descriptors); cffi only writes the wrapper's C source, under a lock (its C parser is
shared by the process). A compiler failure raises :class:`BuildError` with the compiler's output and the failing
file.
"""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from stlgen.build import objects
from stlgen.codegen.generate import GeneratedCode
from stlgen.errors import BuildError

__all__ = ["WRAPPER_FLAGS", "BuildJob", "compile_and_link", "run"]

WRAPPER_FLAGS = ("-O1", "-g0", "-fPIC", "-fno-strict-aliasing", "-fwrapv", "-DNDEBUG")
_CFFI_LOCK = threading.Lock()               # cffi's C parser is one object per process


@dataclass(frozen=True)
class BuildJob:
    """One build: what it compiles (``sources`` of ``code`` for ``target``), the wrapper's ``include`` and ``cdef``,
    the module's name, the flags, the compiler ``cc`` and its identity ``compiler`` (version and what
    ``-march=native`` means), and the cache ``root`` that holds the shared objects."""

    root: Path
    code: GeneratedCode
    target: str
    sources: tuple[str, ...]
    include: str
    cdef: str
    module_name: str
    flags: tuple[str, ...]
    cc: str
    compiler: str


def run(cmd: list[str], cwd: Path, what: str, path: Path) -> None:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    except OSError as exc:
        raise BuildError(f"could not run {cmd[0]!r} for {what}: {exc.strerror or exc}", path=str(path)) from None
    if proc.returncode != 0:
        raise BuildError(f"{cmd[0]} failed on {what} (exit {proc.returncode}): {' '.join(cmd)}",
                         output=proc.stdout + proc.stderr, path=str(path))


def python_includes() -> list[str]:
    paths = sysconfig.get_paths()
    dirs = list(dict.fromkeys(p for p in (paths.get("include"), paths.get("platinclude")) if p))
    if not any((Path(d) / "Python.h").is_file() for d in dirs):
        raise BuildError(f"Python's C headers (Python.h) are not installed (looked in {', '.join(dirs)}); install "
                         "the python3-dev package of this Python")
    return dirs


def compile_and_link(job: BuildJob, tmp: Path) -> None:
    """Compile the sources (or take their verified objects from the cache) and the cffi wrapper in ``tmp``, and link
    ``<module_name><EXT_SUFFIX>`` there."""
    import cffi
    from cffi.recompiler import recompile

    code, cc, flags, module_name = job.code, job.cc, job.flags, job.module_name
    src = tmp / "src"
    src.mkdir()
    for rel, text in code.files.items():
        (src / rel).write_text(text, encoding="utf-8")

    object_flags = (*flags, "-fPIC")    # the compile command's flags are the object key's: one tuple for both

    def compile_one(rel: str) -> str:
        obj = f"{Path(rel).stem}.o"
        key = objects.object_key(code.files, rel, object_flags, job.compiler)
        if key is not None and objects.fetch(job.root, key, tmp / obj):
            return obj
        run([cc, *object_flags, "-c", f"src/{rel}", "-o", obj], tmp, rel, src / rel)
        if key is not None:
            objects.store(job.root, key, tmp / obj)
        return obj

    with ThreadPoolExecutor(max_workers=max(1, min(len(job.sources), os.cpu_count() or 1))) as pool:
        objs = list(pool.map(compile_one, job.sources))
    wrapper = f"{module_name}.c"
    with _CFFI_LOCK:
        ffi = cffi.FFI()
        ffi.cdef(job.cdef)
        recompile(ffi, module_name, job.include, c_file=str(tmp / wrapper), call_c_compiler=False,
                  uses_ffiplatform=False, compiler_verbose=False)
    includes = [f"-I{d}" for d in python_includes()]
    run([cc, *WRAPPER_FLAGS, *includes, "-Isrc", "-c", wrapper, "-o", f"{module_name}.o"], tmp,
         f"the cffi wrapper of the {job.target} target", tmp / wrapper)
    shared = ["-bundle", "-undefined", "dynamic_lookup"] if sys.platform == "darwin" else ["-shared"]
    so = module_name + (sysconfig.get_config_var("EXT_SUFFIX") or ".so")
    run([cc, *shared, "-o", so, f"{module_name}.o", *objs, "-lm"], tmp, f"linking {so}", tmp / so)
    for obj in [*objs, f"{module_name}.o"]:
        (tmp / obj).unlink()
