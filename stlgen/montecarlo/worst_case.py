"""Run the worst-case disturbance families of :mod:`stlgen.montecarlo.adversarial` on a problem and report, per member,
satisfied / robustness / the reason of a failure (``stlgen montecarlo SPEC --worst-case`` or ``--family NAME``).

Every member is a different disturbance, so each one is compiled (the design is recomputed by the same pipeline
and cached C builds are reused). The nominal run (no disturbance) that the ``gradient`` family follows is part of
the report. Outputs ``worst_case.csv`` and ``worst_case.json`` are written atomically.
"""
from __future__ import annotations

import csv
import io
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from stlgen.files.atomic import atomic_write, check_output_dir
from stlgen.files.lock import folder_lock
from stlgen.montecarlo.adversarial import FAMILIES, Member, gradient_member, member_spec, worst_case_members
from stlgen.montecarlo.network_families import NetworkMember, network_members
from stlgen.pipeline import compile_problem
from stlgen.problem.disturbance import Disturbance
from stlgen.problem.problem import Problem
from stlgen.sim.compiled import run_compiled
from stlgen.sim.deployment import run_deployment
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify

__all__ = ["MemberOutcome", "run_worst_case", "write_report", "cli_worst_case"]


@dataclass(frozen=True)
class MemberOutcome:
    family: str
    name: str
    status: str                        # "ok" or the simulator's status (funnel_violation, ...)
    satisfied: bool                    # the run completed, every task satisfied, observer bounds held
    min_robustness: float | None       # min over tasks of the exact robustness with true states
    worst_task: str | None
    reason: str | None
    robustness: tuple[tuple[str, float | None], ...] = ()  # (agent, min robustness of its task) per task


def _simulate(problem: Problem, member: Member, dt, t_end, profile, cache_dir, net: NetworkMember | None = None):
    """(outcome, compiled, result) of ``problem`` under ``member``'s disturbance; with ``net``, the deployment
    (the agents' own code in single precision) over that network member."""
    if net is None:
        compiled = compile_problem(replace(problem, disturbance=member.disturbance), profile=profile,
                                   cache_dir=cache_dir)
        result = run_compiled(compiled.design, compiled.built_module, dt=dt, t_end=t_end)
        return _outcome(member, compiled.design, result), compiled, result
    compiled = compile_problem(replace(problem, disturbance=member.disturbance), profile=profile,
                               cache_dir=cache_dir, precision="single", target="deploy")
    result = run_deployment(compiled.design, compiled.built_module, dt=dt, t_end=t_end, network=net.network,
                            loss_pattern=net.loss_pattern, clock_offsets=net.clock_offsets)
    crossed = Member(f"{member.family} x {net.family}", f"{member.name} x {net.name}", member.disturbance,
                     member.task, member.sense, member.stage)
    return _outcome(crossed, compiled.design, result), compiled, result


def _outcome(member: Member, design, result) -> MemberOutcome:

    ver = verify(design, result)
    scored = [(tv.min_robustness, tv.agent) for tv in ver.tasks if tv.min_robustness is not None]
    worst = min(scored, key=lambda pair: pair[0]) if scored else None  # (lowest robustness, its agent)
    reason = None
    if result.violation:
        reason = result.violation["message"]
    elif not ver.observer_ok:
        assert ver.observer_worst is not None, "a failed observer bound names its estimator"
        i, r = ver.observer_worst
        reason = f"observer bound violated: ||x~_{r}^{i}|| / delta = {ver.observer_max_ratio:.4g}"
    else:
        failed = [tv for tv in ver.tasks if not tv.satisfied]
        if failed:
            reason = f"task of agent {failed[0].agent} not satisfied: " + (
                f"min robustness {failed[0].min_robustness:.4g} at t = {failed[0].t_min:.4g}"
                if failed[0].min_robustness is not None else str(failed[0].reason))
    return MemberOutcome(member.family, member.name, result.status, bool(ver.satisfied),
                         None if worst is None else float(worst[0]),
                         None if worst is None else worst[1], reason,
                         tuple((tv.agent, None if tv.min_robustness is None else float(tv.min_robustness))
                               for tv in ver.tasks))


@dataclass(frozen=True)
class _Trajectory:
    t: object
    x: object


def _job(args) -> tuple[MemberOutcome, _Trajectory | None]:
    outcome, _compiled, result = _simulate(*args)
    return outcome, (_Trajectory(result.t, dict(result.x)) if result.ok else None)


def _run_all(jobs: int, args: list) -> list:
    if jobs and jobs > 1 and len(args) > 1:
        with ProcessPoolExecutor(max_workers=min(jobs, len(args))) as pool:
            return list(pool.map(_job, args))
    return [_job(a) for a in args]


