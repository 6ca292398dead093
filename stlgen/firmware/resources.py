"""What each agent's firmware costs on a Cortex-M4F, measured on the board model (``qemu-system-arm -M mps2-an386``).

Every figure of the table is a measurement or a count, none an estimate:

- flash and static RAM: ``arm-none-eabi-size`` of the agent's own image (``agent_<id>.elf``: its file, kernels,
  main, hooks, board layer, newlib's libm and libc); RAM includes the caller-owned buffers main_<id>.c holds
  (state, mailbox, inbox, outbox, packet; their sizes from ``arm-none-eabi-nm``) and the generated code's flash
  (agent file and kernels) is given apart;
- instructions per control tick (collect, step, pack: the agent's whole tick) and per received packet, mean and
  max, from the closed loop on the board model run under ``-icount shift=8`` (one instruction = 256 ns of virtual
  time): the board's free-running 25 MHz counter read around each call (6.4 counts per instruction, less the
  run's own empty interval); then the worst at extreme and refused sensor samples (x_min, x_max, 10 x_max, NaN);
- stack: painted below the interrupt's stack pointer before each tick and scanned after (the most any tick
  wrote, plus the 64-byte margin the painting leaves unpainted), plus what the agent's own image adds on top:
  the exception frame with an FP context (104 B), the frames of SysTick_Handler and main (``-fstack-usage``);
- the packet: bytes on the air (header, payload, check) and the rate (one per control period per link).
"""
from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from stlgen.codegen.generate import GeneratedCode
from stlgen.firmware.project import agent_kernel_files, write_firmware
from stlgen.laws.kernels import SystemLaws

ICOUNT_SHIFT = 8
#: the board's free-running counter (mps2-an386's CMSDK timer 0, clocked at 25 MHz)
COUNTER_HZ = 25e6
#: bytes an exception entry pushes with an active FP context (26 words, 8-byte aligned: 104)
EXCEPTION_FRAME = 104
#: bytes between the caller's stack pointer and the painted window (holds paint()'s own frame; counted as used)
PAINT_MARGIN = 64
#: caller-owned buffers main_<id>.c holds
BUFFERS = ("agent", "mailbox", "inbox", "outbox", "packet")
TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "make", "qemu-system-arm")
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


def missing_tools() -> list[str]:
    return [t for t in TOOLS if shutil.which(t) is None]


def _frames(directory: Path, stem: str) -> dict[str, int]:
    frames: dict[str, int] = {}
    for su in directory.glob(f"{stem}*.su"):
        for line in su.read_text().splitlines():
            loc, size, _kind = line.split("\t")
            frames[loc.rsplit(":", 1)[-1]] = int(size)
    return frames


def _size(elf_or_objs: list[str]) -> tuple[int, int, int]:
    out = subprocess.run(["arm-none-eabi-size", "-t", *elf_or_objs], capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()[-1].split()
    return int(out[0]), int(out[1]), int(out[2])


def _buffers(obj: Path) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-nm", "-S", str(obj)], capture_output=True, text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] in BUFFERS:
            sizes[parts[3]] = int(parts[1], 16)
    return sizes


def parse_loop_output(text: str) -> dict:
    """The board model's report: per agent its tick and receive counts in both phases, and the calibration."""
    rows: dict[str, dict[int, list[int]]] = {"cost": {}, "extreme": {}}
    calibration = None
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] in rows:
            v = [int(p, 16) for p in parts[1:]]
            rows[parts[0]][v[0]] = v[1:]
        elif parts and parts[0] == "calibration":
            calibration = (int(parts[1], 16), int(parts[2], 16))
    if calibration is None or not rows["cost"]:
        raise RuntimeError(f"the board model's closed loop did not report its costs:\n{text[-2000:]}")
    return {"rows": rows, "calibration": calibration}


def _instructions(report: dict) -> dict[int, dict]:
    """Counter ticks -> instructions: under -icount shift=N one instruction is 2^N ns, so the 25 MHz counter counts
    COUNTER_HZ 2^N / 1e9 per instruction (6.4 at N = 8); the run's empty interval (two reads) is subtracted. A test
    checks the result against qemu's trace of every executed instruction."""
    empty, _thousand = report["calibration"]
    per = COUNTER_HZ * 2.0 ** ICOUNT_SHIFT / 1e9
    out = {}
    for k, (ticks, total, mx, stack, rn, rx_total, rmax) in report["rows"]["cost"].items():
        ex = report["rows"]["extreme"][k]
        out[k] = {
            "instructions_mean": (total / ticks - empty) / per,
            "instructions_max": (mx - empty) / per,
            "instructions_max_extreme": (ex[2] - empty) / per,
            "tick_stack": max(stack, ex[3]) + PAINT_MARGIN,
            "tick_stack_in_range": stack + PAINT_MARGIN,
            "receive_instructions_mean": (rx_total / rn - empty) / per if rn else 0.0,
            "receive_instructions_max": (rmax - empty) / per if rn else 0.0,
            "ticks": ticks,
        }
    return out


