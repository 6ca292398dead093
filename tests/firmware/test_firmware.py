"""Per-agent firmware: single precision end to end, the runtime API, the deployment harness, Cortex-M builds and a
closed loop of every agent's Cortex-M4F object code under qemu-arm compared with the host run."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from support.problems import case_study

from stlgen.codegen.generate import write
from stlgen.firmware.project import write_firmware
from stlgen.laws.layout import initial_state
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.sim.deployment import run_deployment
from stlgen.verify.verdict import verify

M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
M0 = ("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft")
STRICT_FLOAT = ("-std=c99", "-O2", "-fno-math-errno", "-Wall", "-Wextra", "-Werror", "-pedantic",
                "-Wdouble-promotion", "-Wfloat-conversion", "-Wconversion", "-Wshadow", "-Wmissing-prototypes")
APT = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-user gcc-arm-linux-gnueabihf"
NEWLIB_M4F_LIBM = Path("/usr/lib/arm-none-eabi/newlib/thumb/v7e-m+fp/hard/libm.a")


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"cross toolchain absent ({', '.join(missing)} not found); install it with: {APT}")


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    comp = compile_problem(case_study(), precision="single", target="deploy",
                           cache_dir=tmp_path_factory.mktemp("cache"))
    return comp


@pytest.fixture(scope="module")
def double(tmp_path_factory):
    return compile_problem(case_study(), precision="double", target="deploy",
                           cache_dir=tmp_path_factory.mktemp("cache"))


def test_single_precision_files_are_float_end_to_end(single, tmp_path):
    code = single.code
    gen = write(code, tmp_path / "gen")
    assert not any(p.endswith("_sim.c") for p in code.files)      # the Runge-Kutta loop is double only
    for name in sorted(p for p in code.files if p.startswith(("agent_", "kernel_")) and p.endswith(".c")):
        text = code.files[name]
        assert "double" not in text.split("*/", 1)[1], name
        proc = subprocess.run(["gcc", *STRICT_FLOAT, "-c", str(gen / name), "-o", str(tmp_path / (name + ".o"))],
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{name}:\n{proc.stderr}"
    assert "expf(" in code.files["kernel_0_observer.c"] and "exp(" not in code.files["kernel_0_observer.c"]


def test_m4f_objects_use_no_double_helpers_and_m0_links(single, tmp_path):
    _need("arm-none-eabi-gcc", "arm-none-eabi-nm")
    code = single.code
    gen = write(code, tmp_path / "gen")
    sources = sorted(p for p in code.files if p.startswith(("agent_", "kernel_")) and p.endswith(".c"))
    for name in sources:
        obj = tmp_path / (name + ".o")
        proc = subprocess.run(["arm-none-eabi-gcc", *M4F, *STRICT_FLOAT, "-c", str(gen / name), "-o", str(obj)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{name}:\n{proc.stderr}"
        undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout
        assert "__aeabi_d" not in undefined, f"{name} needs software double: {undefined}"
    fw = write_firmware(single.laws, code, tmp_path / "fw")
    for cpu in (M4F, M0):
        proc = subprocess.run(["make", "-C", str(fw), "clean", "all", "CPU=" + " ".join(cpu)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert len(list(fw.glob("agent_*.elf"))) == len(single.problem.agents)
    # the no-errno libm option: newlib's IEEE-754 cores, not its errno wrappers
    proc = subprocess.run(["make", "-C", str(fw), "clean", "all", "LIBM=no-errno"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    symbols = subprocess.run(["arm-none-eabi-nm", str(fw / "agent_2.elf")], capture_output=True, text=True,
                             check=True).stdout.split()
    assert "__ieee754_expf" in symbols and "expf" not in symbols


def test_deployment_single_matches_double_and_satisfies_every_task(single, double):
    rs = run_deployment(single.design, single.built)
    rd = run_deployment(double.design, double.built)
    assert rs.status == rd.status == "ok"
    vs, vd = verify(single.design, rs), verify(double.design, rd)
    assert vs.satisfied and vd.satisfied
    for a, b in zip(vs.tasks, vd.tasks, strict=True):
        # generous: single precision (u = 2^-24 = 6e-8 per operation) against double over the whole run of a contracting
        # closed loop; 1e-3 (robustness and states of order 1) catches a float build that leaves the double one (a lost
        # clock compensation, a float constant)
        assert abs(a.min_robustness - b.min_robustness) < 1e-3, (a.agent, a.min_robustness, b.min_robustness)
    assert max(float(np.max(np.abs(rs.x[a] - rd.x[a]))) for a in rs.x) < 1e-3  # generous: as the line above
    assert rs.deployment["exchange_period"] == pytest.approx(single.problem.simulation.dt)


def test_deployment_at_the_integrator_step_stays_close_to_runge_kutta(double, tmp_path):
    sim = compile_problem(case_study(), cache_dir=tmp_path)
    rk = run_compiled(sim.design, sim.built)
    dep = run_deployment(double.design, double.built)
    gap = max(float(np.max(np.abs(rk.x[a][:dep.t.size] - dep.x[a]))) for a in rk.x)
    assert np.allclose(rk.t[:dep.t.size], dep.t)
    # generous: the deployment's held messages and Euler observers are first order in dt = 1e-4, the simulation's RK4
    # fourth; 0.1 catches a deployment that follows another trajectory (order 1 apart)
    assert 0 < gap < 0.1  # held messages and Euler observers differ from RK4 with mid-step messages, a little


def test_a_long_exchange_period_is_reported_and_a_bad_one_rejected(double):
    from stlgen.errors import SimulationError

    with pytest.raises(SimulationError, match="whole multiple"):
        run_deployment(double.design, double.built, exchange_period=1.5e-4)
    slow = run_deployment(double.design, double.built, exchange_period=2e-2)
    assert slow.status == "funnel_violation" and slow.violation["agent"] is not None


def _arm_closed_loop(comp, tmp_path: Path, t_end: float) -> np.ndarray:
    """The deployment harness with every agent and kernel compiled for the M4F by arm-none-eabi-gcc (newlib's
    float libm), driven by a Linux/ARM main under qemu-arm; returns the final x."""
    code = comp.code
    gen = write(code, tmp_path / "gen")
    dt = comp.problem.simulation.dt
    periods = int(round(t_end / dt))
    z0 = ", ".join(repr(float(v)) for v in initial_state(comp.design))
    n_z, n_x = code.layout.n_z, code.layout.n_x
    n_s = periods + 1
    (gen / "main_arm.c").write_text(f"""
