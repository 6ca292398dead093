"""Command line: ``stlgen check | design | generate | build | simulate | demo | montecarlo | scenario``.

Exit codes: 0 success; 1 the run or the verification failed (funnel violated, value not finite, task not
satisfied), or an internal error; 2 bad input (SpecError and its kinds, OutputError, an unusable path);
3 an assumption of the paper fails (AssumptionError); 4 the C build failed. Every error is one line naming its
kind; ``stlgen --debug`` shows the Python traceback and numpy's warnings instead.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import warnings
from pathlib import Path

import click

from . import __version__
from .errors import AssumptionError, BuildError, OutputError, SimulationError, SpecError

EXIT_FAILED, EXIT_SPEC, EXIT_ASSUMPTION, EXIT_BUILD = 1, 2, 3, 4
_PROFILE_HELP = "compile flags: strict (-O2, IEEE math, the tested one) or fast (-O3 -march=native -ffast-math)"
#: the source checkout this module runs from (``generate --update`` writes its generated/<name>)
SOURCE_ROOT = Path(__file__).resolve().parent.parent
_OVERRIDES = {"dt": "--dt", "t_end": "--t-end", "save_every": "--save-every", "method": "--method", "seed": "--seed"}


def _fail(exc: Exception) -> None:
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
        click.echo(f"OSError: {exc.strerror or exc}{where}", err=True)
        sys.exit(EXIT_SPEC)
    elif isinstance(exc, (MemoryError, RecursionError)):
        click.echo(f"{type(exc).__name__}: the input needs more memory or depth than this machine gives "
                   "(see the README's limits)", err=True)
        sys.exit(EXIT_SPEC)
    else:
        click.echo(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", err=True)
        sys.exit(EXIT_FAILED)
    click.echo(f"{type(exc).__name__}: {exc}", err=True)
    sys.exit(code)


class _StepSize(click.ParamType):
    """A positive step in seconds, or ``auto`` (the certified step, :func:`stlgen.certify.resolve_dt`)."""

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


def _load(spec: str):
    from .spec import load_spec

    return load_spec(spec)


#: what each pipeline stage does, as its progress line says
_STAGES = {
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


def _stage(name: str) -> None:
    """Progress: one line on stderr as each stage starts (stdout stays the result, e.g. JSON)."""
    if name.startswith("figures: "):
        click.echo(f"stlgen: drawing {name.split(': ', 1)[1]} ...", err=True)
    else:
        click.echo(f"stlgen: {_STAGES.get(name, name)} ...", err=True)


def _timings():
    from .pipeline import Timings

    return Timings(progress=_stage)


class _Group(click.Group):
    def invoke(self, ctx):
        if ctx.params.get("debug"):
            return super().invoke(ctx)
        import numpy as np

        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)  # numpy's; results are checked for finiteness
                return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort):  # click's own, handled by click
            raise
        except Exception as exc:
            _fail(exc)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="stlgen")
@click.option("--debug", is_flag=True, show_default=True,
              help="show Python tracebacks and numpy warnings instead of one-line errors")
def main(debug: bool) -> None:
    """stlgen: observer-based controllers for multi-agent systems under STL, compiled to C."""


def _print_analysis(problem, an) -> None:
    click.echo(f"problem {problem.name}: {len(problem.agents)} agents, "
               f"{len(problem.communication)} communication edges")
    for n, c in enumerate(an.clusters):
        click.echo(f"cluster C{n + 1}: {{{', '.join(c)}}}")
    edges = ", ".join(f"C{u + 1} -> C{v + 1}" for u, v in sorted(an.cluster_graph.edges)) or "none"
    click.echo(f"cluster-induced graph G': {edges}")
    click.echo(f"k = {an.k}")
    click.echo(f"per agent: N^C communication neighbours, N^T task neighbours, N^{an.k}-hop agents 2 to {an.k} hops"
               " away, estimated in task = N^T minus N^C, observes = the agents whose state it estimates")

    def agent_set(ids) -> str:
        return "{" + ", ".join(ids) + "}"

    for i in an.agents:
        click.echo(f"agent {i}: N^C = {agent_set(an.comm_neighbors[i])}  N^T = {agent_set(an.task_neighbors[i])}"
                   f"  N^{an.k}-hop = {agent_set(an.khop_neighbors[i])}"
                   f"  estimated in task = {agent_set(an.estimated_in_task[i])}"
                   f"  observes = {agent_set(an.estimates[i])}")
    for r, c in an.observers.items():
        click.echo(f"estimated agent {r}: estimators {agent_set(c.estimators)}, lambda_min(M_{r}) = {c.lambda_min:.6g}")


def _when(time: float | None, t_end: float | None) -> str:
    """`` at t = ...`` of a check's deciding time, saying so when it lies beyond the simulated horizon."""
    if time is None:
        return ""
    if t_end is not None and time > t_end:
        return f" at t = {time:.4g} (asymptotic: beyond the horizon t_end = {t_end:g}, the check covers t -> inf)"
    return f" at t = {time:.4g}"


