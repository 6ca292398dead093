"""Errors for people: each names the offending item (agent, task, edge, line) and, for assumptions, its number."""
from __future__ import annotations


class StlgenError(Exception):
    """Base class of every error stlgen raises on purpose."""


class SpecError(StlgenError):
    """The problem description is malformed: names the file, line and item where known (CLI exit code 2)."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None):
        self.file = file
        self.line = line
        self.bare_message = message
        where = ""
        if file is not None:
            where = f"{file}:{line}: " if line is not None else f"{file}: "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(where + message)

    def located(self, file: str | None, line: int | None) -> "SpecError":
        """The same error with a file and line filled in where they were not known yet."""
        return SpecError(self.bare_message, file=self.file or file, line=self.line if self.line is not None else line)


class AssumptionError(StlgenError):
    """One of the paper's assumptions fails for this problem (CLI exit code 3)."""

    def __init__(self, number: int, message: str, *, hint: str | None = None):
        self.number = number
        self.hint = hint
        text = f"Assumption {number}: {message}"
        if hint:
            text += f" (hint: {hint})"
        super().__init__(text)


class TaskGraphCycleError(AssumptionError):
    """The task dependency graph has a directed cycle (Assumption 3)."""

    def __init__(self, cycle: list[str]):
        self.cycle = cycle
        path = " \u2192 ".join(list(cycle) + [cycle[0]])
        super().__init__(3, f"tasks of agents {path} form a cycle")


class BuildError(StlgenError):
    """The C compiler failed: carries its output and the failing file."""

    def __init__(self, message: str, *, output: str = "", path: str | None = None):
        self.output = output
        self.path = path
        super().__init__(f"{message}" + (f" [{path}]" if path else "") + (f"\n{output}" if output else ""))


class SimulationError(StlgenError):
    """A simulation could not run (bad arguments, missing build)."""


class OutputError(StlgenError):
    """An output folder or file cannot be written, or writing it would destroy what stlgen did not write
    (CLI exit code 2)."""


class ResultMismatchError(OutputError):
    """The files of a result folder do not belong to one run (a run was interrupted between two writes, or a
    file was changed afterwards): names the file whose content hash does not match the record."""


class _SpecErrorKind(SpecError):
    """A kind of SpecError that stays that kind when a file and line are filled in."""

    def located(self, file: str | None, line: int | None) -> "SpecError":
        return type(self)(self.bare_message, file=self.file or file, line=self.line if self.line is not None else line)


class LimitError(_SpecErrorKind):
    """An input exceeds a documented resource limit (spec size, formula length or nesting, memory of a run)."""


class NumericOverflowError(_SpecErrorKind):
    """An expression of the spec overflows double precision (a constant, a value or a derivative is +-inf)."""


class RunSettingsError(_SpecErrorKind, SimulationError):
    """A run's settings (dt, t_end, save_every, method, seed; from the spec or the command line) are invalid."""
