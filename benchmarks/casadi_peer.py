"""The hand-written peer of the benchmarks: the same closed loop (``stlgen.laws.closed_loop.stacked_rhs``, built from
the
same CasADi kernels) as ONE CasADi function for a whole classic RK4 step, C from CasADi's own code generator,
driven by a plain C ``for`` loop, compiled with gcc. This is what a user writes by hand with CasADi codegen.

    loop = build_peer(laws, dt, flags, workdir); seconds, z_final = loop(z0, w)   # w: steps x n_w, held per step

The loop is timed inside C in CPU time of the process (CLOCK_PROCESS_CPUTIME_ID).
"""
from __future__ import annotations

import ctypes
import subprocess
import time
from pathlib import Path

import casadi as ca
import numpy as np

LOOP_C = r"""
#include <time.h>
int peer_step(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
static casadi_real work[%(sz_w)d + 1];
double peer_run(const double *z0, const double *w, long steps, double dt, double *z)
{
    double t, zn[%(n_z)d];
    const casadi_real *arg[3];
    casadi_real *res[1];
    struct timespec a, b;
    long s;
    int k;
    for (k = 0; k < %(n_z)d; ++k) z[k] = z0[k];
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
    for (s = 0; s < steps; ++s) {
        t = (double)s * dt;
        arg[0] = z;
        arg[1] = &t;
        arg[2] = w + s * %(n_w)d;
        res[0] = zn;
        peer_step(arg, res, 0, work, 0);
        for (k = 0; k < %(n_z)d; ++k) z[k] = zn[k];
    }
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
    return (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
}
"""


def rk4_step(laws, dt: float) -> ca.Function:
    """z_{k+1} = RK4 step of the stacked closed loop, w held over the step (as the generated simulation)."""
    from stlgen.laws.closed_loop import stacked_rhs
    from stlgen.laws.layout import make_layout

    lay = make_layout(laws.design)
    f = stacked_rhs(laws)
    z, t, w = ca.SX.sym("z", lay.n_z), ca.SX.sym("t"), ca.SX.sym("w", lay.n_x)
    k1 = f(t, z, w)[0]
    k2 = f(t + 0.5 * dt, z + 0.5 * dt * k1, w)[0]
    k3 = f(t + 0.5 * dt, z + 0.5 * dt * k2, w)[0]
    k4 = f(t + dt, z + dt * k3, w)[0]
    return ca.Function("peer_step", [z, t, w], [z + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)], {"cse": True})


def build_peer(laws, dt: float, flags: list[str], workdir: Path):
    """Generate and compile the peer; returns run(z0, w) -> (loop seconds measured in C, final z)."""
    step = rk4_step(laws, dt)
    workdir.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator("peer_step.c", {"static_aux": True, "with_header": False})
    gen.add(step)
    src = workdir / "peer_step.c"
    src.write_text(gen.dump() + LOOP_C % {"sz_w": step.sz_w(), "n_z": step.nnz_in(0), "n_w": step.nnz_in(2)})
    so = workdir / f"peer_{abs(hash(tuple(flags)))}.so"
    start = time.perf_counter()
    subprocess.run(["gcc", *flags, "-g0", "-fPIC", "-shared", "-o", str(so), str(src), "-lm"], check=True)
    compile_s = time.perf_counter() - start
    lib = ctypes.CDLL(str(so))
    lib.peer_run.restype = ctypes.c_double
    dp = ctypes.POINTER(ctypes.c_double)
    lib.peer_run.argtypes = [dp, dp, ctypes.c_long, ctypes.c_double, dp]
    n_z = step.nnz_in(0)

    def run(z0: np.ndarray, w: np.ndarray):
        z0 = np.ascontiguousarray(z0, dtype=float)
        w = np.ascontiguousarray(w, dtype=float)
        z = np.zeros(n_z)
        seconds = lib.peer_run(z0.ctypes.data_as(dp), w.ctypes.data_as(dp), w.shape[0], dt, z.ctypes.data_as(dp))
        return seconds, z

    run.compile_s = compile_s
    return run
