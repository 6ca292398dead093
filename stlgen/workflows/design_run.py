"""``stlgen design``: the design of a spec (observer funnels, error bounds, tightenings, control funnels), its
step-size report and network design, printed or as JSON, its figures, and the exit code Assumptions 1-9, the
step-size search and the network decide."""
from __future__ import annotations

import dataclasses
import json
from typing import Callable

import click

from stlgen.analysis.graphs import analyse, require_assumptions
from stlgen.design.assembly import design
from stlgen.design.network import network_design
from stlgen.design.network.report import print_network
from stlgen.design.root_cause import HINTS, failure_message, root_cause
from stlgen.errors import SpecError
from stlgen.figures.design import design_figures
from stlgen.files.atomic import check_output_dir
from stlgen.files.lock import folder_lock
from stlgen.workflows.console import EXIT_ASSUMPTION, EXIT_FAILED, one_line
from stlgen.workflows.report import print_design
from stlgen.workflows.simulate_run import step_size_report


def design_command(spec, as_json: bool, plot_dir: str | None, certify_dt: bool, dt_budget: float, *, timings, load,
                   progress: Callable[[str], None]) -> int:
    """``stlgen design``: design, print, draw; returns the exit code (0, :data:`EXIT_ASSUMPTION` or
    :data:`EXIT_FAILED`, the reason printed)."""
    if not dt_budget >= 0:  # nan would never stop the search on its budget
        raise SpecError(f"--dt-budget must be a number of seconds >= 0, got {dt_budget}")
    if plot_dir:
        check_output_dir(plot_dir, "--plot")
    tm = timings
    problem = tm.measure("load", load, spec)
    an = tm.measure("check", analyse, problem)
    require_assumptions(an)
    d = tm.measure("design", design, problem, an, strict=False)
    step = step_size_report(problem, d, certify_dt, dt_budget) if d.ok else None
    net = None
    if problem.network is not None and d.ok:
        net = tm.measure("network", network_design, d, problem.network)
    if as_json:
        _echo_design_json(problem, d, step, net)
    else:
        print_design(d)
        if step:
            click.echo(f"step size: {step['guard']['message']}")
            click.echo(f"step size: {step['message']}")
        if net is not None:
            print_network(net, click.echo)
    if plot_dir:
        with folder_lock(plot_dir, what="--plot"):  # one writer; the figures are written atomically, mode 0666 & ~umask
            for p in tm.measure("figures", design_figures, d, plot_dir, progress=lambda n: progress(f"figures: {n}")):
                click.echo(f"wrote {p}", err=True)
    return _design_exit_code(d, step, net)


def _echo_design_json(problem, d, step: dict | None, net) -> None:
    """The design, its step-size report, its network design, the trivially true tasks and the Remark's
    controllers as one JSON document."""
    extra = {"recommended_dt": step["recommended_dt"], "step_size": step} if step else {}
    extra["network"] = net.as_dict() if net is not None else None
    click.echo(json.dumps({"problem": problem.name, **d.as_dict(), **extra, "trivially_true_tasks": {
        t.agent: t.text or t.formula.text for t in problem.trivial_tasks}, "remark_controllers": {
        a: dataclasses.asdict(c) for a, c in d.controllers.items()}}, indent=2))


def _design_exit_code(d, step: dict | None, net) -> int:
    """The first failure, printed: an assumption's root cause, an assumption seen failing in simulation, no step
    size seen to hold, a network not certified; 0 if none."""
    c = root_cause(d.assumptions)
    if c is not None:
        hint = c.hint or HINTS.get(c.number)
        click.echo(one_line(f"Assumption {c.number} fails: {failure_message(c, d.assumptions)}"
                            + (f"; hint: {hint}" if hint else "")))
        return EXIT_ASSUMPTION
    if step and step.get("diagnosis"):
        found = step["diagnosis"]
        click.echo(f"Assumption {found['number']} fails (seen in simulation: {step['stopped']}): {found['message']}")
        return EXIT_ASSUMPTION
    if step and step["recommended_dt"] is None and step["certified"]:
        click.echo(f"design failure: no step size was seen to hold: {step['stopped']}")
        return EXIT_FAILED
    if net is not None and not net.certified:
        click.echo(f"network not certified: {net.reason}")
        return EXIT_ASSUMPTION
    return 0
