"""The simulated network of the deployment harness (docs/network.md, "The network in simulation"): delays, losses,
bursts, reordering, clock offsets and the ages the messages report; the worst-case network families; and runs that
show the bound is not vacuous and that (T) and (O) alone are no certificate."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from support.problems import case_study

from stlgen.analysis.graphs import analyse
from stlgen.design import design
from stlgen.design.network.verdict import network_design
from stlgen.errors import SimulationError
from stlgen.pipeline import compile_problem
from stlgen.problem.network import Link, Network
from stlgen.sim.deployment import run_deployment
from stlgen.spec.reader import load_spec


@pytest.fixture(scope="module")
def designed():
    p = case_study()
    return design(p, analyse(p))


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    return compile_problem(case_study(), precision="single", target="deploy",
                           cache_dir=tmp_path_factory.mktemp("cache"))


def test_an_ideal_network_is_the_exchange_period_path(deployed):
    a = run_deployment(deployed.design, deployed.built, exchange_period=2e-4, t_end=0.2)
    b = run_deployment(deployed.design, deployed.built, network=Network(exchange_period=2e-4), t_end=0.2)
    for k in a.x:
        assert np.array_equal(a.x[k], b.x[k])
    m = b.deployment["messages"]
    # the clocks are float: each stamp is within half an ulp of t <= t_end (compensated summation), 2^-24 t_end
    assert m["lost"] == 0 and m["stale_discarded"] == 0 and m["max_age"] == pytest.approx(2e-4, abs=0.2 * 2**-23)


def test_bursts_lose_exactly_the_bound_and_the_age_stays_below_it(tmp_path):
    """The agents are generated for the network's clock offsets (their receive check admits a relayed stamp up to
    2 c ahead), and the network's packets are theirs: every one that arrives is accepted."""
    net = Network(exchange_period=4e-4, control_period=1e-4, delay=3e-4, loss=0.1, burst=3, clock_offset=5e-5)
    comp = compile_problem(dataclasses.replace(case_study(), network=net), precision="single", target="deploy",
                           cache_dir=tmp_path)
    r = run_deployment(comp.design, comp.built, network=net, loss_pattern="bursts", t_end=0.05,
                       clock_offsets=(5e-5, -5e-5, 5e-5, -5e-5, 5e-5))
    assert r.status == "ok", r.violation
    m = r.deployment["messages"]
    per_link = m["sent"] // len(r.deployment["network"]["clock_offsets"])
    assert m["refused"] == 0 and m["lost"] == m["sent"] - m["delivered"] - m["stale_discarded"]
    # derived: bursts lose 3 of every 4 on every link, up to one partial cycle per link at the end (the 0.7 below is
    # generous)
    assert 0.7 * m["sent"] <= m["lost"] <= 0.75 * m["sent"] + per_link
    bound = net.age("1", "2") + 1e-4 + 2 * net.clock_offset
    # derived: float clock stamps within half an ulp of t <= t_end = 0.05 each (as above), so the age is within
    # 0.05 * 2^-23 of the bound; generous below: the age must come near the bound (the bound is not vacuous)
    assert 0.9 * (net.age("1", "2") + 1e-4 - 3e-4) < m["max_age"] <= bound + 0.05 * 2**-23


def test_clocks_further_apart_than_the_agents_were_generated_for_are_refused(deployed):
    net = Network(exchange_period=4e-4, control_period=1e-4, clock_offset=5e-5)
    with pytest.raises(SimulationError, match="generated for clocks at most 0 s apart"):
        run_deployment(deployed.design, deployed.built, network=net, t_end=0.01,
                       clock_offsets=(5e-5, -5e-5, 5e-5, -5e-5, 5e-5))


def test_uniform_delays_reorder_and_the_older_message_is_discarded(deployed):
    net = Network(exchange_period=1e-4, delay=1e-3, delay_distribution="uniform", seed=7)
    r = run_deployment(deployed.design, deployed.built, network=net, t_end=0.05)
    m = r.deployment["messages"]
    assert m["stale_discarded"] > 0 and m["lost"] == 0
    assert m["max_age"] <= net.age("1", "2") + 1e-4 + 0.05 * 2**-23  # derived: float stamps, half an ulp each


def test_model_prediction_is_refused_until_generated(deployed):
    with pytest.raises(SimulationError, match="model-based prediction is not generated"):
        run_deployment(deployed.design, deployed.built, network=Network(1e-4, prediction="model"), t_end=0.01)


def test_the_bound_is_not_vacuous_a_run_above_it_fails(deployed, designed):
    net = Network(exchange_period=1e-2, control_period=1e-3)
    # not a tolerance: the run's period 1e-2 must lie above the bound
    assert network_design(designed, net).max_period_bound < 1e-2
    r = run_deployment(deployed.design, deployed.built, network=net)
    assert r.status == "funnel_violation"


