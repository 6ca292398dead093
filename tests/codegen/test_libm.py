"""stlgen's own elementary functions (templates/libm.h.j2, docs/numerics.md "Elementary functions"): error
bounds against mpmath, the special values, and the same bits in every build (scalar loop, SSE2 and AVX2 vector
loops, glibc's CPU dispatch masked, aarch64 under qemu-user).

Sampling plan, from where each function's error can come from:
- the polynomial or rational kernel on the reduced interval: dense uniform samples of the interval the kernel
  sees (exp: |r| <= ln2/2, i.e. x in [-1, 1] covers n = -1, 0, 1; log: m in [sqrt(2)/2, sqrt(2)); sin, cos: x in
  [-4, 4] covers every quadrant's kernel; atan: each of fdlibm's five intervals up to 3; tanh: both branches);
- the argument reduction, whose error grows with n: log-uniform magnitudes over every binade of the domain
  (subnormals to the largest double), and for sin and cos the doubles nearest to multiples of pi/2 (the worst
  cancellation) up to the reduction's limit 2^20 pi/2;
- the reconstruction: exp's results near the underflow threshold (subnormal results, one rounding) and the
  overflow threshold; log of subnormals; the branch switches (atan's 0.4375, 0.6875, 1.1875, 2.4375, tanh's 0.9)
  from both sides.
"""
from __future__ import annotations

import math
import shutil
import subprocess

import mpmath
import numpy as np
import pytest

from stlgen.codegen.libm import LIBM_HEADER, OWNED, libm_header_text

mpmath.mp.prec = 120
NAMES = ("exp", "log", "log1p", "sin", "cos", "atan", "tanh")
REFERENCE = {"exp": mpmath.exp, "log": mpmath.log, "log1p": mpmath.log1p, "sin": mpmath.sin, "cos": mpmath.cos,
             "atan": mpmath.atan, "tanh": mpmath.tanh}
#: the bound every function is held to, in units in the last place of the exact result. derived: fdlibm states its
#: functions within 1 ulp; tanh (not fdlibm's) is held to the same bound, which is this test's own (docs/numerics.md)
ULP_BOUND = 1.0
TRIG_MAX = 2.0 ** 20 * math.pi / 2
FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math"]
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "stlgen_libm.h"
#define F1(name) static void v_##name(long n, const double *restrict x, double *restrict y) { \
    _Pragma("omp simd") for (long i = 0; i < n; i++) y[i] = stlgen_##name(x[i]); }
