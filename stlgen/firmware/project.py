"""A firmware project for a Cortex-M board (``stlgen generate SPEC --firmware DIR --board NAME``): per agent its
own file, the kernels it names, ``main_<id>.c`` (the SysTick tick running the message protocol of agent_<id>.h:
start-up rounds, then collect, step, apply, pack, send) and ``hooks_<id>.c/.h`` (sensor, actuator, radio: the
board's); the board layer (``startup_cortex_m.c``: vector table, Reset_Handler with the FPU enabled, .data/.bss;
``<board>.ld``; ``board_<board>.c``: console, SysTick, a counter) and a Makefile. For a board with a machine
model (mps2-an386), also ``loop.c``: every agent and the plants in one image, the closed loop on the model."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from stlgen.codegen.c_text import REAL_TYPES, _environment, c_comment, c_number, preamble, to_single
from stlgen.codegen.generate import GeneratedCode, write
from stlgen.codegen.libm import LIBM_HEADER
from stlgen.codegen.protocol import FAULTS, SENSOR_LIMIT
from stlgen.codegen.targets.deploy import harness_agents
from stlgen.codegen.targets.sim import _disturbance
from stlgen.firmware.board import Board
from stlgen.firmware.board import board as board_named
from stlgen.laws.kernels import SystemLaws
from stlgen.laws.layout import initial_state

#: libm functions newlib wraps for errno, whose IEEE-754 core ``__ieee754_<name>`` the no-errno build calls
NO_ERRNO_FUNCTIONS = ("exp", "expf", "log", "logf", "pow", "powf", "sqrt", "sqrtf", "atan2", "atan2f", "acos",
                      "acosf", "asin", "asinf", "sinh", "sinhf", "cosh", "coshf")


def agent_kernel_files(code: GeneratedCode, c_name: str) -> list[str]:
    """The kernel sources one agent's file includes."""
    text = code.files[f"agent_{c_name}.c"]
    return sorted(p[:-2] + ".c" for p in code.files
                  if p.startswith("kernel_") and p.endswith(".h") and f'#include "{p}"' in text)


def _plant_kernels(code: GeneratedCode) -> dict[str, dict]:
    """Agent id -> its plant kernel's manifest entry."""
    return {a: k for k in code.manifest["kernels"] if k["kind"] == "plant" for a in k["agents"]}


def firmware_files(laws: SystemLaws, code: GeneratedCode, board_name: str = "generic-cortex-m4f") -> dict[str, str]:
    if not code.agent_prefixes:
        raise ValueError("the generated code has no per-agent files (generated with embedded=False)")
    board = board_named(board_name)
    problem = laws.design.problem
    env = _environment()
    pre = preamble(problem.name)
    real = REAL_TYPES[code.precision]
    post = to_single if code.precision == "single" else (lambda text: text)
    period = problem.simulation.dt
    reload = board.reload(period)
    an = laws.design.analysis
    files = {p: t for p, t in code.files.items()
             if p.startswith(("agent_", "kernel_", f"{code.cname}_protocol")) or p == LIBM_HEADER}
    agents = []
    common = {"preamble": pre, "board": board, "R": real, "problem_display": c_comment(problem.name)}
    for a, prefix in code.agent_prefixes.items():
        c_name = code.manifest["agents"][a]["c_name"]
        ctx = {"display": c_comment(a), "prefix": prefix, "macro": prefix.upper(), "header": f"agent_{c_name}.h",
               "c_name": c_name, "n": problem.agent(a).n, "m": problem.agent(a).m, "cprefix": code.cname,
               "comm_display": ", ".join(c_comment(b) for b in an.comm_neighbours_excl(a)) or "none"}
        files[f"main_{c_name}.c"] = post(env.get_template("firmware_main.c.j2").render(
            **common, a=ctx, rate_hz=f"{1.0 / period:g}", period=f"{period:g}", period_literal=c_number(period),
            reload=reload))
        files[f"hooks_{c_name}.h"] = post(env.get_template("firmware_hooks.h.j2").render(**common, a=ctx))
        files[f"hooks_{c_name}.c"] = post(env.get_template("firmware_hooks.c.j2").render(**common, a=ctx))
        agents.append({"c_name": c_name, "kernels": [k for k in agent_kernel_files(code, c_name) if "_plant" not in k]})
    files.update(_board_files(env, common, board))
    plants = sorted({k["file"] + ".c" for k in _plant_kernels(code).values()})
    if board.qemu_machine:
        files.update(_loop_files(env, common, laws, code, reload, plants))
    kernels = sorted({k for g in agents for k in g["kernels"]})
    files["stlgen_no_errno.h"] = env.get_template("firmware_libm.h.j2").render(functions=NO_ERRNO_FUNCTIONS)
    files["Makefile"] = env.get_template("firmware.mk.j2").render(
        problem_display=c_comment(problem.name), agents=agents, kernels=kernels, precision=code.precision,
        board=board, plant_kernels=[p for p in plants if p not in kernels])
    return files


