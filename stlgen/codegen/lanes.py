"""Structure-of-arrays ("lane") C kernels written from a CasADi SX function's instruction list.

A lane kernel evaluates one CasADi function for ``lanes`` independent argument sets at once: every input and
output is a buffer of ``nnz`` rows of ``lanes`` doubles (component-major, lane-minor), and the body is one
straight-line loop over the lanes. The lanes are the agents of one structure, times the runs of a batch
(Section 4's laws are the same for every agent of a structure; only the numbers differ, and they come in as
the parameter input). In the fast profile the loop carries ``#pragma omp simd`` and gcc maps exp, log, sin, ...
to glibc's vector libm; in the strict profile it is a plain scalar loop performing exactly the IEEE operations
of CasADi's own generated C, in the same order, so its results are bit-for-bit those of the CasADi kernel.
An *indexed* kernel reads some inputs and writes some outputs through index tables inside the lane loop (a single
run's large lane groups: no copies into contiguous buffers; vector gathers and scatters in the fast profile).
"""
from __future__ import annotations

import functools
from typing import Callable

import casadi as ca

from stlgen.errors import SpecError

#: from this many lanes on, the fast profile runs the 8-doubles-per-vector variant of a lane kernel (fewer
#: lanes run faster at 4 per vector: less remainder work)
WIDE_LANES = 16
#: lanes per chunk of an indexed kernel on a target without vector scatters (its buffers live on the stack)
CHUNK = 32
#: when an indexed kernel runs chunked: no AVX-512 (STLGEN_INDEXED_DIRECT keeps the direct loop: the tests' reference)
_CHUNKED_IF = "#if !defined(__AVX512F__) && !defined(STLGEN_INDEXED_DIRECT)"

_UNARY = {
    ca.OP_NEG: "(-{0})", ca.OP_EXP: "exp({0})", ca.OP_LOG: "log({0})", ca.OP_SQRT: "sqrt({0})",
    ca.OP_SQ: "({0}*{0})", ca.OP_TWICE: "(2.*{0})", ca.OP_SIN: "sin({0})", ca.OP_COS: "cos({0})",
    ca.OP_TAN: "tan({0})", ca.OP_ASIN: "asin({0})", ca.OP_ACOS: "acos({0})", ca.OP_ATAN: "atan({0})",
    ca.OP_NOT: "(!{0})", ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})", ca.OP_FABS: "fabs({0})",
    ca.OP_SIGN: "({0}<0 ? -1. : ({0}>0 ? 1. : {0}))", ca.OP_ERF: "erf({0})", ca.OP_INV: "(1./{0})",
    ca.OP_SINH: "sinh({0})", ca.OP_COSH: "cosh({0})", ca.OP_TANH: "tanh({0})", ca.OP_ASINH: "asinh({0})",
    ca.OP_ACOSH: "acosh({0})", ca.OP_ATANH: "atanh({0})", ca.OP_LOG1P: "log1p({0})", ca.OP_EXPM1: "expm1({0})",
    ca.OP_ASSIGN: "{0}",
}
_BINARY = {
    ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})", ca.OP_MUL: "({0}*{1})", ca.OP_DIV: "({0}/{1})",
    ca.OP_POW: "pow({0},{1})", ca.OP_CONSTPOW: "pow({0},{1})", ca.OP_LT: "({0}<{1})", ca.OP_LE: "({0}<={1})",
    ca.OP_EQ: "({0}=={1})", ca.OP_NE: "({0}!={1})", ca.OP_AND: "({0}&&{1})", ca.OP_OR: "({0}||{1})",
    ca.OP_FMOD: "fmod({0},{1})", ca.OP_COPYSIGN: "copysign({0},{1})", ca.OP_IF_ELSE_ZERO: "({0}?{1}:0)",
    ca.OP_FMIN: "fmin({0},{1})", ca.OP_FMAX: "fmax({0},{1})", ca.OP_ATAN2: "atan2({0},{1})",
    ca.OP_HYPOT: "hypot({0},{1})",
}


