"""The spec's ``network:`` section and the Network value: the section read, and every bad value a located
SpecError (docs/spec-format.md, "network")."""
from __future__ import annotations

import dataclasses
import math

import pytest
from support.problems import EXAMPLE, case_study

from stlgen.errors import SpecError
from stlgen.problem.network import Link, Network
from stlgen.spec.reader import load_spec, load_spec_text

NETWORK = ("network:\n  exchange_period: 0.01\n  control_period: 0.001\n  delay: 0.01\n"
           "  loss: {probability: 0.1, burst: 3}\n")


def _spec(extra: str) -> str:
    return EXAMPLE.read_text() + extra


def test_the_section_is_read_and_without_it_there_is_no_network():
    assert load_spec(EXAMPLE).network is None
    net = load_spec_text(_spec(NETWORK + "  links:\n    - {link: [3, 2], delay: 0.02}\n"), filename="n.yaml").network
    assert net == Network(exchange_period=0.01, control_period=0.001, delay=0.01, loss=0.1, burst=3,
                          links=(Link(("2", "3"), delay=0.02),))
    assert net.age("1", "2") == pytest.approx(4 * 0.01 + 0.01) and net.age("2", "3") == pytest.approx(0.06)
    assert net.link("2", "3").burst == 3  # unset override fields take the network's


@pytest.mark.parametrize("extra, message", [
    ("network: {exchange_period: .nan}", "exchange_period: expected a finite number"),
    ("network: {exchange_period: 0}", "exchange_period must be > 0"),
    ("network: {exchange_period: 0.01, delay: -1}", "delay must be >= 0"),
    ("network: {exchange_period: 0.01, loss: {probability: 0.1}}", "needs a longest burst"),
    ("network: {exchange_period: 0.01, loss: {probability: 1, burst: 2}}", "must be < 1"),
    ("network: {exchange_period: 0.01, control_period: 0.003}", "whole multiple of control_period"),
    ("network: {exchange_period: 0.01, links: [{link: [1, 5]}]}", "link 1-5 is not an edge"),
    ("network: {exchange_period: 0.01, links: [{link: [1, 2]}, {link: [2, 1]}]}", "overridden twice"),
    ("network: {exchange_period: 0.01, links: [{link: [1, 9]}]}", "agent '9' does not exist"),
    ("network: {exchange_period: 0.01, delai: 1}", "did you mean 'delay'"),
    ("network: {exchange_period: 0.01, prediction: magic}", "prediction"),
])
def test_bad_values_are_named_spec_errors_with_their_line(extra, message):
    with pytest.raises(SpecError, match=message) as err:
        load_spec_text(_spec(extra), filename="n.yaml")
    assert err.value.file == "n.yaml" and err.value.line == EXAMPLE.read_text().count("\n") + 1


def test_the_python_api_refuses_unbounded_ages():
    with pytest.raises(SpecError, match="infinite"):
        Network(exchange_period=0.01, delay=math.inf)
    with pytest.raises(SpecError, match="needs a longest burst"):
        Network(exchange_period=0.01, loss=0.2)
    with pytest.raises(SpecError, match="not an edge"):
        dataclasses.replace(case_study(), network=Network(0.01, links=(Link(("1", "5")),)))
