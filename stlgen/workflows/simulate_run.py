"""What ``stlgen simulate`` and ``stlgen design`` run beyond one stage: a simulation from the spec to report.json
(the step resolved, a violation classified, the tasks verified, the single-precision deployment compared with the
same deployment in double) and the step-size report of a design (the a-priori guard and the certified step)."""
from __future__ import annotations

import click
import numpy as np

from stlgen.errors import SpecError
from stlgen.files.atomic import check_output_dir
from stlgen.files.lock import folder_lock
from stlgen.laws.kernels import build_laws
from stlgen.limits import check_exchange_period
from stlgen.pipeline import compile_problem
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.sim.deployment import run_deployment
from stlgen.sim.settings import check_run
from stlgen.sim.trajectory import save
from stlgen.verify.certify import certify_step_size, resolve_dt
from stlgen.verify.diagnose import classify_violation
from stlgen.verify.run_guard import run_warnings
from stlgen.verify.step_size import guard_step_size
from stlgen.verify.verdict import verify
from stlgen.workflows.console import EXIT_FAILED
from stlgen.workflows.report import network_line


def step_size_report(problem, d, certify_dt: bool, budget: float) -> dict:
    """The a-priori guard, and with ``certify_dt`` the certified step (stlgen.verify.certify), as one JSON-able dict."""
    if not certify_dt:
        guard = guard_step_size(build_laws(d), problem.simulation.dt, method=problem.simulation.method)
        return {"recommended_dt": None, "certified": False, "guard": guard.as_dict(), "stopped": None,
                "message": "not certified (--no-certify-dt): no simulation was run"}
    cert = certify_step_size(compile_problem(problem), budget_s=budget,
                             echo=lambda line: click.echo(f"step size: {line}", err=True))
    return {"certified": True, **cert.as_dict()}


def deviation_from_double(problem, result, ver, kwargs, exchange_period, profile) -> dict:
    """The same deployment run in double precision, and how far the single-precision run is from it."""
    comp = compile_problem(problem, profile=profile, precision="double", target="deploy")
    ref = run_deployment(comp.design, comp.built_module, exchange_period=exchange_period, **kwargs)
    n = min(ref.t.size, result.t.size)
    x_dev = max((float(np.max(np.abs(result.x[a][:n] - ref.x[a][:n]))) for a in ref.x), default=0.0)
    rob = {tv.agent: tv.min_robustness for tv in verify(comp.design, ref).tasks}
    rob_dev = max((abs(tv.min_robustness - rob[tv.agent]) for tv in ver.tasks
                   if tv.min_robustness is not None and rob.get(tv.agent) is not None), default=0.0)
    return {"double_status": ref.status, "max_state_deviation": x_dev, "max_min_robustness_deviation": rob_dev}


def simulate_command(
        spec, backend, out_dir, t_end, dt, seed, save_every, method, profile, precision, exchange_period, classify,
        *, timings, load, labels) -> int:
    """``stlgen simulate``: run, classify a violation, verify, write trajectory.npz and report.json, print the
    outcome; returns the exit code (0 only if the run completed and every task is satisfied). One writer: the
    folder's lock is held from before the build to the record (:mod:`stlgen.files.lock`)."""
    check_output_dir(out_dir)
    if exchange_period is not None:
        check_exchange_period(exchange_period)
    with folder_lock(out_dir):
        return _simulate(spec, backend, out_dir, t_end, dt, seed, save_every, method, profile, precision,
                         exchange_period, classify, timings=timings, load=load, labels=labels)