def _print_assumptions(checks, t_end: float | None = None) -> None:
    for c in checks:
        mark = {True: "ok  ", False: "FAIL", None: "assumed"}[c.holds]
        extra = f" [margin {c.margin:.4g}{_when(c.time, t_end)}]" if c.margin is not None else ""
        click.echo(f"  Assumption {c.number} {mark} {c.title}: {c.detail}{extra}")


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, show_default=True, help="print the analysis as JSON")
def check(spec: str, as_json: bool) -> None:
    """Parse and analyse SPEC: clusters, k, k-hop sets, lambda_min(M_r), Assumptions 1-3."""
    from .analysis import analyse

    tm = _timings()
    problem = tm.measure("load", _load, spec)
    an = tm.measure("check", analyse, problem)
    failed = [c for c in an.assumptions if c.holds is False]
    if as_json:
        click.echo(json.dumps({"problem": problem.name, **an.as_dict()}, indent=2))
    else:
        _print_analysis(problem, an)
        click.echo("assumptions:")
        _print_assumptions(an.assumptions)
    if failed:
        click.echo(f"Assumption {failed[0].number} fails: {failed[0].detail}", err=True)
        sys.exit(EXIT_ASSUMPTION)


@main.command(name="design")
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, show_default=True, help="print the design as JSON")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False), default=None, show_default="no plots",
              help="draw gamma, rho^t, Gamma and delta per agent into this folder (PNG and PDF)")
@click.option("--certify-dt/--no-certify-dt", default=True, show_default=True,
              help="build and simulate to find a dt at which the closed loop holds and agrees with dt/2")
@click.option("--dt-budget", type=float, default=120.0, show_default=True,
              help="seconds the step-size search may spend simulating")
def design_cmd(spec: str, as_json: bool, plot_dir: str | None, certify_dt: bool, dt_budget: float) -> None:
    """Design observer funnels, error bounds, tightenings and control funnels; report Assumptions 1-9."""
    from .analysis import analyse, require_assumptions
    from .design import design

    if plot_dir:
        from .outputs import check_output_dir

        check_output_dir(plot_dir, "--plot")
    tm = _timings()
    problem = tm.measure("load", _load, spec)
    an = tm.measure("check", analyse, problem)
    require_assumptions(an)
    d = tm.measure("design", design, problem, an, strict=False)
    step = _step_size_report(problem, d, certify_dt, dt_budget) if d.ok else None
    if as_json:
        from .remark import check_controllers

        extra = {"recommended_dt": step["recommended_dt"], "step_size": step} if step else {}
        click.echo(json.dumps({"problem": problem.name, **d.as_dict(), **extra, "trivially_true_tasks": {
            t.agent: t.text or t.formula.text for t in problem.trivial_tasks}, "remark_controllers": {
            a: dataclasses.asdict(c) for a, c in check_controllers(problem).items()}}, indent=2))
    else:
        _print_design(d)
        if step:
            click.echo(f"step size: {step['guard']['message']}")
            click.echo(f"step size: {step['message']}")
    if plot_dir:
        from .figures import design_figures
        from .outputs import file_mode

        for p in tm.measure("figures", design_figures, d, plot_dir, progress=lambda n: _stage(f"figures: {n}")):
            os.chmod(p, file_mode())  # figures' temporary files are private; the outputs are not
            click.echo(f"wrote {p}", err=True)
    from .design import HINTS, failure_message, root_cause

    c = root_cause(d.assumptions)
    if c is not None:
        hint = c.hint or HINTS.get(c.number)
        click.echo(f"Assumption {c.number} fails: {failure_message(c, d.assumptions)}"
                   + (f"; hint: {hint}" if hint else ""))
        sys.exit(EXIT_ASSUMPTION)
    if step and step["recommended_dt"] is None and step["certified"]:
        click.echo(f"design failure: no step size was seen to hold: {step['stopped']}")
        sys.exit(EXIT_FAILED)