def _literal(value: float) -> str:
    text = repr(float(value))
    if text in ("nan", "inf", "-inf"):
        raise SpecError(f"non-finite constant {text} cannot be written to C")
    return text if ("e" in text or "." in text) else text + ".0"


def lane_declaration(symbol: str, indexed: bool = False) -> str:
    if indexed:
        return (f"void {symbol}(long lanes, const double *const *arg, const int *const *from, double *const *res, "
                "const int *const *to);")
    return f"void {symbol}(long lanes, const double *const *arg, double *const *res);"


class _LaneBody:
    """The lane loop's statements of one SX function, one per instruction, and what they use: the inputs read, the
    outputs written and the work variables w<j> assigned. ``load(k, c)`` and ``store(k, c)`` write the element of
    input or output k at nonzero c in lane i (default: in place, through the index tables when gathered or
    scattered)."""

    def __init__(self, gathered: frozenset[int], scattered: frozenset[int],
                 load: Callable[[int, int], str] | None = None, store: Callable[[int, int], str] | None = None) -> None:
        self.gathered, self.scattered = gathered, scattered
        self.load = load or self._load
        self.store = store or self._store
        self.statements: list[str] = []
        self.used_in: set[int] = set()
        self.used_out: set[int] = set()
        self.temps: set[int] = set()

    def _load(self, k: int, c: int) -> str:
        at = f"g{k}[{c} * lanes + i]" if k in self.gathered else f"{c} * lanes + i"
        return f"a{k}[{at}]"

    def _store(self, k: int, c: int) -> str:
        at = f"s{k}[{c} * lanes + i]" if k in self.scattered else f"{c} * lanes + i"
        return f"r{k}[{at}]"

    def assign(self, work: int, value: str) -> None:
        self.statements.append(f"w{work} = {value};")
        self.temps.add(work)


def _emit_input(body: _LaneBody, f: ca.Function, k: int, ins: list[int], outs: list[int]) -> None:
    body.used_in.add(ins[0])
    body.assign(outs[0], body.load(ins[0], ins[1]))


def _emit_output(body: _LaneBody, f: ca.Function, k: int, ins: list[int], outs: list[int]) -> None:
    body.used_out.add(outs[0])
    body.statements.append(f"{body.store(outs[0], outs[1])} = w{ins[0]};")


def instruction_c(f: ca.Function, k: int, operands: list[str] | tuple[str, ...], symbol: str) -> str:
    """The C expression of instruction k of ``f`` (a constant, a unary or a binary operation) on the C names
    ``operands`` of its inputs, as every lane loop writes it."""
    op = f.instruction_id(k)
    if op == ca.OP_CONST:
        return _literal(f.instruction_constant(k))
    if op in _UNARY:
        return _UNARY[op].format(*operands)
    if op in _BINARY:
        return _BINARY[op].format(*operands)
    raise SpecError(f"lane kernel {symbol}: CasADi operation {op} has no C form here")


def _emit_constant(body: _LaneBody, f: ca.Function, k: int, ins: list[int], outs: list[int]) -> None:
    body.assign(outs[0], _literal(f.instruction_constant(k)))


def _emit_unary(template: str, body: _LaneBody, f: ca.Function, k: int, ins: list[int], outs: list[int]) -> None:
    body.assign(outs[0], template.format(f"w{ins[0]}"))


def _emit_binary(template: str, body: _LaneBody, f: ca.Function, k: int, ins: list[int], outs: list[int]) -> None:
    body.assign(outs[0], template.format(f"w{ins[0]}", f"w{ins[1]}"))


_Emitter = Callable[[_LaneBody, ca.Function, int, list[int], list[int]], None]

#: CasADi SX operation code -> what writes its statement into the lane loop
_EMITTERS: dict[int, _Emitter] = {
    ca.OP_INPUT: _emit_input, ca.OP_OUTPUT: _emit_output, ca.OP_CONST: _emit_constant,
    **{op: functools.partial(_emit_unary, template) for op, template in _UNARY.items()},
    **{op: functools.partial(_emit_binary, template) for op, template in _BINARY.items()},
}