def _board_files(env, common: dict, board: Board) -> dict[str, str]:
    return {
        "board.h": env.get_template("firmware_board.h.j2").render(**common),
        f"board_{board.c_name}.c": env.get_template("firmware_board.c.j2").render(**common),
        "startup_cortex_m.c": env.get_template("firmware_board_startup.c.j2").render(**common),
        f"{board.c_name}.ld": env.get_template("firmware_board.ld.j2").render(**common),
    }


def _loop_files(env, common: dict, laws: SystemLaws, code: GeneratedCode, reload: int,
                plants: list[str]) -> dict[str, str]:
    """loop.c (the closed loop of every agent and the plants on the board model) and the disturbance kernel
    it may need."""
    problem = laws.design.problem
    aname = {a: code.manifest["agents"][a]["c_name"] for a in problem.agent_ids}
    plant = _plant_kernels(code)
    agents = harness_agents(laws, aname, code.agent_prefixes, lambda al: plant[al.agent]["symbol"])
    for g in agents:
        g["c_name"] = aname[problem.agent_ids[g["k"]]]
        g["display"] = c_comment(problem.agent_ids[g["k"]])
        receivers = [r for r in agents if g["k"] in r["senders"]]
        g["receivers"] = [{"k": r["k"], "prefix": r["prefix"]} for r in receivers]
        g["receivers_display"] = ", ".join(c_comment(problem.agent_ids[r["k"]]) for r in receivers) or "no one"
    extra: dict[str, str] = {}
    headers: list[str] = []
    dctx, ddoc = _disturbance(problem, code.cname, env, common["preamble"], extra, headers, code.precision)
    lay = code.layout
    text = env.get_template("firmware_loop.c.j2").render(
        **common, prefix=code.cname, agents=agents, sizes={"n_x": lay.n_x, "n_u": lay.n_u},
        kernel_headers=sorted({p[:-2] + ".h" for p in plants} | set(headers)), precision=code.precision,
        max_n=max(g["n"] for g in agents), max_m=max(max(g["m"] for g in agents), 1), disturbance=dctx,
        disturbance_doc=ddoc, faults=FAULTS, periods=int(round(problem.simulation.t_end / problem.simulation.dt)),
        period_literal=c_number(problem.simulation.dt), reload=reload, seed=problem.disturbance.seed % (1 << 64),
        x0=[float(v) for v in initial_state(laws.design)[:lay.n_x]], sensor_limit=SENSOR_LIMIT)
    return {"loop.c": text, **extra}   # double arithmetic of the plants: not rewritten to float


def write_firmware(laws: SystemLaws, code: GeneratedCode, directory: str | os.PathLike,
                   board: str = "generic-cortex-m4f") -> Path:
    """Write the firmware project for ``board`` into ``directory`` atomically."""
    return write(dataclasses.replace(code, files=firmware_files(laws, code, board)), directory)
