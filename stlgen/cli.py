"""Command line: ``stlgen check | design | generate | build | simulate | demo | montecarlo | scenario``.

Exit codes: 0 success; 1 the run or the verification failed (funnel violated, task not satisfied);
2 bad input (SpecError); 3 an assumption of the paper fails (AssumptionError); 4 the C build failed.
"""
from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import click

from . import __version__
from .errors import AssumptionError, BuildError, SimulationError, SpecError

EXIT_FAILED, EXIT_SPEC, EXIT_ASSUMPTION, EXIT_BUILD = 1, 2, 3, 4


def _fail(exc: Exception) -> None:
    if isinstance(exc, SpecError):
        click.echo(f"SpecError: {exc}", err=True)
        sys.exit(EXIT_SPEC)
    if isinstance(exc, AssumptionError):
        click.echo(f"{type(exc).__name__}: {exc}", err=True)
        sys.exit(EXIT_ASSUMPTION)
    if isinstance(exc, BuildError):
        click.echo(f"BuildError: {exc}", err=True)
        sys.exit(EXIT_BUILD)
    if isinstance(exc, SimulationError):
        click.echo(f"SimulationError: {exc}", err=True)
        sys.exit(EXIT_SPEC)
    raise exc


def _load(spec: str):
    from .spec import load_spec

    return load_spec(spec)


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (SpecError, AssumptionError, BuildError, SimulationError) as exc:
            _fail(exc)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="stlgen")
def main() -> None:
    """stlgen: observer-based controllers for multi-agent systems under STL, compiled to C."""


def _print_analysis(problem, an) -> None:
    click.echo(f"problem {problem.name}: {len(problem.agents)} agents, {len(problem.communication)} communication edges")
    for n, c in enumerate(an.clusters):
        click.echo(f"cluster C{n + 1}: {{{', '.join(c)}}}")
    edges = ", ".join(f"C{u + 1} -> C{v + 1}" for u, v in sorted(an.cluster_graph.edges)) or "none"
    click.echo(f"cluster-induced graph G': {edges}")
    click.echo(f"k = {an.k}")
    for i in an.agents:
        click.echo(f"agent {i}: N^C = {{{', '.join(an.comm_neighbors[i])}}}  N^T = {{{', '.join(an.task_neighbors[i])}}}"
                   f"  N^{an.k}-hop = {{{', '.join(an.khop_neighbors[i])}}}"
                   + (f"  estimates: {{{', '.join(an.estimates[i])}}}" if an.estimates[i] != an.khop_neighbors[i] else "")
                   + (f"  estimated in task: {{{', '.join(an.estimated_in_task[i])}}}" if an.estimated_in_task[i] else ""))
    for r, c in an.observers.items():
        click.echo(f"estimated agent {r}: estimators {{{', '.join(c.estimators)}}}, lambda_min(M_{r}) = {c.lambda_min:.6g}")


def _print_assumptions(checks) -> None:
    for c in checks:
        mark = {True: "ok  ", False: "FAIL", None: "assumed"}[c.holds]
        extra = ""
        if c.margin is not None:
            extra += f" [margin {c.margin:.4g}"
            extra += f" at t = {c.time:.4g}]" if c.time is not None else "]"
        click.echo(f"  Assumption {c.number} {mark} {c.title}: {c.detail}{extra}")


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="print the analysis as JSON")
def check(spec: str, as_json: bool) -> None:
    """Parse and analyse SPEC: clusters, k, k-hop sets, lambda_min(M_r), Assumptions 1-3."""
    from .analysis import analyse

    problem = _load(spec)
    an = analyse(problem)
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
@click.option("--json", "as_json", is_flag=True, help="print the design as JSON")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False), default=None,
              help="draw gamma, rho^t, Gamma and delta per agent into this folder (PNG)")
def design_cmd(spec: str, as_json: bool, plot_dir: str | None) -> None:
    """Design observer funnels, error bounds, tightenings and control funnels; report Assumptions 1-8."""
    from .analysis import analyse, require_assumptions
    from .design import design

    problem = _load(spec)
    an = analyse(problem)
    require_assumptions(an)
    d = design(problem, an, strict=False)
    if as_json:
        click.echo(json.dumps({"problem": problem.name, **d.as_dict()}, indent=2))
    else:
        _print_design(d)
    if plot_dir:
        from .figures import design_figures

        for p in design_figures(d, plot_dir):
            click.echo(f"wrote {p}", err=True)
    failed = [c for c in d.assumptions if c.holds is False]
    if failed:
        c = failed[0]
        from .design import _HINTS

        click.echo(f"Assumption {c.number} fails: {c.title}: {c.detail}"
                   + (f" (margin {c.margin:.4g} at t = {c.time:.4g})" if c.margin is not None and c.time is not None else "")
                   + (f"; hint: {_HINTS[c.number]}" if c.number in _HINTS else ""), err=True)
        sys.exit(EXIT_ASSUMPTION)


