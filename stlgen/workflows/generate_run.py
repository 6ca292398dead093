"""``stlgen generate`` and ``stlgen build``: a spec's C code written to a folder (optionally with the agents'
firmware project and their resources measured on the board model), or generated and compiled into the build cache."""
from __future__ import annotations

from pathlib import Path

import click

from stlgen.codegen.generate import write
from stlgen.errors import OutputError, SpecError
from stlgen.files.atomic import check_output_dir
from stlgen.firmware.project import write_firmware
from stlgen.firmware.resources import attach_resources, format_table, missing_tools
from stlgen.pipeline import compile_problem


def generate_command(spec, out_dir: str | None, update: bool, embedded: bool | None, precision: str,
                     firmware_dir: str | None, board_name: str, resources: bool, force: bool, *, timings, load,
                     source_root: Path) -> None:
    """``stlgen generate``: write the C code of ``spec`` into ``out_dir`` (``update``: the golden generated/<name>
    of the checkout ``source_root``; else ./generated/<name>); print what was written and the timings."""
    if update and out_dir:
        raise OutputError("--update refreshes the golden files generated/<name> of the source tree; "
                          "it cannot be combined with --out")
    if update and precision != "double":
        raise SpecError("--update refreshes the golden double-precision files; use --out for single precision")
    if out_dir:
        check_output_dir(out_dir)
    tm = timings
    problem = tm.measure("load", load, spec)
    comp = compile_problem(problem, timings=tm, do_build=False, embedded=embedded, precision=precision)
    code = comp.code
    if resources and code.agent_prefixes and not update:
        if missing_tools():
            raise OutputError(f"--measure needs {', '.join(missing_tools())} (apt-get install -y gcc-arm-none-eabi "
                              "libnewlib-arm-none-eabi qemu-system-arm make)")
        code = attach_resources(comp.laws, code)
        click.echo(format_table(code.manifest["resources"]))
    target = Path(out_dir) if out_dir else golden_root(update, source_root) / code.cname
    write(code, target, force=force)
    click.echo(f"wrote {len(code.files)} files to {target} (content hash {code.content_hash[:16]})")
    if firmware_dir:
        click.echo(f"wrote the firmware project {write_firmware(comp.laws, code, firmware_dir, board_name)}")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))


def golden_root(update: bool, source_root: Path) -> Path:
    """``generated/`` of the source tree for ``--update`` (wherever the command runs), else ``./generated``."""
    if not update:
        return Path("generated")
    root = source_root
    if not ((root / "pyproject.toml").is_file() and (root / "generated").is_dir()):
        raise OutputError(f"--update refreshes the golden files of a source checkout, and {root} is not one "
                          "(no pyproject.toml and generated/ there); use --out DIR")
    return root / "generated"


def build_command(spec, profile: str, cache_dir: str | None, precision: str, *, timings, load) -> None:
    """``stlgen build``: generate and compile the simulation of ``spec``; print the module, its cache path and the
    timings."""
    tm = timings
    problem = tm.measure("load", load, spec)
    comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir, precision=precision)
    b = comp.built_module
    click.echo(f"module {b.module.__name__}")
    click.echo(f"cache {b.path} ({'cached' if b.cached else 'built'}, flags {' '.join(b.flags)})")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))