#include <stdio.h>
#include <stdlib.h>
#include "{code.deploy_header}"
int *__errno(void);
static int errno_value;
int *__errno(void) {{ return &errno_value; }}
int main(void) {{
    static const double z0[{n_z}] = {{{z0}}};
    double *buf = calloc((size_t){n_s} * ({n_z} + {code.layout.n_u} + {n_x} + 3 * {len(code.layout.tasks)}
                         + {code.layout.n_obs} + 2), sizeof(double));
    double *t = buf, *z = t + {n_s}, *u = z + {n_s} * {n_z}, *w = u + {n_s} * {code.layout.n_u};
    double *diag = w + {n_s} * {n_x}, *obs = diag + {n_s} * {3 * len(code.layout.tasks)};
    {code.cname}_deploy_outcome out;
    {code.cname}_network ideal = {{1, 0, 0, 0ULL, 2, 0, 0, 0, 0}};
    int k;
    {code.cname}_deploy({dt!r}, {periods}, 1, 1, {comp.problem.disturbance.seed}ULL, z0, 0, 0, &ideal, t, z, u, w,
                        diag, obs, &out);
    printf("%d %ld\\n", out.status, out.saved);
    for (k = 0; k < {n_x}; ++k) printf("%.9g\\n", z[(out.saved - 1) * {n_z} + k]);
    free(buf);
    return 0;
}}
""")
    objs = []
    for name in sorted(p for p in code.files if p.startswith(("agent_", "kernel_")) and p.endswith(".c")):
        obj = tmp_path / (name + ".o")
        subprocess.run(["arm-none-eabi-gcc", *M4F, *STRICT_FLOAT, "-c", str(gen / name), "-o", str(obj)],
                       check=True)
        objs.append(str(obj))
    exe = tmp_path / "closed_loop_arm"
    host = ["arm-linux-gnueabihf-gcc", "-std=c99", "-O2", "-mthumb", "-march=armv7-a", "-mfpu=vfpv3-d16",
            "-mfloat-abi=hard", "-I", str(gen)]
    subprocess.run([*host, "-c", str(gen / f"{code.cname}_deploy.c"), "-o", str(tmp_path / "deploy.o")], check=True)
    subprocess.run([*host, "-c", str(gen / "main_arm.c"), "-o", str(tmp_path / "main.o")], check=True)
    link = subprocess.run(["arm-linux-gnueabihf-gcc", "-static", "-Wl,--no-warn-mismatch", "-o", str(exe),
                           str(tmp_path / "main.o"), str(tmp_path / "deploy.o"), *objs, str(NEWLIB_M4F_LIBM), "-lm"],
                          capture_output=True, text=True)
    assert link.returncode == 0, link.stderr
    run = subprocess.run(["qemu-arm", "-cpu", "cortex-a7", str(exe)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.split()
    assert lines[0] == "0", f"closed loop under qemu stopped with status {lines[0]}"
    assert int(lines[1]) == periods + 1
    return np.array([float(v) for v in lines[2:]])


def test_closed_loop_of_m4f_agents_under_qemu_matches_the_host(single, tmp_path):
    _need("arm-none-eabi-gcc", "arm-linux-gnueabihf-gcc", "qemu-arm")
    if not NEWLIB_M4F_LIBM.is_file():
        pytest.skip(f"newlib for the M4F absent ({NEWLIB_M4F_LIBM}); install it with: {APT}")
    t_end = single.problem.simulation.t_end
    x_arm = _arm_closed_loop(single, tmp_path, t_end)
    host = run_deployment(single.design, single.built, t_end=t_end, save_every=1)
    x_host = np.concatenate([host.x[a][-1] for a in single.design.problem.agent_ids])
    assert host.status == "ok"
    # generous: newlib's and glibc's expf differ by about a float ulp (2^-23 = 1.2e-7 relative) per call, carried
    # through a contracting closed loop (1.5e-8 on the development machine, for information only); 1e-5 (~80 float
    # ulps of the states) catches a different law or flag set on the ARM build
    assert np.max(np.abs(x_arm - x_host)) < 1e-5, (x_arm, x_host)


def test_cli_simulate_single_precision_reports_its_deviation_from_double(tmp_path):
    import json

    from click.testing import CliRunner
    from support.problems import EXAMPLE

    from stlgen.cli import main

    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["simulate", str(EXAMPLE), "--precision", "single", "--exchange-period", "1e-4",
                                    "--t-end", "0.5", "--out", str(out)])
    # the run completes; the 0.5 s horizon ends before the tasks' window [1, 2], so simulate exits 1
    assert res.exit_code == 1 and "c: ok," in res.output, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["deployment"]["precision"] == "single" and report["deployment"]["exchange_period"] == 1e-4
    dev = report["deviation_from_double"]
    # generous: the single-precision run's deviation from double, as in
    # test_deployment_single_matches_double_and_satisfies_every_task
    assert dev["double_status"] == "ok" and 0 < dev["max_state_deviation"] < 1e-3


def test_runtime_api_clock_hold_and_parameters(single, tmp_path):
    """init/step of agent 2 in C: a float clock that does not drift, messages held when the inbox is NULL, the
    outbox carrying the values at t, and a non-finite initial estimate refused."""
    code = single.code
    gen = write(code, tmp_path / "gen")
    p = code.agent_prefixes["2"]
    (gen / "api.c").write_text(f"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "agent_2.h"
int main(void) {{
    {p}_state s;
    {p}_inbox in;
    {p}_outbox out;
    {p}_params bad = {p}_DEFAULT_PARAMS;
    float x[2] = {{0.0f, 0.0f}}, u[2];
    long k;
    int held, refused, accepted;
    float t_end;
    memset(&in, 0, sizeof(in));
    in.states[0] = 1.25f;
    {p}_init(&s, 0);
    {p}_startup(&s, x, &in, &out);
    for (k = 0; k < 25000; ++k) {p}_step(&s, 1e-4f, x, 0, &out, u);
    held = out.relayed[0] == 1.25f && s.last.states[0] == 1.25f;
    t_end = s.t;
    bad.xhat0[0] = NAN;
    bad.check = {p}_params_check(&bad);
    refused = {p}_init(&s, &bad);
    accepted = {p}_init(&s, &{p}_DEFAULT_PARAMS);
    printf("%.9g %d %d %d\\n", (double)t_end, held, refused, accepted);
    printf("%.9g %.9g\\n", (double)s.xhat[0], (double){p}_DEFAULT_PARAMS.xhat0[0]);
    return 0;
}}
""")
    kernels = [str(gen / k) for k in code.files if k.startswith("kernel_") and k.endswith(".c")]
    exe = tmp_path / "api"
    proc = subprocess.run(["gcc", *STRICT_FLOAT, "-o", str(exe), str(gen / "api.c"), str(gen / "agent_2.c"),
                           *kernels, "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    first, second = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    t, held, bad, good = first.split()
    # derived: 25,000 Kahan-compensated steps of 1e-4f: the float constant is 2.5e-8 relative below 1e-4 (6.3e-8 at
    # t = 2.5), the compensated sum adds <= 2 u 2.5 = 3e-7 (u = 2^-24), so |t - 2.5| < 3.7e-7 < 1e-6; a plain float
    # sum ends at 2.49971
    assert abs(float(t) - 2.5) < 1e-6
    assert (held, bad, good) == ("1", "3", "0")
    assert float(second.split()[0]) == float(second.split()[1])
    # derived: a float of it, 2^-24 = 6e-8 relative
    assert float(second.split()[1]) == pytest.approx(single.problem.initial_estimate("2", "4")[0], rel=1e-6)


def test_operation_counts():
    from stlgen.firmware.resources import operation_counts

    counts = operation_counts("static int casadi_f0(...) {\n  a0=expf(a1);\n  a2=(a0*a1);\n  a3=(a2/a0);\n"
                              "  a4=(a3-a2);\n  a5=(-a4);\n  a6=casadi_sq(a5);\n  a7=logf(a6);\n}\n"
                              "CASADI_SYMBOL_EXPORT int f(void)")
    assert counts == {"add": 2, "mul": 2, "div": 1, "exp": 1, "log": 1}


def test_resource_table_is_measured_on_the_board_model(single):
    """The table's figures come from the board model; its instruction counts agree with an exact count of the
    executed instructions (qemu's -d exec trace, one instruction per block) within 1 %."""
    from stlgen.firmware.resources import BUFFERS, EXCEPTION_FRAME, measure, missing_tools

    if missing_tools():
        pytest.skip(f"board toolchain absent ({', '.join(missing_tools())}); install it with: {APT} qemu-system-arm")
    table = measure(single.laws, single.code, periods=40)
    rows = table["agents"]
    assert set(rows) == set(single.problem.agent_ids)
    for r in rows.values():
        assert 0 < r["instructions_per_tick_mean"] <= r["instructions_per_tick_max"] + 1
        assert r["instructions_per_tick_max"] <= r["instructions_per_tick_max_extreme"] + 1
        assert r["stack_bytes"] >= r["stack_tick_in_range_bytes"] + EXCEPTION_FRAME
        assert set(r["buffers"]) == set(BUFFERS) and r["ram_static_bytes"] >= r["ram_buffers_bytes"]
        assert r["flash_bytes"] > r["flash_generated_bytes"] > 0
        assert r["packet_bytes"] == 20 + 4 * r["packet_payload_reals"] + 4
    exact = _exact_tick_instructions(single, periods=3)
    measured = measure(single.laws, single.code, periods=3)["agents"]
    for a, n in exact.items():
        # generous: the counter resolves 1/6.4 instruction; 1 % of a tick's 1,000-3,500 instructions leaves room for the
        # reads and qemu's block-granular icount, and catches a wrong conversion (a power of 2 off)
        assert measured[a]["instructions_per_tick_mean"] == pytest.approx(n, rel=0.01), (a, n, measured[a])


def _exact_tick_instructions(comp, periods: int) -> dict[str, float]:
    """Mean instructions of each agent's tick over the closed loop's control ticks on the board model, counted
    from qemu's trace of every executed instruction (-singlestep -d exec,nochain)."""
    import re
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        fw = write_firmware(comp.laws, comp.code, Path(tmp) / "fw", "mps2-an386")
        subprocess.run(["make", "-C", str(fw), "loop.elf", f"LOOP_DEFS=-DSTLGEN_PERIODS={periods}L"], check=True,
                       capture_output=True)
        syms = {}
        for line in subprocess.run(["arm-none-eabi-nm", "-S", str(fw / "loop.elf")], capture_output=True,
                                   text=True, check=True).stdout.splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[2] in "tT":
                syms[parts[3]] = (int(parts[0], 16) & ~1, int(parts[1], 16))
        ticks = {syms[f"{p}_tick"][0]: a for a, p in comp.code.agent_prefixes.items()}
        log = Path(tmp) / "trace.log"
        subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
                        "-semihosting-config", "enable=on,target=native", "-singlestep", "-d", "exec,nochain",
                        "-D", str(log), "-kernel", str(fw / "loop.elf")], check=True, capture_output=True,
                       timeout=600)
        ranges = sorted(syms.values())
        pc_re = re.compile(r"\[[0-9a-f]+/([0-9a-f]+)/")
        counts: dict[str, list[int]] = {a: [] for a in comp.code.agent_prefixes}
        current, n, caller, last = None, 0, None, None
        for line in log.read_text().splitlines():
            m = pc_re.search(line)
            if not m:
                continue
            pc = int(m.group(1), 16)
            if current is None:
                if pc in ticks:
                    current, n = ticks[pc], 1
                    caller = next(r for r in ranges if r[0] <= last < r[0] + r[1])
                last = pc
                continue
            if caller[0] <= pc < caller[0] + caller[1]:
                counts[current].append(n)
                current = None
            else:
                n += 1
            last = pc
    # the first two ticks are the start-up rounds
    return {a: sum(v[2:]) / len(v[2:]) for a, v in counts.items()}
