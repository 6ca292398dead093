"""Resource limits and the one check of a run's settings, for the spec's values and the command line's overrides.

Limits (checked before the work they guard starts; each breach is a :class:`~stlgen.errors.LimitError`, exit 2):

- a spec file is a regular file (a FIFO or a device is refused before a byte is read) of at most
  :data:`MAX_SPEC_BYTES` (read no further);
- one expression or task formula is at most :data:`MAX_TEXT_CHARS` characters and nests parentheses and
  brackets at most :data:`MAX_NESTING` deep;
- a Monte Carlo campaign has at most :data:`MAX_RUNS` runs and :data:`MAX_JOBS` local workers, a spec or a
  scenario at most :data:`MAX_AGENTS` agents, the worst-case gradient family at most :data:`MAX_PASSES` passes;
- a run takes at most :data:`MAX_STEPS` steps, and the arrays it saves (samples x stored values x 8 bytes)
  at most :func:`max_run_bytes` (``$STLGEN_MAX_RUN_BYTES``, default 2 GiB).

A run's settings (:func:`check_run_settings`): ``dt`` and ``t_end`` finite and > 0, ``dt <= t_end``, ``t_end`` a
whole number of steps (within 1e-9 relative; it is never cut short silently), ``save_every`` an integer in
[1, steps], the integrator one of euler/rk2/rk4, the disturbance seed an integer in [0, 2^63).
"""
from __future__ import annotations

import math
import os

from stlgen.errors import LimitError, RunSettingsError
from stlgen.problem.settings import INTEGRATORS

MAX_SPEC_BYTES = 16 * 2**20
MAX_TEXT_CHARS = 20_000
MAX_NESTING = 1000
MAX_STEPS = 10**9
MAX_RUNS = 10**6          # runs of one Monte Carlo campaign (each a row kept in memory and in runs.csv)
MAX_AGENTS = 50_000       # agents of a spec or a scenario (a chain of 50,000 is a 12 MiB spec)
MAX_JOBS = 1024           # local worker processes
MAX_PASSES = 100          # passes of the worst-case gradient family
SEED_LIMIT = 2**63
DEFAULT_RUN_BYTES = 2 * 2**30


def max_run_bytes() -> int:
    """The memory cap of a run's saved arrays: ``$STLGEN_MAX_RUN_BYTES`` or 2 GiB."""
    text = os.environ.get("STLGEN_MAX_RUN_BYTES", "")
    try:
        return int(text) if text else DEFAULT_RUN_BYTES
    except ValueError:
        raise RunSettingsError(f"STLGEN_MAX_RUN_BYTES must be a number of bytes, got {text!r}") from None


def check_text(text: str, what: str) -> None:
    """Length and nesting of one expression or formula (before it is parsed)."""
    if len(text) > MAX_TEXT_CHARS:
        raise LimitError(f"{what}: {len(text)} characters, more than the limit of {MAX_TEXT_CHARS}")
    depth = deepest = 0
    for ch in text:
        if ch in "([":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in ")]":
            depth -= 1
    if deepest > MAX_NESTING:
        raise LimitError(f"{what}: parentheses nested {deepest} deep, more than the limit of {MAX_NESTING}")


def _number(value, name: str, *, integer: bool = False):
    if isinstance(value, bool):
        raise RunSettingsError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise RunSettingsError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise RunSettingsError(f"{name} must be finite, got {value!r}")
    if integer:
        if number != int(number) or (isinstance(value, float) and abs(value) >= 2**53):
            raise RunSettingsError(f"{name} must be an integer, got {value!r}")
        return int(value)
    return number


def check_run_settings(dt, t_end, save_every, method, seed, *, names=None) -> tuple[float, float, int, str, int, int]:
    """``(dt, t_end, save_every, method, seed, steps)`` after the checks of the module text; ``names`` maps a
    setting to how the user wrote it (``{"dt": "--dt"}``) for the messages."""
    names = {k: (names or {}).get(k, k) for k in ("dt", "t_end", "save_every", "method", "seed")}
    dt = _number(dt, names["dt"])
    t_end = _number(t_end, names["t_end"])
    if dt <= 0:
        raise RunSettingsError(f"{names['dt']} must be > 0, got {dt:g}")
    if t_end <= 0:
        raise RunSettingsError(f"{names['t_end']} must be > 0, got {t_end:g}")
    if dt > t_end:
        raise RunSettingsError(f"{names['dt']} = {dt:g} is larger than {names['t_end']} = {t_end:g}: not one step fits")
    ratio = t_end / dt
    if ratio > MAX_STEPS:
        raise LimitError(f"{names['t_end']} / {names['dt']} = {ratio:.4g} steps, more than the limit of "
                         f"{MAX_STEPS:.0e}")
    steps = int(round(ratio))
    if abs(steps * dt - t_end) > 1e-9 * t_end:
        lo, hi = math.floor(ratio) * dt, math.ceil(ratio) * dt
        raise RunSettingsError(f"{names['t_end']} = {t_end:g} is not a whole number of steps of {names['dt']} = {dt:g} "
                        f"(the nearest are {lo:.10g} and {hi:.10g}); runs are never cut short silently")
    save_every = _number(save_every, names["save_every"], integer=True)
    if not 1 <= save_every <= steps:
        raise RunSettingsError(f"{names['save_every']} must be in [1, {steps}] (the number of steps), got {save_every}")
    if method not in INTEGRATORS:
        raise RunSettingsError(f"{names['method']} {method!r} is not one of {', '.join(INTEGRATORS)}")
    seed = _number(seed, names["seed"], integer=True)
    if not 0 <= seed < SEED_LIMIT:
        raise RunSettingsError(f"{names['seed']} must be in [0, 2^63), got {seed}")
    return dt, t_end, save_every, method, seed, steps


def check_exchange_period(value, name: str = "--exchange-period") -> float:
    """A deployment's exchange period (or another positive setting, ``name``): a finite number > 0 (a period's
    multiple of dt is checked with dt)."""
    period = _number(value, name)
    if not period > 0:
        raise RunSettingsError(f"{name} must be > 0, got {period:g}")
    return period


def check_count(value, limit: int, name: str) -> int:
    """A count the user asks for (runs, agents, passes): an integer in [1, limit], checked before anything is
    allocated for it."""
    count = _number(value, name, integer=True)
    if not 1 <= count <= limit:
        raise LimitError(f"{name} must be in [1, {limit}], got {count}" if count < 1 else
                         f"{name} = {count} is more than the limit of {limit}")
    return count


def check_run_memory(steps: int, save_every: int, values_per_sample: int, what: str = "the run") -> int:
    """Bytes the saved arrays of a run need; :class:`LimitError` above :func:`max_run_bytes`."""
    samples = steps // save_every + 1
    need = 8 * samples * max(values_per_sample, 1)
    cap = max_run_bytes()
    if need > cap:
        raise LimitError(f"{what} would store {samples} samples x {values_per_sample} values = {need / 2**20:.0f} MiB, "
                         f"more than the cap of {cap / 2**20:.0f} MiB (raise save_every, shorten t_end, or set "
                         "STLGEN_MAX_RUN_BYTES)")
    return need
