"""A firmware project per agent for a Cortex-M4F (``stlgen generate --firmware DIR``): the agent's own file, the
kernels it names, a ``main_<id>.c`` that runs the header's message protocol from a timer tick, and a Makefile
(newlib-nano, ``-ffunction-sections -Wl,--gc-sections``). Board support (startup, linker script, timer, radio)
is the user's; weak hooks let the project link without it."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from .codegen import REAL_TYPES, GeneratedCode, _environment, c_comment, c_number, preamble, to_single, write
from .laws import SystemLaws

#: libm functions newlib wraps for errno, whose IEEE-754 core ``__ieee754_<name>`` the no-errno build calls
NO_ERRNO_FUNCTIONS = ("exp", "expf", "log", "logf", "pow", "powf", "sqrt", "sqrtf", "atan2", "atan2f", "acos",
                      "acosf", "asin", "asinf", "sinh", "sinhf", "cosh", "coshf")


def agent_kernel_files(code: GeneratedCode, c_name: str) -> list[str]:
    """The kernel sources one agent's file includes."""
    text = code.files[f"agent_{c_name}.c"]
    return sorted(p[:-2] + ".c" for p in code.files
                  if p.startswith("kernel_") and p.endswith(".h") and f'#include "{p}"' in text)


def firmware_files(laws: SystemLaws, code: GeneratedCode) -> dict[str, str]:
    if not code.agent_prefixes:
        raise ValueError("the generated code has no per-agent files (generated with embedded=False)")
    problem = laws.design.problem
    env = _environment()
    pre = preamble(problem.name)
    real = REAL_TYPES[code.precision]
    period = problem.simulation.dt
    files = {p: t for p, t in code.files.items() if p.startswith(("agent_", "kernel_"))}
    agents = []
    for a, prefix in code.agent_prefixes.items():
        c_name = code.manifest["agents"][a]["c_name"]
        an = laws.design.analysis
        ctx = {"display": c_comment(a), "prefix": prefix, "header": f"agent_{c_name}.h", "n": problem.agent(a).n,
               "m": problem.agent(a).m,
               "comm_display": ", ".join(c_comment(b) for b in an.comm_neighbours_excl(a)) or "none"}
        text = env.get_template("firmware_main.c.j2").render(
            preamble=pre, a=ctx, R=real, rate_hz=f"{1.0 / period:g}", period=f"{period:g}",
            period_literal=c_number(period))
        files[f"main_{c_name}.c"] = to_single(text) if code.precision == "single" else text
        agents.append({"c_name": c_name, "kernels": agent_kernel_files(code, c_name)})
    kernels = sorted({k for g in agents for k in g["kernels"]})
    files["stlgen_no_errno.h"] = env.get_template("firmware_libm.h.j2").render(functions=NO_ERRNO_FUNCTIONS)
    files["Makefile"] = env.get_template("firmware.mk.j2").render(
        problem_display=c_comment(problem.name), agents=agents, kernels=kernels, precision=code.precision)
    return files


def write_firmware(laws: SystemLaws, code: GeneratedCode, directory: str | os.PathLike) -> Path:
    """Write the firmware project into ``directory`` atomically."""
    return write(dataclasses.replace(code, files=firmware_files(laws, code)), directory)
