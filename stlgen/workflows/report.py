"""What the command line prints of an analysis, a design and its assumption checks: one line per item, with margins and
the deciding time (asymptotic checks say so)."""
from __future__ import annotations

import click

from stlgen.problem.network import Link, Network


def print_analysis(problem, an) -> None:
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


def print_assumptions(checks, t_end: float | None = None) -> None:
    for c in checks:
        mark = {True: "ok  ", False: "FAIL", None: "assumed"}[c.holds]
        extra = f" [margin {c.margin:.4g}{_when(c.time, t_end)}]" if c.margin is not None else ""
        click.echo(f"  Assumption {c.number} {mark} {c.title}: {c.detail}{extra}")


def print_design(d) -> None:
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
    for a, c in d.controllers.items():
        how = ("exact" if c.exact or c.region is None
               else f"numerical over the initial state and the box {[list(b) for b in c.region]}")
        click.echo(f"controller of agent {a}: remark (u = -s sum of the terms), s = {c.sign:+d}, g definite ({how}), "
                   f"min |eigenvalue| = {c.min_abs_eigenvalue:.4g}")
    click.echo("assumptions:")
    print_assumptions(d.assumptions, d.problem.simulation.t_end)


def network_line(deployment: dict) -> str:
    """The network line of ``simulate``: what the deployment ran over and what its messages met."""
    net = deployment["network"]
    value = Network(exchange_period=net["exchange_period"], control_period=net["control_period"],
                    delay=net["delay"], delay_distribution=net["delay_distribution"], loss=net["loss"],
                    burst=net["burst"], clock_offset=net["clock_offset"], prediction=net["prediction"],
                    seed=net["seed"], links=tuple(Link(tuple(k["link"]), k["delay"], k["loss"], k["burst"])
                                                  for k in net["links"]))
    m = deployment["messages"]
    return (f"{value.describe()}, losses {net['loss_pattern']}; messages: {m['sent']} sent, {m['lost']} lost, "
            f"{m['stale_discarded']} overtaken and discarded; largest age of held information "
            f"{m['max_age'] * 1e3:.4g} ms")
