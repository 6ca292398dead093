"""Problems built with the Python API, shared by the tests (the paper's case study and small variants)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np

from stlgen import stl
from stlgen.problem.agent import make_agent
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.options import ObserverOptions
from stlgen.problem.problem import Problem, Task

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"


def paper_agent(aid, x0, model="paper"):
    """The case study's dynamics (Section 5): f(x) nonlinear drift, g(x) a rotation by 0.5 x_2."""
    x = ca.SX.sym("x", 2)
    f = [x[0] + 2 * x[1] + 0.6 * ca.atan(x[0]) + 0.3 * ca.tanh(0.8 * x[1]),
         3 * x[0] + 4 * x[1] + 0.5 * ca.sin(0.7 * x[0] + 0.2 * x[1]) + 0.4 * ca.atan(0.5 * x[1])]
    g = [[ca.cos(0.5 * x[1]), -ca.sin(0.5 * x[1])], [ca.sin(0.5 * x[1]), ca.cos(0.5 * x[1])]]
    return make_agent(aid, f, g, x, x0, ("p1", "p2"), model)


def integrator_agent(aid, x0):
    """x' = u in R^n (any n)."""
    n = len(x0)
    x = ca.SX.sym("x", n)
    return make_agent(aid, ca.SX.zeros(n), ca.SX.eye(n), x, x0, tuple(f"q{k}" for k in range(n)), f"integrator{n}")


X0 = {"1": (-4.0, 5.0), "2": (-6.0, -2.0), "3": (0.0, -5.0), "4": (6.0, -3.0), "5": (5.0, 4.0)}
EDGES = (("1", "2"), ("1", "3"), ("2", "3"), ("3", "4"), ("4", "5"))


def case_study_tasks():
    def near(a, b, c):
        return stl.near(a, b, c, squared=True, dimension=2)
    return (
        Task("1", stl.always(1, 2, stl.ball("1", [0, 2], 7), near("1", "2", 26.75), near("1", "3", 70.05))),
        Task("2", stl.always(1, 2, near("2", "3", 26.75), near("2", "4", 70.05), near("2", "5", 70.05))),
        Task("3", stl.always(1, 2, stl.ball("3", [-1.175, -1.618], 7, squared=True))),
        Task("4", stl.always(1, 2, near("4", "5", 26.75))),
        Task("5", stl.always(1, 2, stl.ball("5", [1.9, 0.618], 7, squared=True))),
    )


def initial_estimates(agents, khop, scale=0.5):
    """True initial state plus a deterministic offset of length ``scale`` per estimator."""
    est, k = {}, 0
    for i in agents:
        for r in khop[i]:
            x = np.array(X0[r])
            off = scale * np.array([np.cos(1.3 * k + 0.4), np.sin(1.3 * k + 0.4)])
            est[(i, r)] = tuple(float(v) for v in np.round(x + off, 2))
            k += 1
    return est


def case_study(scale=0.5, **changes) -> Problem:
    """The paper's case study through the Python API (graph per docs/numerics.md: 1-2, 1-3, 2-3, 3-4, 4-5)."""
    from stlgen.analysis.graphs import analyse

    agents = tuple(paper_agent(a, X0[a]) for a in "12345")
    p = Problem("zaccherini2025", agents, EDGES, case_study_tasks(), disturbance=Disturbance("uniform", 6.0, 1))
    est = initial_estimates(p.agent_ids, analyse(p).khop_neighbors, scale)
    return dataclasses.replace(p, initial_estimates=est, **changes)


def slow_observer(problem: Problem, decay=0.5) -> Problem:
    return dataclasses.replace(problem, design=dataclasses.replace(
        problem.design, observer=ObserverOptions(decay=decay, floor=problem.design.observer.floor)))


def compiled_casadi_function(f: ca.Function, directory: Path):
    """CasADi's own generated C of ``f`` (its code generator, static_aux), compiled with the strict profile's flags
    and stlgen's elementary functions (stlgen.codegen.libm), loaded with ctypes: ``call(*inputs) -> outputs`` (dense
    numpy vectors). The bit-for-bit reference of the lane kernels: the same IEEE operations with the same libm."""
    import ctypes
    import subprocess

    from stlgen.codegen.flags import STRICT_FLAGS
    from stlgen.codegen.libm import LIBM_HEADER, libm_header_text

    directory.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator("stacked.c", {"static_aux": True, "with_header": False, "casadi_int": "int"})
    gen.add(f)
    text = gen.dump().replace("#include <math.h>\n", f'#include <math.h>\n#include "{LIBM_HEADER}"\n', 1)
    (directory / "stacked.c").write_text(text, encoding="utf-8")
    (directory / LIBM_HEADER).write_text(libm_header_text(), encoding="utf-8")
    subprocess.run(["gcc", *STRICT_FLAGS, "-fPIC", "-shared", "stacked.c", "-o", "stacked.so", "-lm"],
                   cwd=directory, check=True, capture_output=True)
    lib = ctypes.CDLL(str(directory / "stacked.so"))
    fn = getattr(lib, f.name())
    n_arg, n_res, n_iw, n_w = f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()
    pointer = ctypes.POINTER(ctypes.c_double)

    def call(*inputs):
        ins = [np.ascontiguousarray(np.asarray(v, dtype=float).ravel()) for v in inputs]
        outs = [np.zeros(f.nnz_out(k)) for k in range(f.n_out())]
        arg = (pointer * max(n_arg, 1))(*[a.ctypes.data_as(pointer) for a in ins])
        res = (pointer * max(n_res, 1))(*[r.ctypes.data_as(pointer) for r in outs])
        iw, w = (ctypes.c_int * max(n_iw, 1))(), (ctypes.c_double * max(n_w, 1))()
        if fn(arg, res, iw, w, 0) != 0:
            raise RuntimeError(f"{f.name()} failed")
        return outs

    return call
