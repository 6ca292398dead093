"""Confirmation of a step size: a dt at which the compiled closed loop has been SEEN to hold.

At a candidate dt the compiled simulation (the module of :func:`stlgen.pipeline.compile_problem`) runs with the
spec's disturbance, and a comparison pair runs at dt and dt/2 with one and the same disturbance signal. Classic RK4
has order 4, so the pair's largest difference of the normalized funnel errors (e^psi of every task, e of every
observer; Section 3 and eq. (observer dynamics)) times 16/15 estimates the error of the dt run. The dt holds when
all three runs end without leaving a funnel, every task is satisfied (exact semantics, true states), the
observer bound holds, and the error estimate is below both an absolute tolerance and a share of the room the
finer run keeps to the funnels' edges (so the exact solution stays inside too). Otherwise dt is halved, from the
a-priori guard's suggestion (:mod:`stlgen.verify.step_size`), until it holds or a floor or time budget is reached, or
two successive runs leave the same funnel at nearly the same time (a design failure, :mod:`stlgen.verify.diagnose`).

The spec's uniform disturbance without a hold interval draws anew at every step, so its draws differ between dt
and dt/2 and the difference of two runs would measure the draws, not the integration. For that case the pair
runs a second build whose uniform draws are held over the first candidate dt (the same bound and seed: an
admissible disturbance of the same family, identical at every dt tried).
"""
from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass

import numpy as np

from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import require_horizon
from stlgen.limits import MAX_STEPS
from stlgen.pipeline import Compiled
from stlgen.problem.settings import INTEGRATORS
from stlgen.sim.compiled import run_compiled
from stlgen.sim.result import SimulationResult
from stlgen.verify.diagnose import Diagnosis, RunAt, diagnose_failure, same_way
from stlgen.verify.run_guard import along_run
from stlgen.verify.step_size import StepSizeGuard, StiffnessBound, guard_step_size
from stlgen.verify.verdict import verify

#: order p of each integrator: error(dt) ~ 2^p / (2^p - 1) |z(dt) - z(dt/2)| (16/15 for RK4)


@dataclass(frozen=True)
class Attempt:
    """One candidate dt: the run with the spec's disturbance and the comparison pair (dt, dt/2)."""

    dt: float
    status: str                  # of the run at dt with the spec's disturbance
    satisfied: bool
    violation: dict | None
    pair_status: tuple[str, str]  # comparison runs at dt and dt/2
    error_estimate: float | None  # 16/15 max |e(dt) - e(dt/2)| over tasks and observers
    room: float | None            # min distance of e(dt/2) to its funnel's edges
    state_difference: float | None  # max |x(dt) - x(dt/2)| at common samples
    holds: bool
    reason: str
    local_limit: StiffnessBound | None = None  # the smallest stable step along the run (run_guard.along_run)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self) | {"pair_status": list(self.pair_status),
                                           "local_limit": self.local_limit.as_dict() if self.local_limit else None}


@dataclass(frozen=True)
class StepSizeCertificate:
    guard: StepSizeGuard
    attempts: tuple[Attempt, ...]
    recommended_dt: float | None
    comparison: str              # which disturbance the comparison pair used
    tolerance: float
    room_share: float
    stopped: str | None          # why the search ended without a dt that holds
    diagnosis: Diagnosis | None = None  # the assumption a design failure points to (stlgen.verify.diagnose)

    def message(self) -> str:
        tried = ", ".join(f"{a.dt:g} ({'holds' if a.holds else a.reason})" for a in self.attempts)
        if self.recommended_dt is None:
            return f"no step size seen to hold ({self.stopped}); tried {tried or 'none'}"
        last = self.attempts[-1]
        local = (f"; local RK4 limit along the run {last.local_limit.limit:.2g} s ({last.local_limit.reason})"
                 if last.local_limit else "")
        return (f"recommended dt = {self.recommended_dt:g}: seen to hold at dt and dt/2, error estimate "
                f"{last.error_estimate:.2g} in funnel units (room {last.room:.2g}){local}; tried {tried}")

    def as_dict(self) -> dict:
        return {"recommended_dt": self.recommended_dt, "message": self.message(), "guard": self.guard.as_dict(),
                "attempts": [a.as_dict() for a in self.attempts], "comparison_disturbance": self.comparison,
                "tolerance": self.tolerance, "room_share": self.room_share, "stopped": self.stopped,
                "diagnosis": self.diagnosis.as_dict() if self.diagnosis else None}


