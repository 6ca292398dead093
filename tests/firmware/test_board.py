"""The firmware on a board: the mps2-an386 project boots every agent's image under qemu-system-arm, its closed
loop (every agent's firmware and the plants in one image) matches the host float build, and each fault of the
message protocol and the sensors is answered by its named status on the board model and in the deployment
harness, with no NaN left in any agent; the design hash refuses a changed parameter block."""
from __future__ import annotations

import re
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from support.problems import case_study

from stlgen.codegen.generate import write
from stlgen.codegen.protocol import FAULTS, STATUSES
from stlgen.firmware.project import write_firmware
from stlgen.laws.layout import task_roles
from stlgen.pipeline import compile_problem
from stlgen.sim.deployment import run_deployment
from stlgen.verify.verdict import verify

APT = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
QEMU = ("qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
        "-semihosting-config", "enable=on,target=native", "-kernel")
STATUS = {name: code for code, name, _ in STATUSES}
#: the status each fault gives, and at which agent: the one hit (h) or its receivers (r)
EXPECTED = {
    "sensor_nan": ("BAD_SENSOR", "h"), "sensor_range": ("BAD_SENSOR", "h"), "dt_nan": ("BAD_DT", "h"),
    "estimate_nan": ("ESTIMATE_RESEEDED", "h"), "packet_drop": ("STALE_MESSAGE", "r"),
    "packet_duplicate": ("MESSAGE_DUPLICATE", "r"), "packet_out_of_order": ("MESSAGE_OUT_OF_ORDER", "r"),
    "packet_corrupt": ("MESSAGE_CORRUPT", "r"), "packet_layout": ("MESSAGE_LAYOUT", "r"),
    "packet_nan": ("MESSAGE_NOT_FINITE", "r"), "packet_inconsistent": ("MESSAGE_INCONSISTENT", "t"),
}
#: the agent each fault hits: agent 3 hears and is heard by both clusters (1, 2, 4); agent 1 has estimates
HIT = {"estimate_nan": "1", "packet_inconsistent": "3"}


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"board toolchain absent ({', '.join(missing)} not found); install it with: {APT}")


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    return compile_problem(case_study(), precision="single", target="deploy",
                           cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def board(single, tmp_path_factory):
    """The mps2-an386 project of the case study, every agent's image and the closed loop built."""
    _need("arm-none-eabi-gcc", "make", "qemu-system-arm")
    fw = write_firmware(single.laws, single.code, tmp_path_factory.mktemp("fw") / "mps2", "mps2-an386")
    proc = subprocess.run(["make", "-C", str(fw), "all", "loop.elf"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return fw


def _qemu(elf: Path, timeout: float = 900) -> str:
    run = subprocess.run([*QEMU, str(elf)], capture_output=True, text=True, timeout=timeout)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return run.stdout + run.stderr


def _loop_report(text: str) -> tuple[np.ndarray, np.ndarray]:
    """x (decoded from the bits of each double) and the status counts per agent of the board's closed loop."""
    lines = text.splitlines()
    assert any(line.startswith("stlgen-loop ok") for line in lines), text[-2000:]
    x = next(line for line in lines if line.startswith("x "))
    xs = np.array([struct.unpack(">d", bytes.fromhex(v))[0] for v in x.split()[1:]])
    rows = [[int(v, 16) for v in line.split()[2:]] for line in lines if line.startswith("status ")]
    return xs, np.array(rows)


def _relink_loop(fw: Path, defs: str) -> Path:
    (fw / "loop.elf").unlink(missing_ok=True)
    proc = subprocess.run(["make", "-C", str(fw), "loop.elf", f"LOOP_DEFS={defs}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return fw / "loop.elf"


def test_every_agent_image_boots_on_mps2_an386(single, board):
    """Vector table, Reset_Handler (FPU on), .data/.bss, SysTick: each image runs its ticks and stops; without a
    sensor on this board the agent reports STLGEN_BAD_SENSOR and holds the safe input."""
    for agent in single.problem.agent_ids:
        c_name = single.code.manifest["agents"][agent]["c_name"]
        for stale in (f"agent_{c_name}.elf", f"main_{c_name}.strict.o"):   # rebuilt with the tick limit
            (board / stale).unlink()
        proc = subprocess.run(["make", "-C", str(board), f"agent_{c_name}.elf", "DEFS=-DSTLGEN_MAX_TICKS=25"],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out = _qemu(board / f"agent_{c_name}.elf", timeout=120)
        ticks = re.search(rf"agent {agent}: ticks 0x([0-9a-f]+)", out)
        assert ticks and int(ticks.group(1), 16) >= 25, out
        assert f"agent {agent}: status {STATUS['BAD_SENSOR']:08x}" in out, out


def test_closed_loop_on_the_board_matches_the_host_float_build(single, board):
    x_board, statuses = _loop_report(_qemu(board / "loop.elf"))
    host = run_deployment(single.design, single.built, save_every=1)
    assert host.status == "ok"
    x_host = np.concatenate([host.x[a][-1] for a in single.problem.agent_ids])
    rel = float(np.max(np.abs(x_board - x_host) / np.maximum(np.abs(x_host), 1.0)))
    print(f"board model vs host float build over {single.problem.simulation.t_end:g} s: max relative difference "
          f"in x {rel:.3g}")
    # generous: the same float code on the board model (newlib's float libm) and the host (glibc's): ~1 float ulp (2^-23
    # = 1.2e-7 relative) per call carried through a contracting closed loop; 1e-5 (~80 float ulps) catches a different
    # law or flag set on the board
    assert rel <= 1e-5, (x_board, x_host)
    assert not statuses.any(), statuses   # no agent reported anything but STLGEN_OK


def _expected_rows(single, kind: str, hit: str) -> list[int]:
    status, where = EXPECTED[kind]
    index = single.problem.agent_index
    if where == "h":
        return [index[hit]]
    receivers = single.design.analysis.comm_neighbours_excl(hit)
    if where == "t":   # the receivers whose funnels judge the hit agent's state: their tasks use it
        receivers = tuple(b for b in receivers if hit in task_roles(single.design, b)[0])
        assert receivers
    return [index[b] for b in receivers]


@pytest.mark.parametrize("kind", list(FAULTS))
def test_each_fault_on_the_board_model(single, board, kind):
    """One fault at period 100 for 3 periods on the board model: its named status where expected, the loop runs
    on, and x stays finite."""
    hit = HIT.get(kind, "3")
    defs = (f"-DSTLGEN_PERIODS=400L -DSTLGEN_FAULT_KIND={FAULTS[kind]} "
            f"-DSTLGEN_FAULT_AGENT={single.problem.agent_index[hit]} -DSTLGEN_FAULT_PERIOD=100L "
            "-DSTLGEN_FAULT_COUNT=3L")
    x, statuses = _loop_report(_qemu(_relink_loop(board, defs), timeout=300))
    status = STATUS[EXPECTED[kind][0]]
    for row in _expected_rows(single, kind, hit):
        assert statuses[row, status] > 0, (kind, row, statuses)
    assert np.isfinite(x).all()


@pytest.mark.parametrize("kind", list(FAULTS))
def test_each_fault_in_the_deployment_harness(single, kind):
    """The same faults in the host harness, over the whole horizon: the named status, every task still satisfied,
    no NaN in any state or estimate (the estimates re-seeded or the bad message set aside)."""
    hit = HIT.get(kind, "3")
    run = run_deployment(single.design, single.built, faults=[(kind, hit, 5000, 3)])
    assert run.status == "ok", run.violation
    counts = run.deployment["statuses"]
    name = EXPECTED[kind][0].lower()
    for row in _expected_rows(single, kind, hit):
        assert counts[single.problem.agent_ids[row]].get(name, 0) > 0, (kind, counts)
    assert all(np.isfinite(v).all() for v in (*run.x.values(), *run.xhat.values(), *run.u.values()))
    assert verify(single.design, run).satisfied


def test_no_fault_means_no_status_and_the_same_trajectory(single):
    """Without faults the protocol is invisible: the run with an empty fault list equals the plain one."""
    plain = run_deployment(single.design, single.built)
    empty = run_deployment(single.design, single.built, faults=[])
    assert all(np.array_equal(plain.x[a], empty.x[a]) for a in plain.x)
    assert not any(empty.deployment["statuses"].values())


def test_a_fault_that_is_not_known_is_refused(single):
    from stlgen.errors import SimulationError

    with pytest.raises(SimulationError, match="unknown fault 'cosmic_ray'"):
        run_deployment(single.design, single.built, faults=[("cosmic_ray", "1", 3, 1)])
    with pytest.raises(SimulationError, match="no agent '9'"):
        run_deployment(single.design, single.built, faults=[("sensor_nan", "9", 3, 1)])


PROTOCOL_DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "agent_1.h"
#include "agent_2.h"
#include "agent_4.h"
int main(void) {
    zaccherini2025_agent_1_state s1; zaccherini2025_agent_1_inbox in1; zaccherini2025_agent_1_outbox out1;
    zaccherini2025_agent_4_state s4; zaccherini2025_agent_4_inbox in4; zaccherini2025_agent_4_outbox out4;
    zaccherini2025_agent_2_mailbox mb; zaccherini2025_agent_2_inbox in2;
    zaccherini2025_packet p, q;
    float x[2] = {-4.0f, 5.0f};
    zaccherini2025_agent_1_init(&s1, 0); zaccherini2025_agent_4_init(&s4, 0);
    zaccherini2025_agent_2_mailbox_init(&mb);
    memset(&in1, 0, sizeof(in1)); memset(&in4, 0, sizeof(in4));
    zaccherini2025_agent_1_startup(&s1, x, 0, &out1); zaccherini2025_agent_1_pack(&s1, &out1, &p);
    zaccherini2025_agent_4_startup(&s4, x, 0, &out4);
    printf("%d", zaccherini2025_agent_2_receive(&mb, &p));  /* 0: accepted */
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &p));  /* duplicate */
    q = p; q.seq = 0u; q.check = zaccherini2025_packet_check(&q);
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* out of order */
    zaccherini2025_agent_1_pack(&s1, &out1, &q); q.payload[0] += 1.0f;
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* corrupt (check) */
    zaccherini2025_agent_1_pack(&s1, &out1, &q); q.layout ^= 1u; q.check = zaccherini2025_packet_check(&q);
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* layout */
    zaccherini2025_agent_1_pack(&s1, &out1, &q); q.payload[1] = NAN; q.check = zaccherini2025_packet_check(&q);
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* not finite */
    zaccherini2025_agent_4_pack(&s4, &out4, &q);
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* agent 4 is not a neighbour of 2 */
    zaccherini2025_agent_1_pack(&s1, &out1, &q); q.n = 3u; q.check = zaccherini2025_packet_check(&q);
    printf(" %d", zaccherini2025_agent_2_receive(&mb, &q));  /* payload length */
    printf(" %d", zaccherini2025_agent_2_collect(&mb, &in2));  /* 0 */
    printf(" %.9g", (double)in2.states[0]);  /* agent 1's x from the accepted packet */
    mb.lock = 1u;
    printf(" %d", zaccherini2025_agent_2_collect(&mb, &in2));  /* the interrupt writing: busy */
    printf(" %u %u\n", mb.refused[STLGEN_MESSAGE_DUPLICATE], mb.refused[STLGEN_MESSAGE_CORRUPT]);
    return 0;
}
"""


def _host_build(code, tmp_path: Path, name: str, text: str, *agents: str) -> str:
    gen = write(code, tmp_path / "gen")
    (gen / f"{name}.c").write_text(text)
    kernels = [str(gen / k) for k in code.files if k.startswith("kernel_") and k.endswith(".c")]
    exe = tmp_path / name
    proc = subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-o", str(exe), str(gen / f"{name}.c"),
                           *[str(gen / f"agent_{a}.c") for a in agents], *kernels, "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout


def test_receive_refuses_each_bad_packet_by_name(single, tmp_path):
    out = _host_build(single.code, tmp_path, "protocol", PROTOCOL_DRIVER, "1", "2", "4").split()
    expect = ["OK", "MESSAGE_DUPLICATE", "MESSAGE_OUT_OF_ORDER", "MESSAGE_CORRUPT", "MESSAGE_LAYOUT",
              "MESSAGE_NOT_FINITE", "MESSAGE_NOT_NEIGHBOUR", "MESSAGE_CORRUPT", "OK"]
    assert [int(v) for v in out[:9]] == [STATUS[e] for e in expect], out
    assert float(out[9]) == -4.0
    assert int(out[10]) == STATUS["INBOX_BUSY"]
    assert out[11:] == ["1", "2"]


DESIGN_DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "agent_2.h"
int main(void) {
    zaccherini2025_agent_2_state s; zaccherini2025_agent_2_inbox in; zaccherini2025_agent_2_outbox out;
    zaccherini2025_agent_2_params p = zaccherini2025_agent_2_DEFAULT_PARAMS;
    float x[2] = {0.0f, 0.0f}, u[2] = {1.0f, 1.0f};
    int st;
    printf("%d", zaccherini2025_agent_2_init(&s, &p));  /* the certified numbers */
    p.task_p[0] += 0.5f;
    printf(" %d", zaccherini2025_agent_2_init(&s, &p));  /* changed: refused */
    p.check = zaccherini2025_agent_2_params_check(&p);
    printf(" %d", zaccherini2025_agent_2_init(&s, &p));  /* resealed for this design: accepted */
    p.design ^= 1u; p.check = zaccherini2025_agent_2_params_check(&p);
    printf(" %d", zaccherini2025_agent_2_init(&s, &p));  /* another design: refused */
    p = zaccherini2025_agent_2_DEFAULT_PARAMS; p.xhat0[0] = NAN; p.check = zaccherini2025_agent_2_params_check(&p);
    printf(" %d", zaccherini2025_agent_2_init(&s, &p));  /* sealed but not finite */
    zaccherini2025_agent_2_init(&s, 0);
    st = zaccherini2025_agent_2_step(&s, 1e-4f, x, 0, &out, u);
    printf(" %d %g %g", st, (double)u[0], (double)s.t);  /* before the start-up: u = 0, clock held */
    zaccherini2025_agent_2_startup(&s, x, 0, &out);
    st = zaccherini2025_agent_2_step(&s, 0.0f, x, 0, &out, u);
    printf(" %d %g", st, (double)s.t);  /* dt = 0 is not a start-up round */
    zaccherini2025_agent_2_step(&s, 1e-4f, x, 0, &out, u);
    st = zaccherini2025_agent_2_step(&s, NAN, x, 0, &out, u);
    printf(" %d %.9g\n", st, (double)s.t);  /* a bad dt: the last good one is used */
    (void)in;
    return 0;
}
"""


def test_the_design_hash_refuses_a_changed_parameter_block(single, tmp_path):
    out = _host_build(single.code, tmp_path, "design", DESIGN_DRIVER, "2").split()
    ok, mismatch = STATUS["OK"], STATUS["DESIGN_MISMATCH"]
    assert [int(v) for v in out[:5]] == [ok, mismatch, ok, mismatch, STATUS["NOT_FINITE"]]
    assert (int(out[5]), float(out[6]), float(out[7])) == (STATUS["NOT_STARTED"], 0.0, 0.0)
    assert (int(out[8]), float(out[9])) == (STATUS["BAD_DT"], 0.0)
    # derived: 2e-4 as a float is within 2^-24 = 6e-8 relative of 2e-4
    assert int(out[10]) == STATUS["BAD_DT"] and float(out[11]) == pytest.approx(2e-4, rel=1e-6)
    header = single.code.files["zaccherini2025_protocol.h"]
    assert f"_DESIGN_HASH 0x{single.code.manifest['design_hash'][:8]}u" in header


def test_generic_board_project_compiles_with_the_strict_flags(single, tmp_path):
    _need("arm-none-eabi-gcc", "make")
    fw = write_firmware(single.laws, single.code, tmp_path / "generic", "generic-cortex-m4f")
    assert not (fw / "loop.c").exists()
    proc = subprocess.run(["make", "-C", str(fw), "all"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ld = (fw / "generic_cortex_m4f.ld").read_text()
    assert "ORIGIN = 0x08000000" in ld and "ORIGIN = 0x20000000" in ld


def test_a_run_stopped_by_an_agent_status_names_it(single):
    from stlgen.sim.faults import deploy_status, describe_agent_status

    info = describe_agent_status(single.design, STATUS["BAD_SENSOR"], 0.25, 0, 1, 2e4)
    assert info["agent"] == "1" and info["kind"] == "bad_sensor"
    assert "agent 1 reported STLGEN_BAD_SENSOR" in info["message"] and "component 1" in info["message"]
    assert deploy_status(STATUS["STALE_MESSAGE"]) == "stale_message" and deploy_status(1) == "funnel_violation"
    assert deploy_status(len(STATUSES)) == "bad_argument"
