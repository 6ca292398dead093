"""Worst admissible disturbances (issue 14 item 5): the families of stlgen.montecarlo.adversarial and the worst-case run
(tests guard: simulation guarantees)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from support.problems import EXAMPLE, case_study

from stlgen.analysis.graphs import analyse
from stlgen.cli import main
from stlgen.design.assembly import design as make_design
from stlgen.montecarlo.adversarial import (
    bang_bang_family,
    constant_family,
    gradient_family,
    member_spec,
    sinusoid_family,
    worst_case_members,
)
from stlgen.montecarlo.worst_case import run_worst_case
from stlgen.problem.disturbance import Disturbance
from stlgen.sim.disturbance import DisturbanceSource
from stlgen.sim.result import SimulationResult
from stlgen.spec.reader import load_spec


def test_constants_are_corners_of_the_box_shared_orthants_first_without_repeats():
    p = case_study()
    members = constant_family(p, samples=28)
    values = [m.disturbance.values for m in members]
    assert all(len(v) == 1 and all(abs(c) == 6.0 for c in v[0]) for v in values)
    assert len({v[0] for v in values}) == len(values) and 28 <= len(values) <= 32
    # the four orthants every agent shares come first
    assert [m.name for m in members[:4]] == ["constant[++++++++++]", "constant[-+-+-+-+-+]",
                                              "constant[+-+-+-+-+-]", "constant[----------]"]
    # a problem with few components gets every orthant
    from stlgen.problem.problem import Problem

    one = Problem("one", (p.agents[2],), (), (p.tasks[2],), disturbance=Disturbance("uniform", 1.0))
    assert sorted(m.name for m in constant_family(one)) == ["constant[++]", "constant[+-]", "constant[-+]",
                                                            "constant[--]"]


def test_bang_bang_is_at_the_bound_and_switches_at_its_rate():
    p = case_study()
    members = bang_bang_family(p, rates=(2.0,))
    assert [m.name for m in members] == ["bang_bang[2 Hz, in phase]", "bang_bang[2 Hz, quadrature]"]
    src = DisturbanceSource(members[0].disturbance, p.agents)
    assert np.array_equal(src(0.1, 0, 1e-4), np.full(10, 6.0)) and np.array_equal(src(0.4, 0, 1e-4), np.full(10, -6.0))
    quad = DisturbanceSource(members[1].disturbance, p.agents)(0.1, 0, 1e-4)
    assert np.array_equal(np.abs(quad), np.full(10, 6.0)) and len(set(quad[:4])) == 2


def test_sinusoids_reach_the_nyquist_rate_of_the_step():
    p = case_study()
    members = sinusoid_family(p, dt=1e-4)
    assert members[-1].name == "sinusoid[5000 Hz, Nyquist]"
    assert math.isclose(members[-1].disturbance.frequency, math.pi / 1e-4)
    assert [m.disturbance.frequency / (2 * math.pi) for m in members[:-1]] == pytest.approx([0.2, 2, 20, 200, 2000])
    assert len(sinusoid_family(p, dt=1e-3)) == 5   # 2000 Hz is above 1/(2 dt) = 500 Hz


def _still(p, t_end=2.0):
    """A 'nominal' run that stays at the initial states (to check the gradient signs by hand)."""
    t = np.linspace(0.0, t_end, 5)
    x = {a.id: np.tile(a.initial_state, (t.size, 1)) for a in p.agents}
    return SimulationResult("c", 1e-3, t_end, 0, 0, "rk4", 0, 0.0, t, x, {}, {}, {}, {}, {}, {}, {}, {}, "ok")


def test_gradient_members_push_each_task_down_and_up_along_its_gradient():
    p = case_study()
    d = make_design(p, analyse(p))
    members = gradient_family(p, d, _still(p), hold=0.5)
    assert [m.name for m in members[:2]] == ["gradient[task 1, down]", "gradient[task 1, up]"]
    by_name = {m.name: m.disturbance for m in members}
    down3 = np.array(by_name["gradient[task 3, down]"].values)
    assert down3.shape == (5, 10)
    # task 3: ||x_3 - c||^2 <= 7 with x_3(0) = (0, -5), c = (-1.175, -1.618): down pushes away from c
    assert np.array_equal(down3[0], [0, 0, 0, 0, 6.0, -6.0, 0, 0, 0, 0])
    assert np.array_equal(np.array(by_name["gradient[task 3, up]"].values), -down3)
    # task 2 involves agents 2..5 (3 true, 4 and 5 estimated): every one of them is pushed, agent 1 is not
    down2 = np.array(by_name["gradient[task 2, down]"].values)[0]
    assert np.all(down2[:2] == 0) and np.all(np.abs(down2[2:]) == 6.0)
    spec = member_spec(members[4], p)
    assert spec["kind"] == "table" and spec["values"]["3"][0] == [6.0, -6.0]


def test_worst_case_run_reports_every_member(tmp_path):
    p = case_study()
    nominal, pairs = run_worst_case(p, families=("sinusoid",), t_end=0.2, cache_dir=tmp_path)
    assert nominal.satisfied is False and nominal.reason.startswith("task of agent")  # the window [1, 2] not reached
    assert [m.name for m, _o in pairs] == [m.name for m in sinusoid_family(p)]
    assert all(o.status == "ok" and o.min_robustness is None for _m, o in pairs)
    assert [a for a, _r in pairs[0][1].robustness] == ["1", "2", "3", "4", "5"]
    with pytest.raises(ValueError, match="unknown disturbance family 'squares'"):
        worst_case_members(p, None, None, families=("squares",))


def test_gradient_members_are_recomputed_along_their_own_trajectory(tmp_path):
    p = case_study()
    _nominal, pairs = run_worst_case(p, families=("gradient",), t_end=0.3, cache_dir=tmp_path, gradient_passes=2)
    names = [m.name for m, _o in pairs]
    assert names[:2] == ["gradient[task 1, down]", "gradient[task 1, up]"] and len(names) == 20
    assert names[10:12] == ["gradient[task 1, down, pass 2]", "gradient[task 1, up, pass 2]"]
    first = {(m.task, m.sense): m.disturbance.values for m, _o in pairs if m.stage == 1}
    second = {(m.task, m.sense): m.disturbance.values for m, _o in pairs if m.stage == 2}
    assert first.keys() == second.keys() and any(first[k] != second[k] for k in first)
    # the first knot is the same (same initial state), the trajectories then differ
    assert all(first[k][0] == second[k][0] for k in first)


def test_cli_worst_case_writes_the_table_and_exit_code(tmp_path):
    out = tmp_path / "wc"
    res = CliRunner().invoke(main, ["montecarlo", str(EXAMPLE), "--out", str(out), "--family", "sinusoid",
                                    "--family", "bang_bang", "--t-end", "2.0", "--dt", "2e-4"])
    summary = json.loads((out / "worst_case.json").read_text())
    assert set(summary["families"]) == {"sinusoid", "bang_bang"}
    assert summary["families"]["sinusoid"]["members"] == len(sinusoid_family(load_spec(EXAMPLE), dt=2e-4))
    failed = [m for m in summary["members"] if not m["satisfied"]]
    assert res.exit_code == (1 if failed else 0), res.output
    assert "sinusoid[2500 Hz, Nyquist]" in res.output and (out / "worst_case.csv").read_text().count("\n") == len(
        summary["members"]) + 1
    for m in failed:
        assert m["reason"]
    bad = CliRunner().invoke(main, ["montecarlo", str(EXAMPLE), "--out", str(out), "--worst-case",
                                    "--vary-initial", "0.1"])
    assert bad.exit_code == 2 and "no --vary-initial" in bad.output
    ok = [m for m in summary["members"] if m["satisfied"]]
    for m in ok:   # a satisfied member has a positive robustness for every task
        assert all(m[f"robustness_{a}"] > 0 for a in "12345") and m["min_robustness"] == min(
            m[f"robustness_{a}"] for a in "12345")


def test_case_study_holds_for_every_worst_case_disturbance(tmp_path):
    """Theorem 1 on the paper's case study for every member of every family at the bound |w_k| <= 6, at the spec's
    dt (with rho_max_fraction 0.5 three members left a funnel; the tuning of docs/design-rules.md holds them all)."""
    p = load_spec(EXAMPLE)
    nominal, pairs = run_worst_case(p, cache_dir=tmp_path, jobs=2)
    assert nominal.satisfied
    failed = [(m.name, o.reason) for m, o in pairs if not o.satisfied]
    assert not failed
