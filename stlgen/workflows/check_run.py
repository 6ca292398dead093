"""``stlgen check``: the analysis of a spec (clusters, k, k-hop sets, lambda_min(M_r), Assumptions 1-3), printed or
as JSON, and the exit code its assumption checks decide."""
from __future__ import annotations

import json

import click

from stlgen.analysis.graphs import analyse
from stlgen.workflows.console import EXIT_ASSUMPTION, one_line
from stlgen.workflows.report import print_analysis, print_assumptions


def check_command(spec, as_json: bool, *, timings, load) -> int:
    """``stlgen check``: print the analysis; returns the exit code (:data:`EXIT_ASSUMPTION` if an assumption fails,
    its message on stderr)."""
    tm = timings
    problem = tm.measure("load", load, spec)
    an = tm.measure("check", analyse, problem)
    failed = [c for c in an.assumptions if c.holds is False]
    if as_json:
        click.echo(json.dumps({"problem": problem.name, **an.as_dict()}, indent=2))
    else:
        print_analysis(problem, an)
        click.echo("assumptions:")
        print_assumptions(an.assumptions)
    if failed:
        click.echo(one_line(f"Assumption {failed[0].number} fails: {failed[0].detail}"), err=True)
        return EXIT_ASSUMPTION
    return 0
