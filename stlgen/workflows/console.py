"""The command line's own input and output, besides what its commands compute: the exit codes and errors as one
line naming their kind (:func:`fail`), each stage's progress line on stderr (:func:`stage`) and the type of a
``--dt`` that may be ``auto`` (:class:`StepSize`). Imports nothing heavy: ``stlgen --help`` loads it."""
from __future__ import annotations

import sys

import click

from stlgen.errors import AssumptionError, BuildError, OutputError, SimulationError, SpecError

EXIT_FAILED, EXIT_SPEC, EXIT_ASSUMPTION, EXIT_BUILD = 1, 2, 3, 4


#: characters str.splitlines() breaks a line at: an id or a path carrying one is printed escaped (\u2028)
LINE_BREAKS: dict[int, str] = {ord(c): f"\\u{ord(c):04x}" for c in "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"}


def one_line(text: str) -> str:
    return text.translate(LINE_BREAKS)


def echo_error(text: str, *, keep_output: bool = False) -> None:
    """One line (a BuildError's compiler output, ``keep_output``, follows it on its own lines)."""
    head, sep, rest = text.partition("\n")
    if not keep_output:
        head, sep, rest = text, "", ""
    click.echo(one_line(head) + sep + rest, err=True)


def fail(exc: Exception) -> None:
    """Print ``exc`` as one line naming its kind and exit with its code (no traceback)."""
    if isinstance(exc, (SpecError, OutputError)):
        code = EXIT_SPEC
    elif isinstance(exc, AssumptionError):
        code = EXIT_ASSUMPTION
    elif isinstance(exc, BuildError):
        code = EXIT_BUILD
    elif isinstance(exc, SimulationError):
        code = EXIT_SPEC
    elif isinstance(exc, OSError):
        where = f": {exc.filename}" if exc.filename else ""
        echo_error(f"OSError: {exc.strerror or exc}{where}")
        sys.exit(EXIT_SPEC)
    elif isinstance(exc, (MemoryError, RecursionError)):
        click.echo(f"{type(exc).__name__}: the input needs more memory or depth than this machine gives "
                   "(see the README's limits)", err=True)
        sys.exit(EXIT_SPEC)
    else:
        echo_error(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)")
        sys.exit(EXIT_FAILED)
    echo_error(f"{type(exc).__name__}: {exc}", keep_output=isinstance(exc, BuildError))
    sys.exit(code)


class StepSize(click.ParamType):
    """A positive step in seconds, or ``auto`` (the certified step, :func:`stlgen.verify.certify.resolve_dt`)."""

    name = "DT|auto"

    def convert(self, value, param, ctx):
        if value is None or isinstance(value, float) or value == "auto":
            return value
        if str(value).strip().lower() == "auto":
            return "auto"
        try:
            step = float(value)
        except ValueError:
            self.fail(f"{value!r} is neither a number of seconds nor 'auto'", param, ctx)
        if not step > 0:
            self.fail(f"{value!r} must be > 0 (or 'auto')", param, ctx)
        return step


#: what each pipeline stage does, as its progress line says
STAGES = {
    "load": "reading the spec",
    "check": "analysis: clusters, k, k-hop observers",
    "design": "design: observer funnels, error bounds, tightenings, control funnels",
    "laws": "control and observer laws (CasADi)",
    "generate": "generating C",
    "build": "compiling C (or reusing the build cache)",
    "simulate": "simulating",
    "verify": "verifying the tasks on the true states",
    "figures": "drawing figures",
}


def stage(name: str) -> None:
    """Progress: one line on stderr as each stage starts (stdout stays the result, e.g. JSON)."""
    if name.startswith("figures: "):
        click.echo(f"stlgen: drawing {name.split(': ', 1)[1]} ...", err=True)
    else:
        click.echo(f"stlgen: {STAGES.get(name, name)} ...", err=True)