def test_network_families_take_the_bounds_at_their_worst():
    from stlgen.montecarlo.network_families import network_members

    net = Network(exchange_period=0.01, delay=0.005, delay_distribution="uniform", loss=0.1, burst=2,
                  clock_offset=1e-3, links=(Link(("1", "2"), loss=0.2, burst=4),))
    quiet, bursts, random = network_members(net, 3)
    assert quiet.network.delay_distribution == "max" and quiet.network.loss == 0
    assert quiet.network.link("1", "2").loss == 0
    assert bursts.loss_pattern == "bursts" and bursts.network.delay_distribution == "max"
    assert bursts.clock_offsets == (1e-3, -1e-3, 1e-3) and bursts.network.link("1", "2").burst == 4
    assert random.network == net and random.clock_offsets is None


def test_the_derived_halves_alone_are_no_certificate(tmp_path):
    """(T) and (O) hold for examples/stiff_funnels.yaml at an ideal 50 us exchange, and the deployment there leaves
    a funnel: the dominance half (D) is what is missing, so the design must refuse (docs/network.md)."""
    from support.problems import ROOT

    problem = load_spec(ROOT / "examples" / "stiff_funnels.yaml")
    net = Network(exchange_period=5e-5)
    comp = compile_problem(dataclasses.replace(problem, network=net), precision="single", target="deploy",
                           cache_dir=tmp_path)
    nd = network_design(comp.design, net)
    # not a tolerance: the bound must admit the run's 5e-5
    assert nd.max_period_bound >= 5e-5 and not nd.certified and "(D)" in nd.reason
    r = run_deployment(comp.design, comp.built_module, dt=5e-5)
    assert r.status == "funnel_violation"


def test_worst_case_members_run_the_deployment_over_each_network_member(tmp_path):
    from stlgen.montecarlo.adversarial import Member
    from stlgen.montecarlo.network_families import network_members
    from stlgen.montecarlo.worst_case import _simulate
    from stlgen.problem.disturbance import Disturbance

    net = Network(exchange_period=1e-4, delay=1e-4, loss=0.1, burst=1, clock_offset=2e-5)
    problem = dataclasses.replace(case_study(), network=net)
    member = Member("sinusoid", "sinusoid[2 Hz]", Disturbance(kind="sinusoidal", bound=6.0, frequency=2 * 6.283185307))
    names = []
    for n in network_members(net, len(problem.agents)):
        outcome, _comp, result = _simulate(problem, member, None, 0.05, "strict", tmp_path, n)
        assert result.deployment["network"]["loss_pattern"] == n.loss_pattern
        assert result.deployment["precision"] == "single"
        names.append(outcome.name)
    assert names == ["sinusoid[2 Hz] x max delay", "sinusoid[2 Hz] x max delay + bursts",
                     "sinusoid[2 Hz] x random (seed 0)"]


def test_simulate_runs_the_spec_network_and_prints_it(tmp_path):
    from click.testing import CliRunner
    from support.problems import EXAMPLE

    from stlgen.cli import main

    spec = tmp_path / "net.yaml"
    spec.write_text(EXAMPLE.read_text() + "network: {exchange_period: 0.0002, control_period: 0.0001, delay: 0.0001,"
                    " loss: {probability: 0.1, burst: 2}}\n")
    res = CliRunner().invoke(main, ["simulate", str(spec), "--out", str(tmp_path / "run"), "--t-end", "0.05",
                                    "--no-classify"])
    assert res.exit_code == 1, res.output  # the windows [1, 2] lie past t = 0.05: not satisfied, but it ran
    line = next(x for x in res.stdout.splitlines() if x.startswith("network: exchange every 0.2 ms"))
    assert "control every 0.1 ms" in line and "delay <= 0.1 ms" in line and "lost" in line
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["deployment"]["network"]["burst"] == 2 and report["deployment"]["messages"]["sent"] > 0


def test_the_per_link_numbers_follow_the_harness_link_order(deployed):
    """run_deployment hands delays and losses per directed link in the order of the C tables LINK_SENDER and
    LINK_RECEIVER; a per-link override must reach its own link."""
    import re

    from stlgen.sim.deployment import deploy_links

    text = deployed.code.files[f"{deployed.code.cname}_deploy.c"]

    def table(name):
        body = re.search(rf"{name}\[\d+\] = \{{(.*?)\}};", text, re.S).group(1)
        return [int(v) for v in re.findall(r"-?\d+", body)]

    ids = deployed.problem.agent_ids
    links = deploy_links(deployed.design)
    assert [ids.index(s) for s, _r in links] == table("LINK_SENDER")
    assert [ids.index(r) for _s, r in links] == table("LINK_RECEIVER")
