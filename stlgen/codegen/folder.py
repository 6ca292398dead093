"""The generated-C folder: written whole or not at all, and never at the cost of a file stlgen did not write.

Rules (what ``stlgen generate --out DIR`` may overwrite):

- DIR does not exist, or is empty: the files are written into a hidden sibling folder that is renamed to DIR.
- DIR holds an stlgen ``manifest.json``: DIR is stlgen's. Only the files that manifest lists are replaced or
  removed; every other file (notes, data, sub-folders) is kept. A listed file whose content no longer matches
  the manifest's digest was edited by hand: refused unless ``force``.
- DIR holds anything else: refused, naming what is there, unless ``force``; with ``force`` the generated files
  are written into it (same-named files replaced), other files kept.

A new folder version is assembled beside DIR (kept files hard-linked into it) and exchanged with DIR in one
``renameat2(RENAME_EXCHANGE)`` call, so a reader sees the old folder or the new one, never none or a mix. Where
the exchange is not available the two renames are used and a later run restores the old folder if a kill came
between them. When DIR is the current folder or contains it, the files are replaced one by one (each atomically,
the manifest last), since renaming the folder a shell stands in would strand that shell.
"""
from __future__ import annotations

import ctypes
import errno
import glob
import json
import os
import shutil
from pathlib import Path
from typing import Mapping

from stlgen.errors import OutputError
from stlgen.files.atomic import atomic_write, check_output_dir, point, process_alive, sha256_file, temporary_name
from stlgen.files.lock import folder_lock

MANIFEST = "manifest.json"


