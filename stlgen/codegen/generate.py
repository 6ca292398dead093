"""C code generation: CasADi ``CodeGenerator`` for the kernels, jinja2 templates for everything around them.

``generate(laws) -> GeneratedCode`` renders, in memory and deterministically:

- ``kernel_<k>_<kind>.c/.h``: one CasADi-generated function per agent *structure* (numbers as parameter input);
- ``agent_<id>.c/.h``: per agent, the embedded controller (observer, task terms, input) that binds the agent's
  numbers (static const tables) to its structure's kernels, with the message layout documented in the header;
- ``<name>_sim.c/.h``: the whole fixed-step Runge-Kutta loop with message routing, table-driven (tables grow
  with N, code does not), for one run or a batch of runs in one call (:mod:`stlgen.codegen.sim_plan`);
- ``<name>_lanes.c/.h``: the simulation's structure-of-arrays kernels (:mod:`stlgen.codegen.lanes`), one per agent
  structure and phase, with the time functions apart;
- ``manifest.json``: content hash, versions, compile flags, sizes.

Nothing from a spec reaches the C text except through :func:`c_identifier` / :func:`c_comment` or as a number.
``write(code, directory)`` writes atomically and never deletes what stlgen did not write
(:mod:`stlgen.codegen.folder`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from stlgen import __version__
from stlgen.codegen.c_text import (
    _CASADI_VERSION,
    _environment,
    check_precision,
    preamble,
)
from stlgen.codegen.flags import FAST_FLAGS, STRICT_FLAGS, WARNING_FLAGS
from stlgen.codegen.folder import write_generated
from stlgen.codegen.kernels import KernelCode, _kernel_codes, _render_kernel
from stlgen.codegen.libm import LIBM_HEADER, libm_header_text, system_calls
from stlgen.codegen.protocol import design_hash_of_files
from stlgen.codegen.targets.agents import _render_agents
from stlgen.codegen.targets.deploy import render_harness
from stlgen.codegen.targets.sim import _disturbance, _render_sim, _routing_tables, _sim_sizes
from stlgen.errors import SpecError
from stlgen.laws.kernel import Kernel
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import Layout, make_layout
from stlgen.names import c_names, problem_c_name


@dataclass(frozen=True)
class GeneratedCode:
    """Generated files in memory, by relative path, and what the build and the simulation need to know."""

    name: str
    cname: str
    files: Mapping[str, str]
    manifest: Mapping
    content_hash: str
    sim_sources: tuple[str, ...]
    agent_sources: tuple[str, ...]
    sim_header: str
    agent_prefixes: Mapping[str, str]
    layout: Layout
    precision: str = "double"
    deploy_sources: tuple[str, ...] = ()
    deploy_header: str | None = None


def _agent_names(agents, cname: str) -> dict[str, str]:
    """Agent id -> C name fragment (:func:`stlgen.names.c_names`); ``agent_<c>.c`` never meets ``<cname>_sim.c``."""
    reserved = [cname[len("agent_"):] + "_sim"] if cname.casefold().startswith("agent_") else []
    return c_names(agents, reserved=reserved)


def generate(laws: SystemLaws, *, embedded: bool | None = None, precision: str = "double") -> GeneratedCode:
    """Render every file of the problem's generated code (deterministic, in memory).

    ``embedded``: also write the per-agent embedded files and the deployment harness (default: when the problem
    has at most 200 agents). ``precision``: ``double`` or ``single`` (``float`` end to end in the kernels and the
    agents' files; the table-driven Runge-Kutta simulation exists in double only, so single precision is run
    through the deployment harness, which links the agents' own files).
    """
    problem = laws.design.problem
    cname = problem_c_name(problem.name)
    env = _environment()
    pre = preamble(problem.name)
    if embedded is None:
        embedded = len(problem.agent_ids) <= 200
    aname = _agent_names(problem.agent_ids, cname)
    check_precision(precision)
    if precision == "single" and not embedded:
        raise SpecError("single precision needs the per-agent files (embedded); the simulation runs in double only")
    files: dict[str, str] = {LIBM_HEADER: libm_header_text()}
    kcodes = _kernel_codes(laws, cname)
    for key, kc in kcodes.items():
        kcodes[key] = _render_kernel(env, pre, kc, files, precision, cname)

    def kc_of(k: Kernel | None) -> KernelCode | None:
        return None if k is None else kcodes[k.key + k.kind]

    layout = make_layout(laws.design)
    routing = _routing_tables(laws, layout, cname)
    sizes = _sim_sizes(laws, layout, routing)
    kernel_headers: list[str] = []   # the simulation's: the lane kernels replace the structures' kernels there
    dctx, ddoc = _disturbance(problem, cname, env, pre, files, kernel_headers, precision)
    sim_sources: tuple[str, ...] = ()
    if precision == "double":
        sim_sources = _render_sim(env, pre, problem, cname, sizes, routing, dctx, ddoc, kernel_headers, files)
    prefixes: dict[str, str] = {}
    agent_sources: list[str] = []
    deploy_sources: tuple[str, ...] = ()
    if embedded:
        prefixes, agent_sources = _render_agents(env, pre, laws, cname, aname, kc_of, files, precision)

        deploy_sources = render_harness(env, pre, laws, cname, aname, prefixes, kc_of, dctx, ddoc, precision, files)
    kernel_sources = tuple(sorted(p for p in files if p.startswith("kernel_") and p.endswith(".c")))
    content_hash = _hash_files(files)
    layout = dataclasses.replace(layout, work=sizes["work"])
    manifest = _manifest(problem, cname, content_hash, sizes, kcodes, aname, prefixes, files)
    if precision != "double":
        manifest["precision"] = precision
    if prefixes:
        manifest["design_hash"] = design_hash_of_files(files, cname)
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return GeneratedCode(
        name=problem.name, cname=cname, files=files, manifest=manifest, content_hash=content_hash,
        sim_sources=sim_sources,
        agent_sources=tuple(agent_sources) + kernel_sources,
        sim_header=f"{cname}_sim.h", agent_prefixes=prefixes, layout=layout, precision=precision,
        deploy_sources=(deploy_sources + tuple(agent_sources) + kernel_sources) if deploy_sources else (),
        deploy_header=f"{cname}_deploy.h" if deploy_sources else None)


def _manifest(problem, cname: str, content_hash: str, sizes, kcodes, aname, prefixes, files) -> dict:
    return {
        "generator": f"stlgen {__version__}",
        "stlgen_version": __version__,
        "casadi_version": _CASADI_VERSION,
        "problem": problem.name,
        "c_name": cname,
        "content_hash": content_hash,
        "compile_flags": {"strict": list(STRICT_FLAGS), "fast": list(FAST_FLAGS), "warnings": list(WARNING_FLAGS)},
        # libm functions the C calls that stlgen_libm.h does not own: their bits depend on the machine's C library
        "system_libm_calls": sorted({name for path, text in files.items() if path.endswith(".c")
                                     for name in system_calls(text)}),
        "sizes": sizes,
        "kernels": [
            {"symbol": kc.symbol, "file": kc.file_stem, "kind": kc.kernel.kind, "parameters": kc.kernel.n_params,
             "agents": list(kc.users)}
            for kc in kcodes.values()
        ],
        "agents": {a: {"c_name": aname[a], "prefix": prefixes.get(a)} for a in problem.agent_ids},
        "files": {p: hashlib.sha256(t.encode()).hexdigest() for p, t in sorted(files.items())},
    }


def _hash_files(files: Mapping[str, str]) -> str:
    h = hashlib.sha256()
    for path in sorted(files):
        h.update(path.encode())
        h.update(b"\0")
        h.update(files[path].encode())
        h.update(b"\0")
    return h.hexdigest()


def write(code: GeneratedCode, directory: str | os.PathLike, *, force: bool = False) -> Path:
    """Write the generated files into ``directory``: whole or not at all, replacing only stlgen's own files
    (:mod:`stlgen.codegen.folder` states the rules; ``force`` writes into a folder stlgen did not create)."""

    return write_generated(code.files, directory, force=force)
