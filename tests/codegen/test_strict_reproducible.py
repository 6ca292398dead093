"""The strict profile's results are the same bits everywhere (docs/numerics.md, "Elementary functions"): the case
study's closed loop with the paper's full observer set (observer_scope: all) run as single runs and as the lanes of
a batch (SIMD lanes: 4 doubles per AVX2 vector, 2 per SSE2 one, plus the scalar remainder), built for this
machine's widest vectors and for the x86-64 baseline (SSE2, no FMA), with glibc's CPU dispatch masked
(GLIBC_TUNABLES), and cross-built for aarch64 and run under qemu-user."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.build import compile as build_compile
from stlgen.build.compile import build
from stlgen.codegen.flags import STRICT_FLAGS
from stlgen.laws.layout import initial_state
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.spec.reader import load_spec

STEPS, SAVE_EVERY, SEEDS = 1500, 10, (3, 4, 5, 6, 7, 8, 9)
#: the x86-64 baseline: SSE2 vectors of 2 doubles, no AVX, no FMA instructions at all
BASELINE = tuple("-march=x86-64" if f == "-march=native" else f for f in STRICT_FLAGS)


def _problem():
    q = load_spec(EXAMPLE)
    return dataclasses.replace(q, design=dataclasses.replace(q.design, observer_scope="all"))


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    return compile_problem(_problem(), cache_dir=tmp_path_factory.mktemp("cache"))


def _states(result, layout) -> np.ndarray:
    """z of every saved sample (true states, then every estimate, in the closed loop's order), u and w beside."""
    parts = sorted([(layout.x_offset[a], "x", a) for a in layout.agents]
                   + [(off, "xhat", k) for k, off in layout.estimates.items()])
    z = np.concatenate([getattr(result, kind)[key] for _o, kind, key in parts], axis=1)
    u = np.concatenate([result.u[a] for a in layout.agents], axis=1)
    w = np.concatenate([result.w[a] for a in layout.agents], axis=1)
    return np.concatenate([result.t[:, None], z, u, w], axis=1)


def _single(comp, built, seed: int) -> np.ndarray:
    dt = comp.design.problem.simulation.dt
    r = run_compiled(comp.design, built, t_end=STEPS * dt, save_every=SAVE_EVERY, seed=seed)
    assert r.status == "ok" and r.steps_done == STEPS
    return _states(r, built.code.layout)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def test_batch_lanes_are_the_single_runs_bit_for_bit(case):
    dt = case.design.problem.simulation.dt
    batch = run_compiled_batch(case.design, case.built, list(SEEDS), t_end=STEPS * dt, save_every=SAVE_EVERY)
    for seed, r in zip(SEEDS, batch, strict=True):
        assert _same_bits(_states(r, case.built.code.layout), _single(case, case.built, seed)), seed
    assert "-march=native" in case.built.flags and "-DSTLGEN_OWN_LIBM" in case.built.flags


def test_the_x86_64_baseline_build_gives_the_same_bits(case, tmp_path, monkeypatch):
    monkeypatch.setitem(build_compile.PROFILES, "strict-baseline", BASELINE)
    baseline = build(case.code, profile="strict-baseline", cache_dir=tmp_path)
    assert _same_bits(_single(case, baseline, SEEDS[0]), _single(case, case.built, SEEDS[0]))


_CHILD = """
import json, sys
import numpy as np
sys.path[:0] = [{root!r}, {tests!r}]
from test_strict_reproducible import _problem, _single
from stlgen.pipeline import compile_problem
comp = compile_problem(_problem(), cache_dir={cache!r})
np.save({out!r}, _single(comp, comp.built, {seed}))
"""


def test_glibc_cpu_dispatch_masked_gives_the_same_bits(case, tmp_path):
    """The same build in a process whose glibc picks its baseline code (no AVX2, FMA, AVX, AVX-512 paths): glibc's
    own exp, log, sin would change their results there; stlgen's do not."""
    tests = Path(__file__).resolve().parent
    out = tmp_path / "masked.npy"
    code = _CHILD.format(root=str(tests.parent), tests=str(tests), cache=str(case.built.path.parent), out=str(out),
                         seed=SEEDS[0])
    env = dict(os.environ, GLIBC_TUNABLES="glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4,-AVX512F")
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=900)
    assert _same_bits(np.load(out), _single(case, case.built, SEEDS[0]))