def comparison_module(comp: Compiled, hold: float, *, profile: str = "strict", cache_dir=None):
    """(design, built, description) of the runs compared at dt and dt/2: the spec's own build when its disturbance
    does not depend on dt, else a build whose uniform draws are held over ``hold`` seconds."""
    dist = comp.problem.disturbance
    if not dist.depends_on_step:
        return comp.design, comp.built, "the spec's disturbance (independent of dt)"
    problem = dataclasses.replace(comp.problem, disturbance=dataclasses.replace(dist, hold=float(hold)))
    design = dataclasses.replace(comp.design, problem=problem)
    laws = dataclasses.replace(comp.laws, design=design)
    built = build(generate(laws, embedded=False), profile=profile, cache_dir=cache_dir)
    return design, built, (f"uniform in [-{dist.bound:g}, {dist.bound:g}], seed {dist.seed}, held over {hold:g} s "
                           "(the spec's draws change with dt)")


def _room(result: SimulationResult) -> float:
    """Smallest distance of a normalized error to its funnel's edges: e^psi in (-1, 0), observer e in (-1, 1)."""
    rooms = [float(np.min(np.minimum(1.0 + e, -e))) for e in result.e.values() if e.size]
    rooms += [float(np.min(1.0 - np.abs(e))) for e in result.observer_error.values() if e.size]
    return min(rooms, default=1.0)


def compare_runs(coarse: SimulationResult, fine: SimulationResult) -> tuple[float, float, float]:
    """(error estimate of the coarse run in funnel units, room of the fine run, max state difference) at the
    samples the two runs share (the fine run saves every other of its steps' samples as the coarse one)."""
    n = min(coarse.t.size, fine.t.size)
    if n == 0 or not np.allclose(coarse.t[:n], fine.t[:n], rtol=0, atol=1e-9 * max(1.0, coarse.t_end)):
        raise ValueError("the two runs share no sample times")
    diffs = [np.max(np.abs(coarse.e[a][:n] - fine.e[a][:n])) for a in coarse.e]
    diffs += [np.max(np.abs(coarse.observer_error[k][:n] - fine.observer_error[k][:n])) for k in coarse.observer_error]
    states = [np.max(np.abs(coarse.x[a][:n] - fine.x[a][:n])) for a in coarse.x]
    p = INTEGRATORS[coarse.method].order
    return 2**p / (2**p - 1) * float(max(diffs, default=0.0)), _room(fine), float(max(states, default=0.0))


def _holds(design, result) -> tuple[bool, str]:
    if not result.ok:
        return False, (result.violation or {}).get("message", result.status)
    ver = verify(design, result)
    if not ver.observer_ok:
        return False, f"observer bound exceeded (max ||x~||/delta = {ver.observer_max_ratio:.4g})"
    failed = [tv.agent for tv in ver.tasks if not tv.satisfied]
    return (False, f"task of agent {failed[0]} not satisfied") if failed else (True, "holds")


def _attempt(comp: Compiled, guard: StepSizeGuard, comparison, h: float, every: int, kw: dict, tolerance: float,
             room_share: float) -> tuple[Attempt, SimulationResult]:
    """One candidate dt: the spec's run, then (if it holds) the comparison pair and its error estimate."""
    run = run_compiled(comp.design, comp.built_module, dt=h, save_every=every, **kw)
    local = min(along_run(comp.design, guard, run), key=lambda b: b.limit, default=None)
    seen, why = _holds(comp.design, run)
    if not seen:
        return Attempt(h, run.status, False, run.violation, ("not run", "not run"), None, None, None, False, why,
                       local), run
    design, built, _ = comparison(h)
    coarse = run if built is comp.built else run_compiled(design, built, dt=h, save_every=every, **kw)
    fine = run_compiled(design, built, dt=h / 2, save_every=2 * every, **kw)
    statuses = (coarse.status, fine.status)
    for label, r in (("dt", coarse), ("dt/2", fine)):
        ok, reason = _holds(design, r)
        if not ok:
            return Attempt(h, run.status, True, None, statuses, None, None, None, False,
                           f"comparison run at {label}: {reason}", local), run
    estimate, room, dx = compare_runs(coarse, fine)
    limit = min(tolerance, room_share * room)
    holds = estimate <= limit
    why = "holds" if holds else f"dt and dt/2 differ by {estimate:.2g} in funnel units (allowed {limit:.2g})"
    return Attempt(h, run.status, True, None, statuses, estimate, room, dx, holds, why, local), run