def _print_design(d) -> None:
    click.echo(f"smooth min eta = {d.smoothness:g}, observer gain J = {d.gain}")
    for (i, r), f in d.observer_funnels.items():
        click.echo(f"observer {i} of {r}: rho(t) = ({f.rho0:.4g} - {f.rho_inf:.4g}) exp(-{f.decay:g} t) + {f.rho_inf:.4g}"
                   f"   (max |xi(0)| = {f.initial_consensus_error:.4g})")
    for r, b in d.error_bounds.items():
        click.echo(f"error bound delta_{r}: {float(b.value(0.0)):.4g} at t = 0 -> {float(b.value(1e9)):.4g}")
    for a, td in d.tasks.items():
        click.echo(f"task of agent {a}: {td.formula_text}")
        click.echo(f"  rho_max = {td.rho_max:.4g} (rho_opt = {td.rho_opt:.4g}), t* = {td.t_star:g}, window = "
                   f"[{td.window[0]:g}, {td.window[1]:g}], margin r = {td.margin:.4g}, rho_hat(0) = {td.initial_robustness:.4g}")
        for c in td.conjuncts:
            est = f"estimated ({', '.join(c.estimated_agents)})" if c.estimated else "communicated"
            click.echo(f"  [{c.index + 1}] {c.text}: {est}; gamma = ({c.funnel.gamma0:.4g} - {c.funnel.gamma_inf:.4g}) "
                       f"exp(-{c.funnel.decay:.4g} t) + {c.funnel.gamma_inf:.4g}; rho^t {c.tightening.kind}, "
                       f"worst delta in window {c.worst_delta:.4g}, worst rho^t in window {c.worst_tightening:.4g}")
    click.echo("assumptions:")
    _print_assumptions(d.assumptions)


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="output folder (default: generated/<name>)")
@click.option("--update", is_flag=True, help="refresh the checked-in golden files under generated/<name>/")
@click.option("--embedded/--no-embedded", default=None, help="write the per-agent embedded files (default: N <= 200)")
def generate(spec: str, out_dir: str | None, update: bool, embedded: bool | None) -> None:
    """Generate the C code of SPEC (kernels, per-agent files, simulation, manifest) without compiling it."""
    from .codegen import write
    from .pipeline import Timings, compile_problem

    problem = _load(spec)
    tm = Timings()
    comp = compile_problem(problem, timings=tm, do_build=False, embedded=embedded)
    target = Path(out_dir) if out_dir and not update else Path("generated") / comp.code.cname
    write(comp.code, target)
    click.echo(f"wrote {len(comp.code.files)} files to {target} (content hash {comp.code.content_hash[:16]})")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))


@main.command(name="build")
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict", show_default=True,
              help="compile flags")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              show_default=True, help="build cache folder, private (default: $STLGEN_CACHE or ~/.cache/stlgen)")
def build_cmd(spec: str, profile: str, cache_dir: str | None) -> None:
    """Generate and compile SPEC's simulation; print the cache path and timings."""
    from .pipeline import Timings, compile_problem

    problem = _load(spec)
    tm = Timings()
    comp = compile_problem(problem, timings=tm, profile=profile, cache_dir=cache_dir)
    b = comp.built
    click.echo(f"module {b.module.__name__}")
    click.echo(f"cache {b.path} ({'cached' if b.cached else 'built'}, flags {' '.join(b.flags)})")
    click.echo("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in tm.stages.items()))


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--backend", type=click.Choice(["c", "reference"]), default="c")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True)
@click.option("--t-end", type=float, default=None)
@click.option("--dt", type=float, default=None)
@click.option("--seed", type=int, default=None)
@click.option("--save-every", type=int, default=None)
@click.option("--method", type=click.Choice(["rk4", "rk2", "euler"]), default=None)
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict")
def simulate(spec, backend, out_dir, t_end, dt, seed, save_every, method, profile) -> None:
    """Simulate SPEC with the compiled C loop or the independent reference; write trajectory.npz, report.json."""
    from .closed_loop import check_step_size
    from .pipeline import Timings, compile_problem
    from .simulate import run_compiled, save
    from .verify import verify

    problem = _load(spec)
    tm = Timings()
    comp = compile_problem(problem, timings=tm, do_build=(backend == "c"), profile=profile)
    step = dt if dt is not None else problem.simulation.dt
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        guard = check_step_size(comp.laws, step)
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    kwargs = dict(dt=dt, t_end=t_end, save_every=save_every, method=method, seed=seed)
    if backend == "c":
        result = tm.measure("simulate", run_compiled, comp.design, comp.built, **kwargs)
    else:
        from .reference import run_reference

        result = tm.measure("simulate", run_reference, comp.design, progress=True, **kwargs)
    ver = verify(comp.design, result)
    report = {**result.report(), **ver.as_dict(), "timings_s": tm.stages,
              "step_size_guard": guard.as_dict()}
    traj, rep = save(result, out_dir, report)
    click.echo(f"{backend}: {result.status}, {result.steps_done} steps in {result.wall_time_s:.3f} s; "
               f"observer max ||x~||/delta = {result.max_error_ratio():.4f}")
    if result.violation:
        click.echo(result.violation["message"], err=True)
    for tv in ver.tasks:
        click.echo(f"  task of agent {tv.agent}: {'satisfied' if tv.satisfied else 'NOT satisfied'}"
                   + (f", min robustness {tv.min_robustness:.4g}" if tv.min_robustness is not None else f" ({tv.reason})"))
    click.echo(f"wrote {traj} and {rep}")
    sys.exit(0 if result.ok else EXIT_FAILED)


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="stlgen-demo")
@click.option("--spec", type=click.Path(dir_okay=False), default=None,
              help="run another spec instead of the paper's case study")