def measure(laws: SystemLaws, code: GeneratedCode, periods: int | None = None, timeout: float = 1800) -> dict | None:
    """The measured resource table per agent on mps2-an386 (None when a tool of :data:`TOOLS` is absent)."""
    if missing_tools() or not code.agent_prefixes:
        return None
    problem = laws.design.problem
    with tempfile.TemporaryDirectory(prefix="stlgen-resources-") as tmp:
        fw = write_firmware(laws, code, Path(tmp) / "fw", "mps2-an386")
        defs = "-DSTLGEN_MEASURE" + (f" -DSTLGEN_PERIODS={int(periods)}L" if periods else "")
        subprocess.run(["make", "-C", str(fw), "all", "loop.elf", f"LOOP_DEFS={defs}"], check=True,
                       capture_output=True, text=True)
        run = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial",
                              "none", "-icount", f"shift={ICOUNT_SHIFT}", "-semihosting-config",
                              "enable=on,target=native", "-kernel", str(fw / "loop.elf")],
                             capture_output=True, text=True, timeout=timeout)
        text = run.stdout + run.stderr
        if run.returncode != 0 or "stlgen-loop ok" not in text:
            raise RuntimeError(f"the closed loop on the board model failed (exit {run.returncode}):\n{text[-2000:]}")
        ins = _instructions(parse_loop_output(text))
        table = {}
        for agent in code.agent_prefixes:
            k = problem.agent_index[agent]
            c_name = code.manifest["agents"][agent]["c_name"]
            text_b, data_b, bss_b = _size([str(fw / f"agent_{c_name}.elf")])
            gen_objs = [str(fw / f"agent_{c_name}.strict.o")] + [
                str(fw / f"{Path(k_).stem}.strict.o") for k_ in _agent_kernels(code, c_name)]
            gen_text, _, _ = _size(gen_objs)
            frames = _frames(fw, f"main_{c_name}.strict")
            buffers = _buffers(fw / f"main_{c_name}.strict.o")
            stack = ins[k]["tick_stack"] + EXCEPTION_FRAME + frames.get("SysTick_Handler", 0) + frames.get("main", 0)
            msg = _message(laws, code, agent)
            table[agent] = {
                "flash_bytes": text_b + data_b, "flash_generated_bytes": gen_text,
                "ram_static_bytes": data_b + bss_b, "ram_buffers_bytes": sum(buffers.values()),
                "buffers": buffers, "stack_bytes": stack,
                "stack_tick_in_range_bytes": ins[k]["tick_stack_in_range"],
                "instructions_per_tick_mean": round(ins[k]["instructions_mean"], 1),
                "instructions_per_tick_max": round(ins[k]["instructions_max"]),
                "instructions_per_tick_max_extreme": round(ins[k]["instructions_max_extreme"]),
                "instructions_per_packet_received_mean": round(ins[k]["receive_instructions_mean"], 1),
                "instructions_per_packet_received_max": round(ins[k]["receive_instructions_max"]),
                "ticks_measured": ins[k]["ticks"], **msg,
            }
    return {"board": "mps2-an386 (qemu-system-arm, -icount shift=%d)" % ICOUNT_SHIFT, "precision": code.precision,
            "control_period_s": problem.simulation.dt, "agents": table}


def _agent_kernels(code: GeneratedCode, c_name: str) -> list[str]:
    return [k for k in agent_kernel_files(code, c_name) if "_plant" not in k]


def _message(laws: SystemLaws, code: GeneratedCode, agent: str) -> dict:
    """The agent's packet on the air (header, payload, check) and its rate: one per control period to each of
    its communication neighbours."""
    header = code.files[f"{code.cname}_protocol.h"]
    c_name = code.manifest["agents"][agent]["c_name"]
    match = re.search(rf"_PAYLOAD_{c_name.upper()} (\d+)", header)
    assert match is not None, c_name
    payload = int(match.group(1))
    real = 4 if code.precision == "single" else 8
    head = 20 if code.precision == "single" else 24   # layout, sender, valid, seq, n, t (offsetof payload)
    links = len(laws.design.analysis.comm_neighbours_excl(agent))
    rate = 1.0 / laws.design.problem.simulation.dt
    return {"packet_bytes": head + payload * real + 4, "packet_payload_reals": payload, "links": links,
            "packets_per_s_per_link": rate, "bytes_per_s_sent": (head + payload * real + 4) * rate * links}


def attach_resources(laws: SystemLaws, code: GeneratedCode, periods: int | None = None) -> GeneratedCode:
    """``code`` with the measured resource table in its manifest (unchanged when a tool is absent)."""
    table = measure(laws, code, periods)
    if table is None:
        return code
    manifest = {**code.manifest, "resources": table}
    files = dict(code.files)
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return dataclasses.replace(code, files=files, manifest=manifest)


def format_table(resources: dict) -> str:
    head = (f"{'agent':>6} {'flash B':>8} {'gen. B':>7} {'RAM B':>6} {'buffers':>7} {'stack B':>7} "
            f"{'instr/tick':>10} {'max':>6} {'extreme':>7} {'instr/rx':>8} {'packet B':>8}   "
            f"(measured on {resources['board']})")
    rows = [head]
    for a, r in resources["agents"].items():
        rows.append(f"{a:>6} {r['flash_bytes']:>8} {r['flash_generated_bytes']:>7} {r['ram_static_bytes']:>6} "
                    f"{r['ram_buffers_bytes']:>7} {r['stack_bytes']:>7} {r['instructions_per_tick_mean']:>10,.0f} "
                    f"{r['instructions_per_tick_max']:>6} {r['instructions_per_tick_max_extreme']:>7} "
                    f"{r['instructions_per_packet_received_mean']:>8,.0f} {r['packet_bytes']:>8}")
    return "\n".join(rows)