F1(exp) F1(log) F1(log1p) F1(sin) F1(cos) F1(atan) F1(tanh)
int main(int argc, char **argv)
{
    void (*fs[])(long, const double *restrict, double *restrict) = {v_exp, v_log, v_log1p, v_sin, v_cos, v_atan,
                                                                     v_tanh};
    FILE *f = fopen(argv[1], "rb"), *o = fopen(argv[2], "wb");
    long n;
    double *x, *y;
    if (argc != 3 || !f || !o || fseek(f, 0, SEEK_END) != 0) return 2;
    n = ftell(f) / 8;
    rewind(f);
    x = malloc(n * 8);
    y = malloc(n * 8);
    if (!x || !y || fread(x, 8, n, f) != (size_t)n) return 3;
    for (int k = 0; k < 7; k++) {
        fs[k](n, x, y);
        if (fwrite(y, 8, n, o) != (size_t)n) return 4;
    }
    return fclose(o) != 0;
}
"""


def _rng():
    return np.random.default_rng(20261223)


def _log_uniform(rng, lo, hi, n, signed=False):
    x = np.exp2(rng.uniform(math.log2(lo), math.log2(hi), n))
    return x * rng.choice([-1.0, 1.0], n) if signed else x


def _near_multiples_of_half_pi(n_max: int, count: int, rng) -> np.ndarray:
    """The doubles nearest to n pi/2 (and their neighbours) for n up to n_max: where the reduction cancels most."""
    ns = np.unique(np.concatenate([np.arange(1, 64), rng.integers(1, n_max, count)]))
    half_pi = mpmath.pi / 2
    out = []
    for n in ns:
        v = float(n * half_pi)
        out += [v, np.nextafter(v, 0.0), np.nextafter(v, np.inf)]
    return np.array(out)


def samples(name: str, n: int = 4000) -> np.ndarray:
    rng = _rng()
    tiny, big = 5e-324, 1.7976931348623157e308
    if name == "exp":
        parts = [rng.uniform(-1, 1, n), rng.uniform(-745.2, 709.79, n), _log_uniform(rng, tiny, 1, n, True),
                 rng.uniform(-745.14, -708.3, n // 2), rng.uniform(709.0, 709.782712893384, n // 4)]
    elif name == "log":
        parts = [rng.uniform(math.sqrt(0.5), math.sqrt(2), n), _log_uniform(rng, tiny, big, n),
                 1 + _log_uniform(rng, 1e-16, 0.4, n, True), _log_uniform(rng, tiny, 2.2250738585072014e-308, n // 4)]
    elif name == "log1p":
        parts = [rng.uniform(-0.3, 0.42, n), _log_uniform(rng, 1e-300, big, n), -_log_uniform(rng, 1e-300, 1, n),
                 -1 + _log_uniform(rng, 1e-16, 0.5, n // 4), rng.uniform(0.4, 3, n // 2)]
    elif name in ("sin", "cos"):
        parts = [rng.uniform(-4, 4, n), _log_uniform(rng, tiny, TRIG_MAX, n, True),
                 _near_multiples_of_half_pi(2 ** 20, n // 4, rng)]
    elif name == "atan":
        edges = np.array([0.4375, 0.6875, 1.1875, 2.4375])
        parts = [rng.uniform(-3, 3, n), _log_uniform(rng, tiny, big, n, True),
                 (edges[:, None] * (1 + rng.uniform(-1e-3, 1e-3, (4, n // 16)))).ravel()]
    else:  # tanh
        parts = [rng.uniform(-3, 3, n), _log_uniform(rng, tiny, 25, n, True), rng.uniform(0.89, 0.91, n // 4)]
    return np.concatenate(parts)


SPECIALS = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 2.2250738585072014e-308,
                     1.7976931348623157e308, -1.7976931348623157e308, 1.0, -1.0, 709.782712893384,
                     709.7827128933841, -745.1332191019411, -745.1332191019412, -708.4, np.nextafter(-1.0, 0.0)])


def _build(tmp_path, name: str, cc: str, extra: list[str]) -> str:
    (tmp_path / "stlgen_libm.h").write_text(libm_header_text(), encoding="utf-8")
    (tmp_path / "driver.c").write_text(DRIVER, encoding="utf-8")
    exe = tmp_path / name
    subprocess.run([cc, *FLAGS, *extra, "driver.c", "-o", str(exe)], cwd=tmp_path, check=True,
                   capture_output=True, text=True)
    return str(exe)


def _run(cmd: list[str], tmp_path, x: np.ndarray, env=None) -> np.ndarray:
    inp, out = tmp_path / "in.bin", tmp_path / f"out-{abs(hash(tuple(cmd)))}.bin"
    x.astype(np.float64).tofile(inp)
    subprocess.run([*cmd, str(inp), str(out)], check=True, env=env, timeout=600)
    return np.fromfile(out, dtype=np.float64).reshape(len(NAMES), len(x))


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("libm")
    return {"avx2 or native vectors": _build(tmp, "native", "gcc", ["-march=native", "-fopenmp-simd"]),
            "SSE2 vectors": _build(tmp, "sse2", "gcc", ["-march=x86-64", "-fopenmp-simd"]),
            "scalar": _build(tmp, "scalar", "gcc", ["-march=x86-64", "-fno-tree-vectorize"]), "dir": str(tmp)}


def _inputs() -> np.ndarray:
    return np.concatenate([*(samples(n, 1500) for n in NAMES), SPECIALS])


def ulp_error(y: float, x: float, f) -> float:
    exact = f(mpmath.mpf(x))
    if exact == 0:
        return 0.0 if y == 0 else math.inf
    e = max(int(mpmath.floor(mpmath.log(abs(exact), 2))), -1022)
    return float(abs(mpmath.mpf(y) - exact) / mpmath.ldexp(1, e - 52))


@pytest.mark.parametrize("name", NAMES)
def test_error_at_most_one_ulp_over_the_sampling_plan(builds, tmp_path, name):
    x = samples(name)
    if name in ("sin", "cos"):
        x = x[np.abs(x) <= TRIG_MAX]
    y = _run([builds["avx2 or native vectors"]], tmp_path, x)[NAMES.index(name)]
    errors = np.array([ulp_error(float(b), float(a), REFERENCE[name]) for a, b in zip(x, y, strict=True)])
    worst = int(np.argmax(errors))
    assert errors[worst] <= ULP_BOUND, (name, float(x[worst]), float(errors[worst]))


def _expected(name: str, x: float) -> float:
    with np.errstate(all="ignore"):
        if name in ("sin", "cos") and math.isfinite(x) and abs(x) > TRIG_MAX:
            return math.nan   # documented: beyond the reduction's limit
        if math.isnan(x) or math.isinf(x) or x == 0 or name in ("log", "log1p") and x <= -1 + (name == "log"):
            return float(getattr(np, {"atan": "arctan"}.get(name, name))(x))
        return float(mpmath.mpf(REFERENCE[name](mpmath.mpf(x))))


def test_special_values(builds, tmp_path):
    y = _run([builds["avx2 or native vectors"]], tmp_path, SPECIALS)
    for k, name in enumerate(NAMES):
        for x, got in zip(SPECIALS, y[k], strict=True):
            want = _expected(name, float(x))
            if math.isnan(want):
                assert math.isnan(got), (name, x, got)
            elif want == 0 or math.isinf(want):
                assert got == want and math.copysign(1, got) == math.copysign(1, want), (name, x, got, want)
            else:
                assert abs(got - want) <= np.spacing(abs(want)), (name, x, got, want)


def test_sin_cos_are_nan_beyond_the_reduction_limit(builds, tmp_path):
    x = np.array([np.nextafter(TRIG_MAX, np.inf), 1e7, -1e300])
    y = _run([builds["avx2 or native vectors"]], tmp_path, x)
    assert np.isnan(y[NAMES.index("sin")]).all() and np.isnan(y[NAMES.index("cos")]).all()


def test_same_bits_in_every_x86_64_build_and_with_glibc_dispatch_masked(builds, tmp_path):
    import os

    x = _inputs()
    runs = {k: _run([v], tmp_path, x).view(np.uint64) for k, v in builds.items() if k != "dir"}
    masked = dict(os.environ, GLIBC_TUNABLES="glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4,-AVX512F")
    runs["glibc dispatch masked"] = _run([builds["scalar"]], tmp_path, x, env=masked).view(np.uint64)
    first = next(iter(runs.values()))
    for k, v in runs.items():
        assert np.array_equal(v, first), k


AARCH64_CC, QEMU = shutil.which("aarch64-linux-gnu-gcc"), shutil.which("qemu-aarch64")


@pytest.mark.skipif(AARCH64_CC is None or QEMU is None,
                    reason="aarch64-linux-gnu-gcc and qemu-aarch64 (apt: gcc-aarch64-linux-gnu qemu-user) absent")
def test_same_bits_on_aarch64(builds, tmp_path):
    exe = _build(tmp_path, "aarch64", str(AARCH64_CC), ["-fopenmp-simd"])
    x = _inputs()
    here = _run([builds["avx2 or native vectors"]], tmp_path, x).view(np.uint64)
    there = _run([str(QEMU), "-L", "/usr/aarch64-linux-gnu", exe], tmp_path, x).view(np.uint64)
    assert np.array_equal(here, there)


def test_tanh_polynomial_is_the_fit_it_claims():
    """The tanh coefficients in the header are the degree-15 Chebyshev fit of (tanh(sqrt z) - sqrt z) / z^(3/2)
    on [0, 0.81], derived again here (mpmath, 200 bits) and rounded to the nearest double."""
    from stlgen.codegen.libm import tanh_coefficients

    mpmath.mp.prec = 200
    try:
        def f(z):
            s = mpmath.sqrt(z)
            return mpmath.mpf(-1) / 3 if z == 0 else (mpmath.tanh(s) - s) / (z * s)

        fit = [float(c) for c in mpmath.chebyfit(f, [0, mpmath.mpf("0.81")], 16)][::-1]
    finally:
        mpmath.mp.prec = 120
    assert tanh_coefficients() == tuple(fit)


def test_the_header_maps_every_owned_function():
    text = libm_header_text()
    for name in OWNED:
        assert f"#define {name}(" in text and f"stlgen_{name}(" in text
    assert LIBM_HEADER == "stlgen_libm.h"


def test_system_calls_names_the_functions_the_header_does_not_own():
    from stlgen.codegen.libm import system_calls

    text = "a = tan(x) + exp(x) * sqrt(y); b = pow(a, 2.0); /* asin( in a comment */ c = fmin(a, b);"
    assert system_calls(text) == ("pow", "tan")
    assert system_calls("q = casadi_exp(x); r = log1p(x);") == ()
