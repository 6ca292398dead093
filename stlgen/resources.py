"""What each agent's firmware costs on a Cortex-M4F: flash (text), static RAM (data + bss), worst stack
(``-fstack-usage``; the generated frames, libm's own frames not included), transcendental calls and flops per
step (counted in the straight-line kernel bodies), and an estimated time per step in single and double.

The estimate multiplies the counts by instructions per operation measured under qemu (``benchmarks/mcu.py``,
arm-none-eabi-gcc 12, newlib 4.3: loop overhead subtracted), at one instruction per cycle, VDIV/VSQRT 14 cycles,
and a 168 MHz clock. It is a model, not a measurement of the step: ``benchmarks/mcu.py`` counts the real step.
"""
from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from .codegen import GeneratedCode
from .laws import SystemLaws

M4F_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-std=c99", "-O2", "-g0",
             "-fno-math-errno", "-ffunction-sections", "-fdata-sections", "-fstack-usage")
CLOCK_HZ = 168e6
#: cycles per operation on an M4F (see the module docstring): single precision in hardware, double in software
CYCLES = {
    "single": {"add": 1, "mul": 1, "div": 14, "exp": 73, "log": 71, "sqrt": 14, "sin": 82, "cos": 80, "other": 90},
    "double": {"add": 64, "mul": 49, "div": 577, "exp": 2039, "log": 1854, "sqrt": 897, "sin": 1454, "cos": 1471,
               "other": 2000},
}
_CALL = re.compile(r"(?<![\w.])(exp|log|sqrt|sin|cos|tan|atan|atan2|tanh|pow|asin|acos|sinh|cosh|expm1|log1p)f?\(")
_ASSIGN = re.compile(r"^\s*a\w+=(.*);\s*$", re.M)


def operation_counts(kernel_text: str) -> dict[str, int]:
    """Transcendental calls and flops of one straight-line CasADi kernel body (executed once per evaluation)."""
    body = kernel_text.split("static int casadi_f", 1)[-1].split("CASADI_SYMBOL_EXPORT int", 1)[0]
    counts = {"add": 0, "mul": 0, "div": 0}
    for expr in _ASSIGN.findall(body):
        e = re.sub(r"\d+\.?\d*(?:e[+-]?\d+)?f?", "0", expr)
        counts["div"] += e.count("/")
        counts["mul"] += e.count("*") + e.count("casadi_sq(")
        counts["add"] += e.count("+") + len(re.findall(r"[\w)]\s*-", e)) + e.count("(-")
    for name in _CALL.findall(body):
        key = name if name in ("exp", "log", "sqrt", "sin", "cos") else "other"
        counts[key] = counts.get(key, 0) + 1
    return counts


def _stack(su_dir: Path) -> dict[str, int]:
    frames: dict[str, int] = {}
    for su in su_dir.glob("*.su"):
        for line in su.read_text().splitlines():
            loc, size, _kind = line.split("\t")
            frames[loc.rsplit(":", 1)[-1]] = max(frames.get(loc.rsplit(":", 1)[-1], 0), int(size))
    return frames


def measure(laws: SystemLaws, code: GeneratedCode) -> dict | None:
    """The resource table per agent (None when arm-none-eabi-gcc is absent)."""
    cc, size = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-size")
    if cc is None or size is None or not code.agent_prefixes:
        return None
    from .firmware import agent_kernel_files

    table = {}
    symbol_of = {k["file"]: k["symbol"] for k in code.manifest["kernels"]}
    with tempfile.TemporaryDirectory(prefix="stlgen-resources-") as tmp:
        root = Path(tmp)
        for rel, text in code.files.items():
            (root / rel).write_text(text, encoding="utf-8")
        for agent, prefix in code.agent_prefixes.items():
            c_name = code.manifest["agents"][agent]["c_name"]
            out = root / f"obj_{c_name}"
            out.mkdir()
            kernels = [k for k in agent_kernel_files(code, c_name) if "_plant" not in k]
            objs = []
            for src in [f"agent_{c_name}.c", *kernels]:
                obj = out / (Path(src).stem + ".o")
                subprocess.run([cc, *M4F_FLAGS, "-c", str(root / src), "-o", str(obj)], cwd=out, check=True,
                               capture_output=True)
                objs.append(str(obj))
            sizes = subprocess.run([size, "-t", *objs], capture_output=True, text=True, check=True).stdout
            flash, data, bss = (int(v) for v in sizes.strip().splitlines()[-1].split()[:3])
            frames = _stack(out)
            counts: dict[str, int] = {}
            kernel_stack = []
            for k in kernels:
                for op, n in operation_counts(code.files[k]).items():
                    counts[op] = counts.get(op, 0) + n
                kernel_stack.append(frames.get(symbol_of[k[:-2]], 0) + frames.get("casadi_f0", 0))
            wrappers = [frames.get(f"{prefix}_{f}", 0) for f in ("observer", "task_terms", "input")]
            stack = frames.get(f"{prefix}_step", 0) + max(wrappers) + max(kernel_stack or [0])
            cycles = {p: sum(CYCLES[p].get(op, CYCLES[p]["other"]) * n for op, n in counts.items()) for p in CYCLES}
            table[agent] = {
                "flash_text_bytes": flash, "static_ram_bytes": data + bss, "worst_stack_bytes": stack,
                "transcendental_calls": sum(n for op, n in counts.items() if op not in ("add", "mul", "div")),
                "flops": counts.get("add", 0) + counts.get("mul", 0) + counts.get("div", 0),
                "estimated_us_m4f_single": round(cycles["single"] / CLOCK_HZ * 1e6, 2),
                "estimated_us_m4f_double": round(cycles["double"] / CLOCK_HZ * 1e6, 2),
            }
    return {"target": "cortex-m4f " + " ".join(M4F_FLAGS), "precision": code.precision, "clock_hz": CLOCK_HZ,
            "agents": table}


def attach_resources(laws: SystemLaws, code: GeneratedCode) -> GeneratedCode:
    """``code`` with the resource table in its manifest (unchanged when the cross compiler is absent)."""
    table = measure(laws, code)
    if table is None:
        return code
    manifest = {**code.manifest, "resources": table}
    files = dict(code.files)
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return dataclasses.replace(code, files=files, manifest=manifest)


def format_table(resources: dict) -> str:
    head = (f"{'agent':>8} {'flash B':>8} {'RAM B':>6} {'stack B':>8} {'transc.':>7} {'flops':>6} "
            f"{'us single':>9} {'us double':>9}   (M4F at {resources['clock_hz'] / 1e6:g} MHz, estimated)")
    rows = [head]
    for a, r in resources["agents"].items():
        rows.append(f"{a:>8} {r['flash_text_bytes']:>8} {r['static_ram_bytes']:>6} {r['worst_stack_bytes']:>8} "
                    f"{r['transcendental_calls']:>7} {r['flops']:>6} {r['estimated_us_m4f_single']:>9} "
                    f"{r['estimated_us_m4f_double']:>9}")
    return "\n".join(rows)