def demo(out_dir: str, spec: str | None) -> None:
    """The paper's case study end to end: check, design, generate, build, simulate, verify, figures."""
    from .demo import run_demo

    ok = run_demo(out_dir, spec=spec, echo=click.echo)
    sys.exit(0 if ok else EXIT_FAILED)


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--runs", type=int, default=100, show_default=True, help="number of closed-loop runs")
@click.option("--jobs", type=int, default=None, show_default=True, help="local worker processes (default: CPU count)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="folder for runs.csv, summary.json, histogram.png, campaign.json")
@click.option("--seed", type=int, default=0, show_default=True,
              help="base seed; run k uses a seed derived from it and k")
@click.option("--vary-initial", type=float, default=0.0, show_default=True,
              help="also perturb initial states and estimates by up to this much (each draw re-checked)")
@click.option("--scheduler", default=None, show_default=True,
              help="dask.distributed scheduler address, e.g. tcp://10.0.0.5:8786 (default: local processes)")
@click.option("--connect-timeout", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="seconds to reach the scheduler (and to wait for a first worker) before giving up")
@click.option("--chunk-size", type=click.IntRange(min=0), default=0, show_default=True,
              help="runs per task; 0: chosen from the measured run time")
@click.option("--resume", is_flag=True, default=False, show_default=True,
              help="keep the finished runs of the same campaign in --out and run only the others")
@click.option("--t-end", type=float, default=None, show_default=True, help="override the spec's run length")
@click.option("--dt", type=float, default=None, show_default=True, help="override the spec's time step")
@click.option("--profile", type=click.Choice(["strict", "fast"]), default="strict", show_default=True,
              help="compile flags of the simulation")
def montecarlo(spec, runs, jobs, out_dir, seed, vary_initial, scheduler, connect_timeout, chunk_size, resume,
               t_end, dt, profile) -> None:
    """Monte Carlo over disturbance seeds (and optionally initial states): CSV, satisfaction rates, histogram."""
    from .cluster import ClusterError
    from .montecarlo import run_montecarlo

    try:
        summary = run_montecarlo(spec, runs=runs, jobs=jobs, out_dir=out_dir, base_seed=seed,
                                 vary_initial=vary_initial, scheduler=scheduler, echo=click.echo, t_end=t_end, dt=dt,
                                 profile=profile, connect_timeout=connect_timeout, chunk_size=chunk_size or None,
                                 resume=resume)
    except ClusterError as exc:
        click.echo(f"ClusterError: {exc}", err=True)
        sys.exit(EXIT_SPEC)
    sys.exit(0 if summary["all_satisfied"] else EXIT_FAILED)


@main.command()
@click.argument("kind", type=click.Choice(["chain", "ring", "grid"]))
@click.option("--agents", type=int, required=True)
@click.option("--out", "out_file", type=click.Path(dir_okay=False), required=True)
@click.option("--hops", type=int, default=2, help="task neighbours up to this many communication hops away")
@click.option("--heterogeneous/--homogeneous", default=False)
@click.option("--seed", type=int, default=0)
def scenario(kind, agents, out_file, hops, heterogeneous, seed) -> None:
    """Write a scalable scenario spec (YAML) for benchmarks and tests."""
    from .scenarios import write_scenario

    path = write_scenario(kind, agents, out_file, hops=hops, heterogeneous=heterogeneous, seed=seed)
    click.echo(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