def _lane_body(f: ca.Function, symbol: str, gathered: frozenset[int], scattered: frozenset[int],
               load: Callable[[int, int], str] | None = None,
               store: Callable[[int, int], str] | None = None) -> _LaneBody:
    """One statement per instruction of ``f``, in CasADi's order."""
    body = _LaneBody(gathered, scattered, load, store)
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        emit = _EMITTERS.get(op)
        if emit is None:
            raise SpecError(f"lane kernel {symbol}: CasADi operation {op} has no C form here")
        emit(body, f, k, f.instruction_input(k), f.instruction_output(k))
    return body


def lane_statements(f: ca.Function, symbol: str, load: Callable[[int, int], str],
                    store: Callable[[int, int], str]) -> _LaneBody:
    """The lane loop's statements of ``f`` with its inputs read by ``load(k, c)`` and its outputs written by
    ``store(k, c)`` (another kernel form: :mod:`stlgen.codegen.row_kernels`)."""
    return _lane_body(f, symbol, frozenset(), frozenset(), load, store)


def _lane_head(f: ca.Function, body: _LaneBody, indexed: bool) -> list[str]:
    """The declarations before the lane loop: the input, output and index table pointers, and (void) for the unused."""
    head: list[str] = []
    for k in range(f.n_in()):
        if k in body.used_in:
            head.append(f"    const double *restrict a{k} = arg[{k}];")
            if k in body.gathered:
                head.append(f"    const int *restrict g{k} = from[{k}];")
    for k in range(f.n_out()):
        head.append(f"    double *restrict r{k} = res[{k}];")
        if k in body.scattered:
            head.append(f"    const int *restrict s{k} = to[{k}];")
    if indexed:
        head.append("    (void)from;")
        head.append("    (void)to;")
    head.append("    long i;")
    if not body.used_in:
        head.append("    (void)arg;")
    for k in range(f.n_out()):
        if k not in body.used_out:
            head.append(f"    (void)r{k};")
    return head


def lane_loop(body: _LaneBody, bound: str = "lanes") -> list[str]:
    """The loop over the lanes: the work variables' declarations (16 a line), then the statements."""
    loop = [f"    for (i = 0; i < {bound}; ++i) {{"]
    if body.temps:
        names = [f"w{j}" for j in sorted(body.temps)]
        for j in range(0, len(names), 16):
            loop.append("        double " + ", ".join(names[j:j + 16]) + ";")
    loop += ["        " + s for s in body.statements]
    if not body.statements:
        loop.append("        (void)i;")
    loop += ["    }"]
    return loop


def _chunked(f: ca.Function, symbol: str, body: _LaneBody, head: list[str], params: str) -> list[str]:
    """An indexed kernel's form for targets without AVX-512 (AVX2, aarch64): they have no vector scatter (and
    AVX2's gathers are slow), so gcc would leave the indexed lane loop scalar. The lanes go in chunks of CHUNK: the
    gathered inputs are copied into contiguous buffers, the lane loop runs on them vectorised, the scattered
    outputs are copied out. The same operations on the same values: bit for bit the indexed loop's results."""
    ins = [k for k in sorted(body.used_in) if k in body.gathered]
    outs = [k for k in sorted(body.used_out) if k in body.scattered]

    def load(k: int, c: int) -> str:
        return f"b{k}[{c} * {CHUNK} + i]" if k in body.gathered else f"a{k}[{c} * lanes + i0 + i]"

    def store(k: int, c: int) -> str:
        return f"q{k}[{c} * {CHUNK} + i]" if k in body.scattered else f"r{k}[{c} * lanes + i0 + i]"

    inner = _lane_body(f, symbol, body.gathered, body.scattered, load, store)
    lines = [f"static void {symbol}_chunked({params})", "{", *head, "    long i0, c;"]
    lines += [f"    double b{k}[{f.nnz_in(k) * CHUNK}];" for k in ins]
    lines += [f"    double q{k}[{f.nnz_out(k) * CHUNK}];" for k in outs]
    lines += [f"    for (i0 = 0; i0 < lanes; i0 += {CHUNK}) {{",
              f"        const long n = lanes - i0 < {CHUNK} ? lanes - i0 : {CHUNK};"]
    lines += [f"        for (c = 0; c < {f.nnz_in(k)}; ++c) for (i = 0; i < n; ++i) "
              f"b{k}[c * {CHUNK} + i] = a{k}[g{k}[c * lanes + i0 + i]];" for k in ins]
    lines += ["#if defined(STLGEN_SIMD) || defined(STLGEN_OWN_LIBM)", "#pragma omp simd", "#endif"]
    lines += ["    " + x for x in lane_loop(inner, "n")]
    lines += [f"        for (c = 0; c < {f.nnz_out(k)}; ++c) for (i = 0; i < n; ++i) "
              f"r{k}[s{k}[c * lanes + i0 + i]] = q{k}[c * {CHUNK} + i];" for k in outs]
    if not ins and not outs:
        lines.append("        (void)c;")
    return [_CHUNKED_IF, *lines, "    }", "}", "#endif", ""]