def run_worst_case(problem: Problem, *, families=FAMILIES, bound: float | None = None, dt: float | None = None,
                   t_end: float | None = None, jobs: int = 1, profile: str = "strict", cache_dir=None,
                   gradient_passes: int = 2) -> tuple[MemberOutcome, list[tuple[Member, MemberOutcome]]]:
    """(nominal outcome, (member, outcome) for every member of ``families``) for ``problem`` at the spec's
    disturbance bound (or ``bound``). Each ``gradient`` member that ran to the end is recomputed along its own
    trajectory and run again, up to ``gradient_passes`` passes in all. With a ``network:`` section every
    disturbance member runs the deployment over every member of the network families
    (:mod:`stlgen.montecarlo.network_families`), and the gradient members follow their run over the first one."""
    nominal_member = Member("nominal", "nominal (w = 0)", Disturbance())
    nominal, compiled, nominal_run = _simulate(problem, nominal_member, dt, t_end, profile, cache_dir)
    members = worst_case_members(problem, compiled.design, nominal_run, families, bound, dt)
    nets: list[NetworkMember | None] = [None]
    if problem.network is not None:
        nets = list(network_members(problem.network, len(problem.agents)))
    pairs: list[tuple[Member, MemberOutcome]] = []
    for _stage in range(max(1, gradient_passes)):
        crossed = [(m, n) for m in members for n in nets]
        results = _run_all(jobs, [(problem, m, dt, t_end, profile, cache_dir, n) for m, n in crossed])
        pairs += [(m, o) for (m, _n), (o, _traj) in zip(crossed, results, strict=True)]
        first = results[::len(nets)]
        members = [gradient_member(problem, compiled.design, m.task, m.sense, traj, bound, stage=m.stage + 1)
                   for m, (_o, traj) in zip(members, first, strict=True)
                   if m.family == "gradient" and m.task is not None and m.sense is not None and traj is not None]
        if not members:
            break
    return nominal, pairs


def _atomic_write(path: Path, text: str) -> None:
    atomic_write(path, text.encode("utf-8"))


def write_report(out_dir, problem: Problem, members_and_outcomes, nominal: MemberOutcome) -> dict:
    """``worst_case.csv`` (one row per member) and ``worst_case.json`` (summary, rows, replayable specs)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    def row(o: MemberOutcome) -> dict:
        out = {k: v for k, v in asdict(o).items() if k != "robustness"}
        out.update({f"robustness_{a}": v for a, v in o.robustness})
        return out

    rows = [row(o) for _m, o in members_and_outcomes]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(row(nominal)), restval="")
    writer.writeheader()
    writer.writerows(rows)
    _atomic_write(out / "worst_case.csv", buf.getvalue())
    per_family: dict[str, dict] = {}
    for o in (o for _m, o in members_and_outcomes):
        f = per_family.setdefault(o.family, {"members": 0, "satisfied": 0})
        f["members"] += 1
        f["satisfied"] += int(o.satisfied)
    summary = {"problem": problem.name, "bound": members_and_outcomes[0][0].disturbance.bound
               if members_and_outcomes else None, "nominal": row(nominal), "families": per_family,
               "all_satisfied": all(o.satisfied for _m, o in members_and_outcomes),
               "members": [dict(row(o), disturbance=member_spec(m, problem)) for m, o in members_and_outcomes]}
    _atomic_write(out / "worst_case.json", json.dumps(summary, indent=2) + "\n")
    return summary


def cli_worst_case(spec: str, *, families, out_dir, jobs, dt, t_end, profile, bound, echo,
                   gradient_passes: int = 2) -> bool:
    """The hook ``stlgen montecarlo --worst-case / --family`` calls: run, print one line per member, write the
    report; True if every member is satisfied."""

    problem = load_spec(spec)
    nominal, pairs = run_worst_case(problem, families=tuple(families) or FAMILIES, bound=bound, dt=dt,
                                    t_end=t_end, jobs=jobs or os.cpu_count() or 1, profile=profile,
                                    gradient_passes=gradient_passes)
    echo(f"{'member':<36} {'satisfied':>9} {'min rho':>9} {'task':>5}  reason")
    for o in (nominal, *(o for _m, o in pairs)):
        rho = "" if o.min_robustness is None else f"{o.min_robustness:9.4f}"
        echo(f"{o.name:<36} {str(o.satisfied):>9} {rho:>9} {o.worst_task or '':>5}  {o.reason or ''}")
    with folder_lock(check_output_dir(out_dir)):
        summary = write_report(out_dir, problem, pairs, nominal)
    fams = ", ".join(f"{f} {v['satisfied']}/{v['members']}" for f, v in summary["families"].items())
    echo(f"satisfied: {fams}; report in {Path(out_dir) / 'worst_case.json'}")
    return summary["all_satisfied"]
