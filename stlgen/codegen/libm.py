"""stlgen's own elementary functions (``templates/libm.h.j2``, written into every generated folder as
``stlgen_libm.h``): the strict profile maps the C names ``exp``, ``log``, ``log1p``, ``sin``, ``cos``, ``atan``,
``tanh``, ``fmin`` and ``fmax`` onto them, so that the closed loop of Section 4 (eqs. (observer dynamics), (agent's
input), (agent's dynamic)) gives the same bits in a single run and in every lane of a batch, on any x86-64 (with
or without AVX2, AVX-512, FMA, whatever glibc's CPU dispatch picks) and on aarch64. Error bounds and the sampling
plan that tests them: docs/numerics.md, tests/codegen/test_libm.py.

Every other libm function a kernel may call (tan, asin, pow, ...) stays the C library's: :func:`system_calls`
names those of a generated text, and the manifest lists them (their bits then depend on the machine).
"""
from __future__ import annotations

import re

from stlgen import __version__
from stlgen.codegen.c_text import _environment

#: the generated header's file name
LIBM_HEADER = "stlgen_libm.h"
#: the C functions the header owns (all of them within 1 ulp; fmin and fmax exact)
OWNED = ("exp", "log", "log1p", "sin", "cos", "atan", "tanh", "fmin", "fmax")
#: C library functions whose results IEEE 754 fixes to the bit (correctly rounded or exact): any libm gives them
EXACT = ("sqrt", "fabs", "floor", "ceil", "copysign", "fmod")
#: what CasADi's code generator and :mod:`stlgen.codegen.lanes` may call besides
_CALL = re.compile(r"(?<![\w.])(exp|log|log1p|sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|tanh|asinh|acosh|atanh|"
                   r"erf|expm1|pow|hypot|fmin|fmax|sqrt|fabs|floor|ceil|copysign|fmod)\s*\(")
_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_TANH = re.compile(r"\bT(\d+) = (-?[0-9.e+-]+)")


def libm_header_text() -> str:
    """The text of ``stlgen_libm.h`` (deterministic: the same for every problem)."""
    return _environment().get_template("libm.h.j2").render(version=__version__)


def system_calls(c_text: str) -> tuple[str, ...]:
    """The libm functions ``c_text`` calls that are neither owned by stlgen nor exact by IEEE 754, sorted: the ones
    whose results depend on the machine's C library."""
    called = set(_CALL.findall(_COMMENT.sub("", c_text)))
    return tuple(sorted(called - set(OWNED) - set(EXACT)))


def tanh_coefficients() -> tuple[float, ...]:
    """P's coefficients of the header's tanh, lowest degree first (tests/codegen/test_libm.py fits them again)."""
    text = libm_header_text()
    body = text[text.index("double stlgen_tanh("):]
    found = sorted((int(k), float(v)) for k, v in _TANH.findall(body[:body.index("}")]))
    return tuple(v for _k, v in found)