def _step_size_report(problem, d, certify_dt: bool, budget: float) -> dict:
    """The a-priori guard, and with ``certify_dt`` the certified step (stlgen.certify), as one JSON-able dict."""
    from .certify import certify_step_size
    from .laws import build_laws
    from .pipeline import compile_problem
    from .step_size import guard_step_size

    if not certify_dt:
        guard = guard_step_size(build_laws(d), problem.simulation.dt, method=problem.simulation.method)
        return {"recommended_dt": None, "certified": False, "guard": guard.as_dict(), "stopped": None,
                "message": "not certified (--no-certify-dt): no simulation was run"}
    cert = certify_step_size(compile_problem(problem), budget_s=budget,
                             echo=lambda line: click.echo(f"step size: {line}", err=True))
    return {"certified": True, **cert.as_dict()}


def _print_design(d) -> None:
    click.echo(f"smooth min eta = {d.smoothness:g}, observer gain J = {d.gain}")
    for (i, r), f in d.observer_funnels.items():
        click.echo(f"observer {i} of {r}: rho(t) = ({f.rho0:.4g} - {f.rho_inf:.4g}) exp(-{f.decay:g} t)"
                   f" + {f.rho_inf:.4g}"
                   f"   (max |xi(0)| = {f.initial_consensus_error:.4g})")
    for r, b in d.error_bounds.items():
        click.echo(f"error bound delta_{r}: {float(b.value(0.0)):.4g} at t = 0 -> {float(b.value(1e9)):.4g}")
    for a, td in d.tasks.items():
        click.echo(f"task of agent {a}: {td.formula_text}")
        click.echo(f"  rho_max = {td.rho_max:.4g} (rho_opt = {td.rho_opt:.4g}), t* = {td.t_star:g}, window = "
                   f"[{td.window[0]:g}, {td.window[1]:g}], margin r = {td.margin:.4g}, "
                   f"rho_hat(0) = {td.initial_robustness:.4g}")
        for c in td.conjuncts:
            est = f"estimated ({', '.join(c.estimated_agents)})" if c.estimated else "communicated"
            click.echo(f"  [{c.index + 1}] {c.text}: {est}; gamma = ({c.funnel.gamma0:.4g} - {c.funnel.gamma_inf:.4g}) "
                       f"exp(-{c.funnel.decay:.4g} t) + {c.funnel.gamma_inf:.4g}; rho^t {c.tightening.kind}, "
                       f"worst delta in window {c.worst_delta:.4g}, worst rho^t in window {c.worst_tightening:.4g}")
    for t in d.problem.trivial_tasks:
        click.echo(f"task of agent {t.agent}: {t.text or t.formula.text}: trivially true (psi = true, robustness +inf):"
                   " no funnel, no controller term")
    from .remark import check_controllers

    for a, c in check_controllers(d.problem).items():
        how = ("exact" if c.exact or c.region is None
               else f"numerical over the initial state and the box {[list(b) for b in c.region]}")
        click.echo(f"controller of agent {a}: remark (u = -s sum of the terms), s = {c.sign:+d}, g definite ({how}), "
                   f"min |eigenvalue| = {c.min_abs_eigenvalue:.4g}")
    click.echo("assumptions:")
    _print_assumptions(d.assumptions, d.problem.simulation.t_end)


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None, show_default="generated/<name>",
              help="output folder")