def _simulate(
        spec, backend, out_dir, t_end, dt, seed, save_every, method, profile, precision, exchange_period, classify,
        *, timings, load, labels) -> int:
    tm = timings
    problem = tm.measure("load", load, spec)
    if dt != "auto":  # before anything is compiled
        check_run(problem, dt, t_end, save_every, method, seed, labels=labels)
    deploy = _runs_deployment(problem, backend, precision, exchange_period, dt)
    comp = compile_problem(problem, timings=tm, do_build=(backend == "c" or dt == "auto"), profile=profile,
                           precision=precision, target="deploy" if deploy else "sim")
    run_dt, cert = tm.measure("step size", resolve_dt, comp, dt, t_end=t_end, method=method, seed=seed,
                              profile=profile, echo=lambda line: click.echo(f"dt auto: {line}", err=True))
    if cert is not None:
        click.echo(f"dt auto: {cert.message()}", err=True)
        if run_dt is None:
            return EXIT_FAILED
    guard, warnings = run_warnings(comp.laws, run_dt, t_end, method)
    for message in warnings:
        click.echo(f"warning: {message}", err=True)
    run = _runner(comp, backend, deploy, run_dt, t_end=t_end, save_every=save_every, method=method, seed=seed,
                  exchange_period=exchange_period)
    result = tm.measure("simulate", run)
    verdict = None
    if classify:
        verdict = tm.measure("classify", classify_violation, comp.design, result,
                             lambda step: run(step, progress=False), guard_dt=guard.suggested_dt)
    ver = tm.measure("verify", verify, comp.design, result)
    report = {**result.report(), **ver.as_dict(), "timings_s": tm.stages, "step_size_guard": guard.as_dict(),
              "step_size": cert.as_dict() if cert else None, "classification": verdict.as_dict() if verdict else None}
    if deploy and precision == "single":
        kwargs = dict(dt=run_dt, t_end=t_end, save_every=save_every, seed=seed)
        report["deviation_from_double"] = deviation_from_double(problem, result, ver, kwargs, exchange_period,
                                                                 profile)
        click.echo("single vs double (same deployment): " + ", ".join(
            f"{k} {v:.3g}" for k, v in report["deviation_from_double"].items() if isinstance(v, float)))
    traj, rep = save(result, out_dir, report)
    if deploy:
        click.echo(network_line(result.deployment))
    return _echo_outcome(backend, result, verdict, ver, traj, rep)


def _runs_deployment(problem, backend, precision, exchange_period, dt) -> bool:
    """Whether the run is the deployment (the compiled agents in single precision or over a network); refuses what
    only the deployment runs on the reference backend, and ``--dt auto`` on the deployment."""
    networked = exchange_period is not None or problem.network is not None
    deploy = backend == "c" and (precision == "single" or networked)
    if backend == "reference" and (precision == "single" or networked):
        raise SpecError("--precision single, --exchange-period and a spec's network run the compiled agents: use "
                        "--backend c")
    if deploy and dt == "auto":
        raise SpecError("--dt auto is certified on the Runge-Kutta loop, not on the deployment: give --dt")
    return deploy


def _runner(comp, backend, deploy, run_dt, *, t_end, save_every, method, seed, exchange_period):
    """``run(step=run_dt, progress=True)``: one run at ``step`` on the deployment, the compiled loop or the
    reference (the step-size classification runs it again at dt/2 and dt/4)."""

    def run(step=run_dt, progress=True):
        kwargs = dict(dt=step, t_end=t_end, save_every=save_every, method=method, seed=seed)
        if deploy:
            kwargs.pop("method")
            return run_deployment(comp.design, comp.built_module, exchange_period=exchange_period, **kwargs)
        if backend == "c":
            return run_compiled(comp.design, comp.built_module, **kwargs)
        return run_reference(comp.design, progress=progress, **kwargs)

    return run


def _echo_outcome(backend, result, verdict, ver, traj, rep) -> int:
    """Print the run's outcome, its violation, every task's verdict and the files written (``traj``, ``rep``);
    returns the exit code (0 only if the run completed and every task is satisfied)."""
    v = result.violation
    value = f"{v['value']:.4g}" if v and isinstance(v["value"], float) else (v or {}).get("value")
    stop = f" at t = {v['t']:.6g} ({v['kind']}, agent {v['agent']}, value {value})" if v else ""
    click.echo(f"{backend}: {result.status}{stop}, {result.steps_done} steps of dt = {result.dt:g} in "
               f"{result.wall_time_s:.3f} s; observer max ||x~||/delta = {result.max_error_ratio():.4f}"
               + (f"; {verdict.message}" if verdict else ""))
    if result.violation:
        click.echo(result.violation["message"], err=True)
    for tv in ver.tasks:
        if tv.min_robustness is None:
            click.echo(f"  task of agent {tv.agent}: {tv.undecided_outcome()}")
        else:
            click.echo(f"  task of agent {tv.agent}: {'satisfied' if tv.satisfied else 'NOT satisfied'}, "
                       f"min robustness {tv.min_robustness:.4g}")
    click.echo(f"wrote {traj} and {rep}")
    if result.ok and not ver.satisfied:
        short = [tv.agent for tv in ver.tasks if tv.past_the_run]
        click.echo("not every task is satisfied" + (f" (not decided on this run: the tasks of agent"
                                                    f"{'s' if len(short) > 1 else ''} {', '.join(short)})"
                                                    if short else ""), err=True)
    return 0 if result.ok and ver.satisfied else EXIT_FAILED