def lane_kernel(
        f: ca.Function, symbol: str, gathered: frozenset[int] = frozenset(),
        scattered: frozenset[int] = frozenset()) -> str:
    """C source of ``void symbol(long lanes, const double *const *arg, double *const *res)`` evaluating
    the SX function ``f`` lane by lane (arg[k][c * lanes + i] is nonzero c of input k in lane i).

    Indexed form (``gathered`` inputs or ``scattered`` outputs given): ``void symbol(long lanes, const double
    *const *arg, const int *const *from, double *const *res, const int *const *to)`` reads nonzero c of a gathered
    input k in lane i at arg[k][from[k][c * lanes + i]] and writes a scattered output k at res[k][to[k][c * lanes
    + i]]: the lane loop loads through the index tables itself (vector gathers and scatters in the fast profile)
    instead of the caller copying into contiguous buffers first. The same operations on the same values: the
    results are those of the plain form, bit for bit."""
    if not f.is_a("SXFunction"):
        raise SpecError(f"lane kernel {symbol}: {f.name()} is not an SX function")
    body = _lane_body(f, symbol, gathered, scattered)
    sig = ", ".join(f"{f.name_in(k)}[{f.nnz_in(k)}]" for k in range(f.n_in())) + " -> " + ", ".join(
        f"{f.name_out(k)}[{f.nnz_out(k)}]" for k in range(f.n_out()))
    indexed = bool(gathered or scattered)
    params = ("long lanes, const double *const *arg, const int *const *from, double *const *res, const int *const *to"
              if indexed else "long lanes, const double *const *arg, double *const *res")
    head = _lane_head(f, body, indexed)
    loop = lane_loop(body)
    chunked = _chunked(f, symbol, body, head, params) if indexed else []
    call = "lanes, arg, from, res, to" if indexed else "lanes, arg, res"
    dispatch = [_CHUNKED_IF, f"    {symbol}_chunked({call});", "    return;", "#endif"] if indexed else []
    return "\n".join([
        f"/* {symbol}: {sig} */",
        "#if defined(STLGEN_SIMD) && defined(__x86_64__)",
        f"/* {WIDE_LANES} lanes or more: 8 doubles per vector (AVX-512 where the target has it) */",
        '__attribute__((target("prefer-vector-width=512"), noinline))',
        f"static void {symbol}_wide({params})", "{",
        *head, "#pragma omp simd", *loop, "}", "#endif", "", *chunked,
        f"void {symbol}({params})", "{",
        *head, *dispatch,
        "#if defined(STLGEN_SIMD) && defined(__x86_64__)",
        f"    if (lanes >= {WIDE_LANES}) {{",
        f"        {symbol}_wide({call});",
        "        return;",
        "    }",
        "#endif",
        "#if defined(STLGEN_SIMD) || defined(STLGEN_OWN_LIBM)",
        "#pragma omp simd",
        "#endif",
        *loop, "}", ""])
