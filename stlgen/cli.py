"""Command line: ``stlgen check | design | generate | build | simulate | demo | montecarlo | scenario``.

Exit codes: 0 success; 1 the run or the verification failed (funnel violated, value not finite, task not
satisfied; ``design``: no step size was seen to hold), or an internal error; 2 bad input (SpecError and its
kinds, OutputError, an unusable path, a folder in use by another stlgen); 3 an assumption of the paper fails
(AssumptionError); 4 the C build failed. Every error is one line naming its kind (a line separator in an id or a
path is printed escaped); ``stlgen --debug`` shows the Python traceback and numpy's warnings instead.
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import click

from stlgen import __version__
from stlgen.errors import AssumptionError, BuildError, SimulationError, SpecError
from stlgen.problem.settings import INTEGRATORS
from stlgen.workflows.console import EXIT_FAILED, EXIT_SPEC, StepSize, echo_error, fail, stage

_PROFILE_HELP = ("compile flags: strict (IEEE, stlgen's own libm: the same bits on every machine; the tested one) or "
                 "fast (-ffast-math, glibc's vector libm)")
#: the source checkout this module runs from (``generate --update`` writes its generated/<name>)
SOURCE_ROOT = Path(__file__).resolve().parent.parent
_OVERRIDES = {"dt": "--dt", "t_end": "--t-end", "save_every": "--save-every", "method": "--method", "seed": "--seed"}


def _load(spec: str):
    from stlgen.spec.reader import load_spec

    return load_spec(spec)


def _timings():
    from stlgen.pipeline import Timings

    return Timings(progress=stage)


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
            fail(exc)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="stlgen")
@click.option("--debug", is_flag=True, show_default=True,
              help="show Python tracebacks and numpy warnings instead of one-line errors")
def main(debug: bool) -> None:
    """stlgen: observer-based controllers for multi-agent systems under STL, compiled to C."""


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, show_default=True, help="print the analysis as JSON")
def check(spec: str, as_json: bool) -> None:
    """Parse and analyse SPEC: clusters, k, k-hop sets, lambda_min(M_r), Assumptions 1-3."""
    from stlgen.workflows.check_run import check_command

    code = check_command(spec, as_json, timings=_timings(), load=_load)
    if code:
        sys.exit(code)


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
    from stlgen.workflows.design_run import design_command

    code = design_command(spec, as_json, plot_dir, certify_dt, dt_budget, timings=_timings(), load=_load,
                          progress=stage)
    if code:
        sys.exit(code)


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
              help="also write a Cortex-M firmware project (start-up, linker script, board layer, main_<id>.c, "
                   "hooks, Makefile, the agents' files) into this folder")
@click.option("--board", "board_name", type=click.Choice(["mps2-an386", "generic-cortex-m4f"]),
              default="generic-cortex-m4f", show_default=True,
              help="the firmware's board (mps2-an386: the Cortex-M4F board qemu-system-arm models)")
@click.option("--measure", "resources", is_flag=True, show_default=True,
              help="measure each agent's flash, RAM, stack, instructions per tick and per packet on the board "
                   "model (qemu-system-arm -M mps2-an386, the whole horizon) into manifest.json")
@click.option("--force", is_flag=True, show_default=True,
              help="write into a folder stlgen did not create, or over hand-edited generated files "
                   "(files with other names are always kept)")
def generate(spec: str, out_dir: str | None, update: bool, embedded: bool | None, precision: str,
             firmware_dir: str | None, board_name: str, resources: bool, force: bool) -> None:
    """Generate the C code of SPEC (kernels, per-agent files, simulation, manifest) without compiling it."""
    from stlgen.workflows.generate_run import generate_command

    generate_command(spec, out_dir, update, embedded, precision, firmware_dir, board_name, resources, force,
                     timings=_timings(), load=_load, source_root=SOURCE_ROOT)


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
    from stlgen.workflows.generate_run import build_command

    build_command(spec, profile, cache_dir, precision, timings=_timings(), load=_load)


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--backend", type=click.Choice(["c", "reference"]), default="c", show_default=True,
              help="c: the compiled loop; reference: the independent sympy/numpy simulation (slow)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, show_default=True,
              help="folder for trajectory.npz and report.json")
@click.option("--t-end", type=float, default=None, show_default="spec's simulation.t_end",
              help="simulated horizon in seconds")
@click.option("--dt", type=StepSize(), default=None, show_default="spec's simulation.dt",
              help="fixed step in seconds, or 'auto': the step `stlgen design` recommends, seen to hold at dt and "
                   "at dt/2")
@click.option("--seed", type=int, default=None, show_default="spec's disturbance.seed", help="disturbance seed")
@click.option("--save-every", type=int, default=None, show_default="spec's simulation.save_every",
              help="keep every n-th step in trajectory.npz")
@click.option("--method", type=click.Choice(list(INTEGRATORS)), default=None,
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
    from stlgen.workflows.simulate_run import simulate_command

    sys.exit(simulate_command(spec, backend, out_dir, t_end, dt, seed, save_every, method, profile, precision,
                              exchange_period, classify, timings=_timings(), load=_load, labels=_OVERRIDES))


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
    from stlgen.workflows.demo import run_demo

    ok = run_demo(out_dir, spec=spec, echo=click.echo, progress=stage, force=force)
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
              help="instead of random seeds, run every disturbance family at the bound (stlgen.montecarlo.adversarial)")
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
    from stlgen.limits import MAX_JOBS, MAX_PASSES, MAX_RUNS, check_count, check_exchange_period
    from stlgen.montecarlo.cluster import ClusterError
    from stlgen.montecarlo.driver import run_montecarlo

    check_count(runs, MAX_RUNS, "--runs")  # before anything is allocated for them
    if jobs is not None:
        check_count(jobs, MAX_JOBS, "--jobs")
    check_count(gradient_passes, MAX_PASSES, "--gradient-passes")
    check_exchange_period(connect_timeout, "--connect-timeout")
    if exchange_period is not None:
        check_exchange_period(exchange_period)
    if bound is not None:
        check_exchange_period(bound, "--bound")  # the same check: a finite number > 0

    if worst_case or families:
        from stlgen.montecarlo.worst_case import cli_worst_case

        if vary_initial or scheduler:
            raise click.UsageError("--worst-case / --family run on local processes with the spec's initial states "
                                   "(no --vary-initial, no --scheduler)")

        try:
            ok = cli_worst_case(spec, families=families, out_dir=out_dir, jobs=jobs, dt=dt, t_end=t_end,
                                profile=profile, bound=bound, echo=click.echo, gradient_passes=gradient_passes)
        except (SpecError, AssumptionError, BuildError, SimulationError, ValueError) as exc:
            fail(SpecError(str(exc)) if isinstance(exc, ValueError) else exc)
        sys.exit(0 if ok else EXIT_FAILED)

    try:
        summary = run_montecarlo(spec, runs=runs, jobs=jobs, out_dir=out_dir, base_seed=seed,
                                 vary_initial=vary_initial, scheduler=scheduler, echo=click.echo, t_end=t_end, dt=dt,
                                 profile=profile, precision=precision, exchange_period=exchange_period,
                                 connect_timeout=connect_timeout, chunk_size=chunk_size or None, resume=resume)
    except ClusterError as exc:
        echo_error(f"ClusterError: {exc}")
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
    from stlgen.limits import MAX_AGENTS, check_count
    from stlgen.spec.scenarios import write_scenario

    check_count(agents, MAX_AGENTS, "--agents")

    path = write_scenario(kind, agents, out_file, hops=hops, heterogeneous=heterogeneous, seed=seed)
    click.echo(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