@click.option("--update", is_flag=True, show_default=True,
              help="refresh the checked-in golden files under generated/<name>/")
@click.option("--embedded/--no-embedded", default=None, show_default="when N <= 200",
              help="write the per-agent embedded files")
@click.option("--precision", type=click.Choice(["double", "single"]), default="double", show_default=True,
              help="real type of the kernels and agents' files (single: float end to end)")
@click.option("--firmware", "firmware_dir", type=click.Path(file_okay=False), default=None, show_default="none",
              help="also write a Cortex-M4F firmware project (main.c, Makefile, the agents' files) into this folder")
@click.option("--resources/--no-resources", default=True, show_default=True,
              help="measure flash, RAM and stack per agent with arm-none-eabi-gcc (skipped if it is absent)")
@click.option("--force", is_flag=True, show_default=True,
              help="write into a folder stlgen did not create, or over hand-edited generated files "
                   "(files with other names are always kept)")
def generate(spec: str, out_dir: str | None, update: bool, embedded: bool | None, precision: str,
             firmware_dir: str | None, resources: bool, force: bool) -> None:
    """Generate the C code of SPEC (kernels, per-agent files, simulation, manifest) without compiling it."""
    from .codegen import write
    from .outputs import check_output_dir
    from .pipeline import compile_problem

    if update and out_dir:
        raise OutputError("--update refreshes the golden files generated/<name> of the source tree; "
                          "it cannot be combined with --out")
    if update and precision != "double":
        raise SpecError("--update refreshes the golden double-precision files; use --out for single precision")
    if out_dir:
        check_output_dir(out_dir)
    tm = _timings()
    problem = tm.measure("load", _load, spec)
    comp = compile_problem(problem, timings=tm, do_build=False, embedded=embedded, precision=precision)
    code = comp.code
    if resources and code.agent_prefixes and not update:
        from .resources import attach_resources, format_table

        code = attach_resources(comp.laws, code)
        if "resources" in code.manifest:
            click.echo(format_table(code.manifest["resources"]))
        else:
            click.echo("resources: skipped (arm-none-eabi-gcc not found)", err=True)
    target = Path(out_dir) if out_dir else _golden_root(update) / code.cname
    write(code, target, force=force)
    click.echo(f"wrote {len(code.files)} files to {target} (content hash {code.content_hash[:16]})")
    if firmware_dir:
        from .firmware import write_firmware

        click.echo(f"wrote the firmware project {write_firmware(comp.laws, code, firmware_dir)}")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))


def _golden_root(update: bool) -> Path:
    """``generated/`` of the source tree for ``--update`` (wherever the command runs), else ``./generated``."""
    if not update:
        return Path("generated")
    root = SOURCE_ROOT
    if not ((root / "pyproject.toml").is_file() and (root / "generated").is_dir()):
        raise OutputError(f"--update refreshes the golden files of a source checkout, and {root} is not one "
                          "(no pyproject.toml and generated/ there); use --out DIR")
    return root / "generated"


@main.command(name="build")
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict", show_default=True,
              help=_PROFILE_HELP)
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              show_default="$STLGEN_CACHE, else ~/.cache/stlgen", help="build cache folder")
@click.option("--precision", type=click.Choice(["double", "single"]), default="double", show_default=True,
              help="real type of the generated code (single builds the deployment harness)")