def certify_step_size(comp: Compiled, *, dt: float | None = None, t_end: float | None = None,
                      method: str | None = None, seed: int | None = None, tolerance: float = 0.01,
                      room_share: float = 0.25, max_halvings: int = 6, budget_s: float = 120.0,
                      profile: str = "strict", cache_dir=None, echo=None) -> StepSizeCertificate:
    """Search a dt at which the closed loop holds and agrees with dt/2, starting from the a-priori guard's
    suggestion at or below ``dt`` (default: the spec's), halving at most ``max_halvings`` times and stopping
    before ``budget_s`` seconds are spent. ``comp`` must be built (``compile_problem(..., do_build=True)``)."""
    if comp.built is None:
        raise ValueError("certify_step_size needs the built module (compile_problem with do_build=True)")
    sim = comp.problem.simulation
    method = method or sim.method
    horizon = sim.t_end if t_end is None else float(t_end)
    require_horizon(comp.design.tasks, horizon, "t_end")  # a horizon problem is no step-size problem
    guard = guard_step_size(comp.laws, sim.dt if dt is None else float(dt), t_end=horizon, method=method)
    pair: list = []

    def comparison(h):  # built once, at the first candidate that holds: its hold interval serves every dt/2^k
        if not pair:
            pair.append(comparison_module(comp, h, profile=profile, cache_dir=cache_dir))
        return pair[0]

    attempts: list[Attempt] = []
    diagnosis: Diagnosis | None = None
    failed: RunAt | None = None  # the last run that left a funnel
    begin, h, stopped, last = time.perf_counter(), guard.suggested_dt, None, 0.0
    for _ in range(max_halvings + 1):
        started = time.perf_counter()
        stopped = _stop_before(bool(attempts), started - begin, last, budget_s, horizon, h)
        if stopped is not None:
            break
        every = max(1, int(round(sim.dt * sim.save_every / h)))
        att, run = _attempt(comp, guard, comparison, h, every, dict(t_end=horizon, method=method, seed=seed),
                            tolerance, room_share)
        attempts.append(att)
        last = time.perf_counter() - started
        if echo is not None:
            echo(f"step size {h:g}: {att.reason}")
        if att.holds:
            break
        now = RunAt(h, att.status, False, att.violation, att.reason)
        if failed is not None and (same_way(failed, now, comp.design) or _same_verdict(failed, now)):
            stopped, diagnosis = _design_failure(comp, failed, att, run)
            break
        if att.violation or _unsatisfied(att.reason):
            failed = now
        h = h / 2
    else:
        stopped = f"still failing after {max_halvings} halvings (dt {attempts[-1].dt:g})"
    recommended = attempts[-1].dt if attempts and attempts[-1].holds else None
    return StepSizeCertificate(guard, tuple(attempts), recommended, pair[0][2] if pair else "not run", tolerance,
                               room_share, None if recommended is not None else stopped, diagnosis)


def _stop_before(tried: bool, spent: float, last: float, budget_s: float, horizon: float, h: float) -> str | None:
    """Why the search stops before trying ``h``: the time budget (the next attempt runs twice the steps of the last,
    which took ``last`` seconds) or more steps than :data:`stlgen.limits.MAX_STEPS`; None to go on."""
    if tried and spent + 2.0 * last > budget_s:  # the next attempt runs twice the steps
        return f"time budget of {budget_s:g} s: {spent:.3g} s spent, the next dt would need ~{2 * last:.3g} s"
    if not horizon / h <= MAX_STEPS:
        return (f"the candidate dt = {h:g} needs {horizon / h:.3g} steps over t_end = {horizon:g}, more "
                f"than the limit of {MAX_STEPS:.0e}: the closed loop is too stiff for a fixed-step run "
                "(at t = 0 for these initial states)")
    return None


def _design_failure(comp: Compiled, failed: RunAt, att: Attempt,
                    run: SimulationResult) -> tuple[str, Diagnosis | None]:
    """Two successive candidates failed the same way (the same funnel at nearly the same time, or the same
    unsatisfied task): why the search stops, and the assumption the failure points to (:mod:`stlgen.verify.diagnose`).
    """
    what = (f"leave the {att.violation['kind']} funnel of agent {att.violation['agent']} at t = "
            f"{failed.violation['t']:.4g} and {att.violation['t']:.4g}" if att.violation and failed.violation
            else f"end with the same verdict ({att.reason})")
    stopped = f"design failure: dt = {failed.dt:g} and dt = {att.dt:g} {what}"
    return stopped, diagnose_failure(comp.design, run, None if att.violation else _unsatisfied(att.reason))


_UNSATISFIED = re.compile(r"^task of agent (.+) not satisfied$")


def _unsatisfied(reason: str) -> str | None:
    """The agent of a run that ended inside its funnels with its task not satisfied (:func:`_holds`), else None."""
    found = _UNSATISFIED.match(reason)
    return found.group(1) if found else None


def _same_verdict(a: RunAt, b: RunAt) -> bool:
    """Both runs completed inside every funnel and the same task was not satisfied: no step size changes that."""
    return a.violation is None and b.violation is None and a.reason == b.reason and _unsatisfied(a.reason) is not None


def resolve_dt(comp: Compiled, dt, **options) -> tuple[float | None, StepSizeCertificate | None]:
    """The step of a run asked for as ``dt``: a number (or None: the spec's) as it is, ``"auto"`` the certified
    :attr:`StepSizeCertificate.recommended_dt` (None if no step was seen to hold) with its certificate."""
    if not (isinstance(dt, str) and dt.strip().lower() == "auto"):
        return (None if dt is None else float(dt)), None
    cert = certify_step_size(comp, **options)
    return cert.recommended_dt, cert