def owned_files(target: Path) -> dict[str, str] | None:
    """The files stlgen's manifest in ``target`` lists (path -> SHA-256, the manifest itself with digest ""),
    or None when there is no stlgen manifest."""
    try:
        data = json.loads((target / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(data, dict) and str(data.get("generator", "")).startswith("stlgen")
            and isinstance(data.get("files"), dict)):
        return None
    files = {str(k): str(v) for k, v in data["files"].items() if _safe_rel(str(k))}
    files[MANIFEST] = ""
    return files


def _safe_rel(rel: str) -> bool:
    p = Path(rel)
    return bool(rel) and not p.is_absolute() and ".." not in p.parts


def _entries(target: Path) -> list[str]:
    out = []
    for root, dirs, files in os.walk(target):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            out.append(Path(os.path.relpath(os.path.join(root, name), target)).as_posix())
    return sorted(out)


def _plan(target: Path, files: Mapping[str, str], force: bool) -> tuple[list[str], list[str]]:
    """(files to keep, own files to drop) for writing ``files`` into the existing folder ``target``."""
    present = _entries(target)
    owned = owned_files(target)
    if owned is None:
        if present and not force:
            shown = ", ".join(present[:5]) + (f" and {len(present) - 5} more" if len(present) > 5 else "")
            raise OutputError(f"{target} is not empty and was not written by stlgen (no stlgen {MANIFEST}): it holds "
                              f"{shown}; choose an empty or new folder, or pass --force to add the generated files "
                              "(same-named files are replaced, the others kept)")
        owned = {}
    mine = [p for p in present if p in owned]
    edited = [p for p in mine if owned[p] and p != MANIFEST and sha256_file(target / p) != owned[p]]
    clash = [p for p in present if p not in owned and p in files]
    if not force and (edited or clash):
        what = ([f"{p} (edited since stlgen wrote it)" for p in edited]
                + [f"{p} (not written by stlgen)" for p in clash])
        raise OutputError(f"writing into {target} would overwrite " + ", ".join(what[:5])
                          + "; move them away or pass --force")
    keep = [p for p in present if p not in owned and p not in files] + _folders(target)
    drop = [p for p in mine if p not in files]
    return keep, drop


def _folders(target: Path) -> list[str]:
    """Every sub-folder of ``target`` (stlgen writes none), so that even an empty one is kept, as ``rel/``."""
    out = []
    for root, dirs, _files in os.walk(target):
        for d in dirs:
            if not os.path.islink(os.path.join(root, d)):
                out.append(Path(os.path.relpath(os.path.join(root, d), target)).as_posix() + "/")
    return out


def write_generated(files: Mapping[str, str], directory: str | os.PathLike, *, force: bool = False) -> Path:
    """Write the generated ``files`` (relative path -> text) into ``directory`` by the rules above."""
    target = Path(os.path.realpath(check_output_dir(directory)))  # a symlink to a folder: that folder is written
    for rel in files:
        if not _safe_rel(rel):
            raise OutputError(f"generated file name {rel!r} is not a plain relative path")
    with folder_lock(target, beside=True):  # one writer (the lock is beside: the folder itself is exchanged)
        return _write_locked(files, target, force)


def _write_locked(files: Mapping[str, str], target: Path, force: bool) -> Path:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _recover(target)
        if not target.exists():
            tmp = _assemble(target, files, keep=[])
            point("generate:before-rename")
            os.rename(tmp, target)
            return target
        if not target.is_dir():
            raise OutputError(f"--out {target} is a file; give a folder")
        planned = _inodes(target)
        keep, drop = _plan(target, files, force)
        cwd = Path.cwd().resolve()
        if cwd == target or target in cwd.parents:
            return _in_place(target, files, drop)
        point("generate:planned")
        tmp = _assemble(target, files, keep)
        shutil.copystat(target, tmp)
        point("generate:before-swap")
        planned.update(_merge_back(target, tmp, planned, move=False))  # what others wrote since the plan
        if not _exchange(tmp, target):
            old = temporary_name(target, "old")
            os.rename(target, old)
            point("generate:between-renames")
            os.rename(tmp, target)
            tmp = old
        point("generate:after-swap")
        _merge_back(tmp, target, planned, move=True)  # ... and in the instant before the exchange
        shutil.rmtree(tmp, ignore_errors=True)
    except OSError as err:
        raise OutputError(f"cannot write the generated files to {target}: {err.strerror or err}") from None
    return target


def _inodes(folder: Path) -> dict[str, tuple[int, int]]:
    """``{rel: (device, inode)}`` of every file and link in ``folder`` (links not followed)."""
    out = {}
    for rel in _entries(folder):
        try:
            st = os.lstat(folder / rel)
        except FileNotFoundError:
            continue
        out[rel] = (st.st_dev, st.st_ino)
    return out


def _merge_back(src: Path, dst: Path, planned: Mapping[str, tuple[int, int]], *, move: bool
                ) -> dict[str, tuple[int, int]]:
    """Carry into ``dst`` every file of ``src`` that another program wrote after the plan (a new name, or a new
    inode under a planned name): hard-linked (``move=False``, ``src`` still live) or moved. A file another
    program writes while stlgen generates is never lost; under a generated file's name it wins, and the next
    ``generate`` reports that file as edited. Returns the carried files' inodes."""
    carried = {}
    for rel, ident in _inodes(src).items():
        if planned.get(rel) == ident:
            continue
        s, d = src / rel, dst / rel
        if os.path.lexists(d) and os.path.isdir(d) and not os.path.islink(d):
            continue  # a folder of that name: left in src, never overwritten
        d.parent.mkdir(parents=True, exist_ok=True)
        if move:
            os.replace(s, d)
        else:
            if os.path.lexists(d):
                os.unlink(d)
            os.link(s, d, follow_symlinks=False)
        carried[rel] = ident
    return carried


def _assemble(target: Path, files: Mapping[str, str], keep: list[str]) -> Path:
    tmp = temporary_name(target)
    os.mkdir(tmp, 0o777)
    try:
        for rel, text in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text, encoding="utf-8")
        for rel in sorted(keep):
            src, dst = target / rel, tmp / rel
            if rel.endswith("/"):
                dst.mkdir(parents=True, exist_ok=True)
                shutil.copystat(src, dst)
                continue
            dst.parent.mkdir(parents=True, exist_ok=True)
            if src.is_symlink():
                os.symlink(os.readlink(src), dst)
                continue
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


def _in_place(target: Path, files: Mapping[str, str], drop: list[str]) -> Path:
    for rel in sorted(files, key=lambda r: r == MANIFEST):  # the manifest last
        atomic_write(target / rel, files[rel].encode("utf-8"))
    for rel in drop:
        try:
            os.unlink(target / rel)
        except FileNotFoundError:
            pass
    return target


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where that is not available."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _recover(target: Path) -> None:
    """Clean what a killed run left beside ``target``: its temporary folders are removed; an old version
    renamed away is put back if ``target`` is missing (the kill came between the two renames)."""
    parent = target.parent
    if not parent.is_dir():
        return
    for p in parent.glob(f".{glob.escape(target.name)}.*-*-*"):
        kind, _, rest = p.name[len(target.name) + 2:].partition("-")
        pid = rest.split("-", 1)[0]
        if kind not in ("tmp", "old") or not pid.isdigit() or (int(pid) != os.getpid() and process_alive(int(pid))):
            continue
        if kind == "old" and not target.exists():
            os.rename(p, target)
        elif p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