def build_cmd(spec: str, profile: str, cache_dir: str | None, precision: str) -> None:
    """Generate and compile SPEC's simulation; print the cache path and timings."""
    from .pipeline import compile_problem

    tm = _timings()
    problem = tm.measure("load", _load, spec)
    comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir, precision=precision)
    b = comp.built_module
    click.echo(f"module {b.module.__name__}")
    click.echo(f"cache {b.path} ({'cached' if b.cached else 'built'}, flags {' '.join(b.flags)})")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--backend", type=click.Choice(["c", "reference"]), default="c", show_default=True,
              help="c: the compiled loop; reference: the independent sympy/numpy simulation (slow)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, show_default=True,
              help="folder for trajectory.npz and report.json")
@click.option("--t-end", type=float, default=None, show_default="spec's simulation.t_end",
              help="simulated horizon in seconds")
@click.option("--dt", type=_StepSize(), default=None, show_default="spec's simulation.dt",
              help="fixed step in seconds, or 'auto': the step `stlgen design` recommends, seen to hold at dt and "
                   "at dt/2")
@click.option("--seed", type=int, default=None, show_default="spec's disturbance.seed", help="disturbance seed")
@click.option("--save-every", type=int, default=None, show_default="spec's simulation.save_every",
              help="keep every n-th step in trajectory.npz")
@click.option("--method", type=click.Choice(["rk4", "rk2", "euler"]), default=None,
              show_default="spec's simulation.method", help="fixed-step integrator")
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict", show_default=True,
              help=_PROFILE_HELP)
@click.option("--precision", type=click.Choice(["double", "single"]), default="double", show_default=True,
              help="real type of the agents' code (single runs the deployment harness)")
@click.option("--exchange-period", type=float, default=None, show_default=True,
              help="run the deployment: each agent's own step every T s, messages held between exchanges "
                   "(default: dt in single precision, otherwise the Runge-Kutta loop)")
@click.option("--classify/--no-classify", default=True, show_default=True,
              help="after a funnel violation re-run at dt/2 and dt/4 to tell a step-size from a design failure")
def simulate(spec, backend, out_dir, t_end, dt, seed, save_every, method, profile, precision, exchange_period,
             classify) -> None:
    """Simulate SPEC with the compiled C loop or the independent reference; write trajectory.npz, report.json.

    Exits 1 unless the run completed and every task is satisfied."""
    from .certify import resolve_dt
    from .diagnose import classify_violation
    from .outputs import check_output_dir
    from .pipeline import compile_problem
    from .simulate import check_run, run_compiled, run_deployment, run_warnings, save
    from .verify import verify

    check_output_dir(out_dir)
    tm = _timings()
    problem = tm.measure("load", _load, spec)
    if dt != "auto":  # before anything is compiled
        check_run(problem, dt, t_end, save_every, method, seed, labels=_OVERRIDES)
    deploy = backend == "c" and (precision == "single" or exchange_period is not None)
    if backend == "reference" and (precision == "single" or exchange_period is not None):
        raise SpecError("--precision single and --exchange-period run the compiled agents: use --backend c")
    if deploy and dt == "auto":
        raise SpecError("--dt auto is certified on the Runge-Kutta loop, not on the deployment: give --dt")
    comp = compile_problem(problem, timings=tm, do_build=(backend == "c" or dt == "auto"), profile=profile,
                           precision=precision, target="deploy" if deploy else "sim")
    run_dt, cert = tm.measure("step size", resolve_dt, comp, dt, t_end=t_end, method=method, seed=seed,
                              profile=profile, echo=lambda line: click.echo(f"dt auto: {line}", err=True))
    if cert is not None:
        click.echo(f"dt auto: {cert.message()}", err=True)
        if run_dt is None:
            sys.exit(EXIT_FAILED)
    guard, warnings = run_warnings(comp.laws, run_dt, t_end, method)
    for message in warnings:
        click.echo(f"warning: {message}", err=True)

    def run(step=run_dt, progress=True):
        kwargs = dict(dt=step, t_end=t_end, save_every=save_every, method=method, seed=seed)
        if deploy:
            kwargs.pop("method")
            return run_deployment(comp.design, comp.built_module, exchange_period=exchange_period, **kwargs)
        if backend == "c":
            return run_compiled(comp.design, comp.built_module, **kwargs)
        from .reference import run_reference

        return run_reference(comp.design, progress=progress, **kwargs)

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
        report["deviation_from_double"] = _deviation_from_double(problem, result, ver, kwargs, exchange_period,
                                                                 profile)
        click.echo("single vs double (same deployment): " + ", ".join(
            f"{k} {v:.3g}" for k, v in report["deviation_from_double"].items() if isinstance(v, float)))
    traj, rep = save(result, out_dir, report)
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
            outcome = f"NOT satisfied ({tv.reason})" if tv.reached else str(tv.reason)
            click.echo(f"  task of agent {tv.agent}: {outcome}")
        else:
            click.echo(f"  task of agent {tv.agent}: {'satisfied' if tv.satisfied else 'NOT satisfied'}, "
                       f"min robustness {tv.min_robustness:.4g}")
    click.echo(f"wrote {traj} and {rep}")
    if result.ok and not ver.satisfied:
        click.echo("not every task is satisfied", err=True)
    sys.exit(0 if result.ok and ver.satisfied else EXIT_FAILED)