DRIVER = r"""
/* Runs the generated simulation once; writes the saved t, z, u, w sample by sample after a line with status, step,
 * saved. */
#include <stdio.h>
#include <stdlib.h>
#include "@P@_sim.h"
int main(int argc, char **argv)
{
    FILE *f, *o;
    long steps, save_every, n_s, s;
    double dt, z0[@M@_N_Z], *t, *z, *u, *w, *diag, *obs, *work;
    @P@_outcome out;
    int status;
    if (argc != 7) return 2;
    f = fopen(argv[1], "rb");
    if (!f || fread(z0, sizeof z0[0], @M@_N_Z, f) != @M@_N_Z) return 3;
    fclose(f);
    steps = atol(argv[2]);
    save_every = atol(argv[3]);
    dt = strtod(argv[5], NULL);
    n_s = steps / save_every + 1;
    t = calloc(n_s, sizeof *t);
    z = calloc(n_s * @M@_N_Z, sizeof *z);
    u = calloc(n_s * @M@_N_U + 1, sizeof *u);
    w = calloc(n_s * @M@_N_W + 1, sizeof *w);
    diag = calloc(n_s * @M@_N_DIAGNOSTICS + 1, sizeof *diag);
    obs = calloc(n_s * @M@_N_OBSERVER_ERRORS + 1, sizeof *obs);
    work = calloc(@M@_WORK_SIZE + 1, sizeof *work);
    if (!t || !z || !u || !w || !diag || !obs || !work) return 4;
    status = @P@_simulate(dt, steps, save_every, @M@_RK4, strtoull(argv[4], NULL, 10), z0, t, z, u, w, diag, obs,
                          NULL, NULL, work, &out);
    o = fopen(argv[6], "wb");
    if (!o) return 5;
    fprintf(o, "%d %ld %ld\n", status, out.step, out.saved);
    for (s = 0; s < out.saved; ++s) { /* the simulation writes signal-major (a row of n_s per signal) */
        long k;
        fwrite(t + s, sizeof *t, 1, o);
        for (k = 0; k < @M@_N_Z; ++k) fwrite(z + k * n_s + s, sizeof *z, 1, o);
        for (k = 0; k < @M@_N_U; ++k) fwrite(u + k * n_s + s, sizeof *u, 1, o);
        for (k = 0; k < @M@_N_W; ++k) fwrite(w + k * n_s + s, sizeof *w, 1, o);
    }
    return fclose(o) != 0;
}
"""
AARCH64_CC, QEMU = shutil.which("aarch64-linux-gnu-gcc"), shutil.which("qemu-aarch64")


@pytest.mark.skipif(AARCH64_CC is None or QEMU is None,
                    reason="aarch64-linux-gnu-gcc and qemu-aarch64 (apt: gcc-aarch64-linux-gnu qemu-user) absent")
def test_aarch64_under_qemu_gives_the_same_bits(case, tmp_path):
    """The generated simulation cross-built for aarch64 (NEON vectors of 2 doubles; gcc would contract a * b + c
    there without -ffp-contract=off) and run under qemu-user: the same bits as this machine's build."""
    code, p = case.code, case.code.cname
    for rel, text in code.files.items():
        (tmp_path / rel).write_text(text, encoding="utf-8")
    (tmp_path / "driver.c").write_text(DRIVER.replace("@P@", p).replace("@M@", p.upper()), encoding="utf-8")
    flags = [f for f in STRICT_FLAGS if f != "-march=native"]
    subprocess.run([str(AARCH64_CC), *flags, "-I.", "driver.c", *code.sim_sources, "-o", "sim", "-lm"],
                   cwd=tmp_path, check=True, capture_output=True, timeout=600)
    np.asarray(initial_state(case.design), dtype=float).tofile(tmp_path / "z0.bin")
    dt = case.design.problem.simulation.dt
    subprocess.run([str(QEMU), "-L", "/usr/aarch64-linux-gnu", "./sim", "z0.bin", str(STEPS), str(SAVE_EVERY),
                    str(SEEDS[0]), repr(dt), "out.bin"], cwd=tmp_path, check=True, timeout=900)
    head, body = (tmp_path / "out.bin").read_bytes().split(b"\n", 1)
    status, step, saved = (int(v) for v in head.split())
    assert (status, step, saved) == (0, STEPS, STEPS // SAVE_EVERY + 1)
    there = np.frombuffer(body, dtype=np.float64).reshape(saved, -1)
    assert _same_bits(there, _single(case, case.built, SEEDS[0]))


def test_the_manifest_states_the_profile(case):
    manifest = json.loads(case.code.files["manifest.json"])
    assert manifest["compile_flags"]["strict"] == list(STRICT_FLAGS)
    assert "stlgen_libm.h" in case.code.files
    assert manifest["system_libm_calls"] == []   # every libm function the case study calls is stlgen's or exact
