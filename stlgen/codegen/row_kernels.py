"""The batch form of a lane kernel: the runs of a batch are the lanes, and every slot of the group (agent, task or
estimate component) reads its inputs from, and writes its outputs to, the rows where they live.

A lane kernel (:mod:`stlgen.codegen.lanes`) reads component-major buffers of ``slots x runs`` lanes, so a batch
first gathers each input into such a buffer and scatters each output to its destination afterwards: copies of
whole rows of ``runs`` doubles at every Runge-Kutta stage, 9 % of a batch's time in the case study
(``benchmarks/single_run_profile.py --batch 128``, docs/performance.md). The row form skips them: for slot j it
points at row ``in_rows[j * n_in + e]`` of the frame for input element e (inputs in kernel order, nonzeros in
order) and at row ``out_rows[j * n_out + e]`` of output k's own buffer for output element e, and runs the lane loop
over the runs. The statements are the lane kernel's own (:func:`stlgen.codegen.lanes.lane_statements`), so every
lane gets the same operations on the same values: the bits of the copying form.

Restrictions the generator checks (:mod:`stlgen.codegen.targets.sim` falls back to the copies otherwise): no
output row is an input row of the group, and no two output elements share a row (the copying form reads all
inputs before any output is written; ``restrict`` promises the compiler the same).
"""
from __future__ import annotations

import casadi as ca

from stlgen.codegen.lanes import lane_loop, lane_statements
from stlgen.errors import SpecError

#: a batch of at least this many runs takes the row form (fewer: the copies, whose lane loop runs over
#: slots x runs and so stays vectorised when the runs alone would not fill a vector)
ROWS_RUNS = 8


def row_declaration(symbol: str) -> str:
    return (f"void {symbol}_rows(long runs, long slots, const double *in, const int *in_rows, double *const *out, "
            "const int *out_rows);")


def row_kernel(f: ca.Function, symbol: str) -> str:
    """C source of ``void symbol_rows(long runs, long slots, const double *in, const int *in_rows, double *const
    *out, const int *out_rows)``: for every slot j, the SX function ``f`` evaluated for the ``runs`` lanes of the
    rows given by the tables (see the module's docstring)."""
    if not f.is_a("SXFunction"):
        raise SpecError(f"lane kernel {symbol}: {f.name()} is not an SX function")
    in_start = [sum(f.nnz_in(q) for q in range(k)) for k in range(f.n_in())]
    out_start = [sum(f.nnz_out(q) for q in range(k)) for k in range(f.n_out())]
    n_in, n_out = f.nnz_in(), f.nnz_out()
    loads: dict[int, int] = {}     # input element -> its input k
    stores: dict[int, int] = {}    # output element -> its output k

    def load(k: int, c: int) -> str:
        loads[in_start[k] + c] = k
        return f"x{in_start[k] + c}[i]"

    def store(k: int, c: int) -> str:
        stores[out_start[k] + c] = k
        return f"y{out_start[k] + c}[i]"

    body = lane_statements(f, symbol, load, store)
    head = [f"        const int *ri = in_rows + j * {n_in}L;"] if loads else []
    head += [f"        const int *ro = out_rows + j * {n_out}L;"] if stores else []
    head += [f"        const double *restrict x{e} = in + (long)ri[{e}] * runs;" for e in sorted(loads)]
    head += [f"        double *restrict y{e} = out[{k}] + (long)ro[{e}] * runs;" for e, k in sorted(stores.items())]
    loop = ["    " + line for line in lane_loop(body, "runs")]
    return "\n".join([
        f"/* {symbol}_rows: the batch form of {symbol} (stlgen.codegen.row_kernels): slot j's input element e at",
        f" * row in_rows[j * {n_in} + e] of the frame, its output element e at row out_rows[j * {n_out} + e] of the",
        " * output's buffer */",
        "#if defined(STLGEN_SIMD) && defined(__x86_64__)",
        '__attribute__((target("prefer-vector-width=512")))',
        "#endif",
        f"void {symbol}_rows(long runs, long slots, const double *in, const int *in_rows, double *const *out, "
        "const int *out_rows)",
        "{",
        "    long j, i;",
        "    (void)in;",
        "    (void)in_rows;",
        "    (void)out;",
        "    (void)out_rows;",
        "    for (j = 0; j < slots; ++j) {",
        *head,
        "#if defined(STLGEN_SIMD) || defined(STLGEN_OWN_LIBM)",
        "#pragma omp simd",
        "#endif",
        *loop,
        "    }",
        "}",
        ""])


def row_tables(g, arg_names: tuple[str, ...], result_names: tuple[str, ...],
               out_buffer: dict[str, str]) -> tuple[list[int], list[str], list[int]] | None:
    """The row form of lane group ``g`` (:class:`stlgen.codegen.sim_plan.Group`): the frame row of every input
    element of every slot (slot-major), each output's buffer, and the row of every output element of every slot in
    its buffer; None when the group breaks a restriction of the module's docstring (the copies then stay).

    A gathered input element c of slot j comes from the gather's row c * m + j, any other from the group's own
    buffer (``g.rows[name] + c * m + j``); an output goes where its scatter sends it, else to the group's rows."""
    m = len(g.slots)

    def source(name: str, at: int) -> int:
        rows = g.gathers.get(name)
        return rows[at] if rows else g.rows[name] + at

    def dest(name: str, at: int) -> tuple[str, int]:
        rows = g.scatters.get(name)
        return (out_buffer[name], rows[at]) if rows else ("frame", g.rows[name] + at)

    in_rows = [source(name, c * m + j) for j in range(m) for name in arg_names for c in range(g.comps[name])]
    outs = [dest(name, c * m + j) for j in range(m) for name in result_names for c in range(g.comps[name])]
    written = set(outs)
    if len(written) != len(outs) or any(("frame", r) in written for r in in_rows):
        return None
    buffers = [out_buffer[name] if g.scatters.get(name) else "frame" for name in result_names]
    return in_rows, buffers, [r for _b, r in outs]