def _deviation_from_double(problem, result, ver, kwargs, exchange_period, profile) -> dict:
    """The same deployment run in double precision, and how far the single-precision run is from it."""
    import numpy as np

    from .pipeline import compile_problem
    from .simulate import run_deployment
    from .verify import verify

    comp = compile_problem(problem, profile=profile, precision="double", target="deploy")
    ref = run_deployment(comp.design, comp.built_module, exchange_period=exchange_period, **kwargs)
    n = min(ref.t.size, result.t.size)
    x_dev = max((float(np.max(np.abs(result.x[a][:n] - ref.x[a][:n]))) for a in ref.x), default=0.0)
    rob = {tv.agent: tv.min_robustness for tv in verify(comp.design, ref).tasks}
    rob_dev = max((abs(tv.min_robustness - rob[tv.agent]) for tv in ver.tasks
                   if tv.min_robustness is not None and rob.get(tv.agent) is not None), default=0.0)
    return {"double_status": ref.status, "max_state_deviation": x_dev, "max_min_robustness_deviation": rob_dev}


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="stlgen-demo", show_default=True,
              help="folder for the report, trajectory, figures and generated C")
@click.option("--spec", type=click.Path(dir_okay=False), default=None,
              show_default="the paper's case study, examples/zaccherini2025.yaml",
              help="run another spec instead of the paper's case study")
@click.option("--force", is_flag=True, show_default=True,
              help="as generate --force, for the generated/ sub-folder")
def demo(out_dir: str, spec: str | None, force: bool) -> None:
    """The paper's case study end to end: check, design, generate, build, simulate, verify, figures."""
    from .demo import run_demo

    ok = run_demo(out_dir, spec=spec, echo=click.echo, progress=_stage, force=force)
    sys.exit(0 if ok else EXIT_FAILED)


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--runs", type=click.IntRange(min=1), default=100, show_default=True, help="number of closed-loop runs")
@click.option("--jobs", type=click.IntRange(min=1), default=None, show_default="CPU count",
              help="local worker processes")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, show_default=True,
              help="folder for runs.csv, summary.json, histogram.png, campaign.json")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="base seed; run k uses a seed derived from it and k")
@click.option("--vary-initial", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="also perturb initial states and estimates by up to this much (each draw re-checked)")
@click.option("--scheduler", default=None, show_default="local processes",
              help="dask.distributed scheduler address, e.g. tcp://127.0.0.1:8786")
@click.option("--connect-timeout", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="seconds to reach the scheduler (and to wait for a first worker) before giving up")
@click.option("--chunk-size", type=click.IntRange(min=0), default=0, show_default=True,
              help="runs per task; 0: chosen from the measured run time")
@click.option("--resume", is_flag=True, default=False, show_default=True,
              help="keep the finished runs of the same campaign in --out and run only the others")
