"""The design for a network (docs/network.md): the derived bounds (T) and (O), their independent re-derivation, the
refusal (no network is certified while the dominance half (D) is not derived) and ``design --json``."""
from __future__ import annotations

import dataclasses
import json

import pytest
from click.testing import CliRunner
from e2e.test_generated_problems import problems as generated_problems
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.problems import EXAMPLE, case_study

from stlgen.analysis.graphs import analyse
from stlgen.cli import main
from stlgen.design import design
from stlgen.design.network.margins import margins
from stlgen.design.network.verdict import control_gain, network_design, observer_gain
from stlgen.problem.network import Link, Network
from stlgen.reference.network_check import check_network
from stlgen.reference.network_check import control_gain as ref_control_gain
from stlgen.reference.network_check import observer_gain as ref_observer_gain

NETWORK = ("network:\n  exchange_period: 0.01\n  control_period: 0.001\n  delay: 0.01\n"
           "  loss: {probability: 0.1, burst: 3}\n")


def _spec(extra: str) -> str:
    return EXAMPLE.read_text() + extra


@pytest.fixture(scope="module")
def designed():
    p = case_study()
    return design(p, analyse(p))


def test_the_sub_funnel_gains_match_a_numerical_maximum():
    for mu in (0.01, 0.1, 0.45):
        # generous: the reference's grid contains the interval's ends, where the maximum is, evaluated in another order;
        # e + 1 from e = -1 + mu loses up to u/mu = 1.1e-14 relative (mu = 0.01); a wrong formula is off at order 1
        assert control_gain(mu) == pytest.approx(ref_control_gain(mu), rel=1e-9)
        for gain in ("derivative", "printed"):
            assert observer_gain(mu, gain) == pytest.approx(ref_observer_gain(mu, gain), rel=1e-9)  # generous: as above


def test_the_case_study_is_refused_at_10_ms_naming_the_bound(designed):
    net = Network(exchange_period=0.01, control_period=0.001, delay=0.01, loss=0.1, burst=3)
    nd = network_design(designed, net)
    assert not nd.certified and nd.as_dict()["max_exchange_period"] is None
    assert "funnel motion (O)" in nd.reason and nd.max_period_bound == 0.0
    assert nd.margins.worst < 0
    check = check_network(designed, nd)
    assert check.ok, check.failures


def test_the_reference_catches_a_changed_number(designed):
    net = Network(exchange_period=1e-3, delay=1e-3, loss=0.1, burst=2, clock_offset=1e-4,
                  links=(Link(("1", "3"), delay=2e-3),))
    nd = network_design(designed, net)
    assert check_network(designed, nd).ok
    wrong = dataclasses.replace(nd.inputs, funnel_min={k: 1.1 * v for k, v in nd.inputs.funnel_min.items()})
    m = margins(designed, net, wrong, nd.margins.mu, nd.margins.mu_observer, control_gain(nd.margins.mu),
                observer_gain(nd.margins.mu_observer, designed.gain))
    assert not check_network(designed, dataclasses.replace(nd, margins=m)).ok


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(period=st.floats(1e-4, 5e-2), delay=st.floats(0, 5e-2), burst=st.integers(0, 5),
       offset=st.floats(0, 1e-3), steps=st.integers(1, 10), model=st.booleans())
def test_generated_networks_are_never_certified_and_the_reference_agrees(designed, period, delay, burst, offset,
                                                                         steps, model):
    net = Network(exchange_period=period * steps, control_period=period, delay=delay, loss=0.05 if burst else 0.0,
                  burst=burst, clock_offset=offset, prediction="model" if model else "hold")
    nd = network_design(designed, net)
    assert not nd.certified  # the dominance half (D) is not derived: no network is certified (docs/network.md)
    assert check_network(designed, nd, samples=500).ok
    slower = network_design(designed, net.with_period(2 * net.exchange_period), nd.inputs)
    # roundoff allowance (generous): terms the age does not enter are equal up to a few ulp
    assert slower.margins.worst <= nd.margins.worst + 1e-12  # every bound grows with the information age


def test_design_json_reports_the_network_and_refuses(tmp_path):
    spec = tmp_path / "net.yaml"
    spec.write_text(_spec(NETWORK))
    res = CliRunner().invoke(main, ["design", str(spec), "--json", "--no-certify-dt"])
    assert res.exit_code == 3, res.output
    data = json.loads(res.stdout[res.stdout.index("{"):res.stdout.rindex("}") + 1])
    net = data["network"]
    assert net["max_exchange_period"] is None and net["certified"] is False
    assert net["max_exchange_period_bound"] == 0.0 and net["network"]["exchange_period"] == 0.01
    assert {m["kind"] for m in net["margins"]} == {"tightening (T)", "funnel motion (O)", "observer motion (O)"}
    assert "network not certified" in res.output


@settings(max_examples=8, deadline=None)
@given(problem=generated_problems(), period=st.floats(1e-4, 2e-2),
       delay=st.floats(0, 2e-2), burst=st.integers(0, 3))
def test_generated_problems_and_networks_are_never_certified_and_the_reference_agrees(problem, period, delay, burst):
    """"design ok for this network" then a failed deployment cannot happen: no network is certified while the
    dominance half (D) is not derived; what is derived, (T) and (O), is re-derived independently."""
    from stlgen.errors import AssumptionError

    try:
        d = design(problem, analyse(problem))
    except AssumptionError:
        return
    nd = network_design(d, Network(exchange_period=period, delay=delay, loss=0.1 if burst else 0.0, burst=burst))
    assert not nd.certified and nd.as_dict()["max_exchange_period"] is None
    assert check_network(d, nd, samples=300).ok


def test_the_network_check_never_imports_the_derivation():
    """Independence: stlgen.reference.network_check reads the problem, the network and the designed numbers, never
    stlgen.design.network (the derivation it re-derives), the laws, the generated code or the build."""
    import ast
    import inspect

    from stlgen.reference import network_check

    imported = set()
    for node in ast.walk(ast.parse(inspect.getsource(network_check))):
        if isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported.update(n.name for n in node.names)
    assert not {m for m in imported if m.startswith(("stlgen.design", "stlgen.laws", "stlgen.codegen", "stlgen.build"))}
    assert {"stlgen.reference", "stlgen.sympy_bridge"} <= imported  # its own bounds and the sympy bridge