@click.option("--t-end", type=float, default=None, show_default="spec's simulation.t_end",
              help="simulated horizon in seconds")
@click.option("--dt", type=float, default=None, show_default="spec's simulation.dt", help="fixed step size in seconds")
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict", show_default=True,
              help=_PROFILE_HELP)
@click.option("--precision", type=click.Choice(["double", "single"]), default="double", show_default=True,
              help="real type of the agents' code (single runs the deployment harness)")
@click.option("--exchange-period", type=float, default=None, show_default="dt in single precision",
              help="run the deployment with messages exchanged every T s")
@click.option("--worst-case", is_flag=True, default=False, show_default=True,
              help="instead of random seeds, run every disturbance family at the bound (stlgen.adversarial)")
@click.option("--family", "families", multiple=True, show_default=True,
              type=click.Choice(["constant", "bang_bang", "sinusoid", "gradient"]),
              help="run only this worst-case family (repeatable; implies --worst-case)")
@click.option("--bound", type=float, default=None, show_default=True,
              help="worst-case families: the bound |w_k| <= bound (default: the spec's disturbance bound)")
@click.option("--gradient-passes", type=click.IntRange(min=1), default=2, show_default=True,
              help="worst-case gradient family: recompute each member along its own trajectory this many times")
def montecarlo(spec, runs, jobs, out_dir, seed, vary_initial, scheduler, connect_timeout, chunk_size, resume,
               t_end, dt, profile, precision, exchange_period, worst_case, families, bound, gradient_passes) -> None:
    """Monte Carlo over disturbance seeds (and optionally initial states): CSV, satisfaction rates, histogram."""
    from .cluster import ClusterError
    from .montecarlo import run_montecarlo

    if worst_case or families:
        from .worst_case import cli_worst_case

        if vary_initial or scheduler:
            raise click.UsageError("--worst-case / --family run on local processes with the spec's initial states "
                                   "(no --vary-initial, no --scheduler)")

        try:
            ok = cli_worst_case(spec, families=families, out_dir=out_dir, jobs=jobs, dt=dt, t_end=t_end,
                                profile=profile, bound=bound, echo=click.echo, gradient_passes=gradient_passes)
        except (SpecError, AssumptionError, BuildError, SimulationError, ValueError) as exc:
            _fail(SpecError(str(exc)) if isinstance(exc, ValueError) else exc)
        sys.exit(0 if ok else EXIT_FAILED)

    try:
        summary = run_montecarlo(spec, runs=runs, jobs=jobs, out_dir=out_dir, base_seed=seed,
                                 vary_initial=vary_initial, scheduler=scheduler, echo=click.echo, t_end=t_end, dt=dt,
                                 profile=profile, precision=precision, exchange_period=exchange_period,
                                 connect_timeout=connect_timeout, chunk_size=chunk_size or None, resume=resume)
    except ClusterError as exc:
        click.echo(f"ClusterError: {exc}", err=True)
        sys.exit(EXIT_SPEC)
    sys.exit(0 if summary["all_satisfied"] else EXIT_FAILED)


@main.command()
@click.argument("kind", type=click.Choice(["chain", "ring", "grid"]))
@click.option("--agents", type=int, required=True, show_default=True, help="number of agents N")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), required=True, show_default=True,
              help="YAML file to write")
@click.option("--hops", type=int, default=2, show_default=True,
              help="task neighbours up to this many communication hops away")
@click.option("--heterogeneous/--homogeneous", default=False, show_default=True,
              help="mix in integrator, damped linear and 3-D models, or only the paper's model")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the targets and initial states")
def scenario(kind, agents, out_file, hops, heterogeneous, seed) -> None:
    """Write a scalable scenario spec (YAML) for benchmarks and tests."""
    from .scenarios import write_scenario

    path = write_scenario(kind, agents, out_file, hops=hops, heterogeneous=heterogeneous, seed=seed)
    click.echo(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
