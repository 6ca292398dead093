"""The literal true of eq. (definition of non temporal formula), psi ::= true | mu | not mu | psi and psi:
parsing, monitoring, design and verification (tests guard: semantics, design, simulation guarantees)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner
from support.problems import EXAMPLE

from stlgen import stl
from stlgen.cli import main
from stlgen.errors import SpecError
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.formulas import parse_formula, parse_predicate
from stlgen.spec.reader import load_spec, load_spec_text
from stlgen.stl import semantics
from stlgen.verify.verdict import verify

TASK_3 = 'task: "G[1,2]( norm(x[3] - [-1.175, -1.618])^2 <= 7 )"'
TASK_1 = 'task: "G[1,2]( norm(x[1] - [0, 2]) <= 7 &'


def _variant(tmp_path=None):
    """The case study with agent 3's task only true and a true conjunct in agent 1's task."""
    text = EXAMPLE.read_text()
    assert TASK_3 in text and TASK_1 in text
    text = text.replace(TASK_3, 'task: "G[1,2] true"')
    text = text.replace(TASK_1, 'task: "G[1,2]( true & norm(x[1] - [0, 2]) <= 7 &')
    if tmp_path is not None:
        (tmp_path / "true.yaml").write_text(text)
        return tmp_path / "true.yaml"
    return load_spec_text(text)


@pytest.fixture(scope="module")
def agents():
    return {a.id: a for a in load_spec(EXAMPLE).agents}


def test_true_as_a_conjunct_is_dropped_and_remembered(agents):
    f = parse_formula("G[1,2](true & norm(x[3] - [1, 2]) <= 3 and true)", agents, "3")
    plain = parse_formula("G[1,2](norm(x[3] - [1, 2]) <= 3)", agents, "3")
    assert f.body.literals == plain.body.literals and f.body.top and not plain.body.top
    assert f.text == "G[1,2](true & (norm(x[3] - [1, 2]) <= 3))"
    assert not f.body.trivial
    # the Python API reads the same
    api = stl.always(1, 2, stl.TRUE, stl.ball("3", [1, 2], 3))
    assert api.body.literals == plain.body.literals and api.body.top


@pytest.mark.parametrize("text", ["F[0,2] true", "G[0,2] (true and true)", "F[0,1] G[0,1] true"])
def test_a_formula_of_only_true_is_trivial(text, agents):
    f = parse_formula(text, agents, "3")
    assert f.body.trivial and f.body.literals == ()


@pytest.mark.parametrize("text, message", [
    ("G[0,2] !true", "negation of true"),
    ("G[0,2] (not true & norm(x[3]) <= 1)", "negation of true"),
    ("G[0,1] (true | norm(x[3]) <= 1)", "disjunction"),
])
def test_true_outside_the_fragment_is_refused(text, message, agents):
    with pytest.raises(SpecError, match=message):
        parse_formula(text, agents, "3")


def test_true_is_not_a_predicate_on_its_own(agents):
    with pytest.raises(SpecError, match="the literal true is not a predicate"):
        parse_predicate("true", agents, "3")
    with pytest.raises(SpecError, match="needs at least one predicate"):
        stl.Conjunction(())


def test_the_monitor_gives_true_robustness_plus_infinity():
    t = np.linspace(0, 3, 31)
    x = {"3": np.zeros((31, 2))}
    ev = semantics.evaluate(stl.eventually(1, 2, stl.TRUE), t, x)
    assert ev.robustness == math.inf and ev.satisfied and ev.conjuncts == ()
    # as a conjunct it changes nothing
    ball = stl.ball("3", [0.5, 0], 1)
    with_true = semantics.robustness(stl.always(1, 2, stl.TRUE, ball), t, x)
    assert with_true == semantics.robustness(stl.always(1, 2, ball), t, x) == pytest.approx(0.5)


def test_trivial_tasks_need_no_funnel_and_are_verified_satisfied():
    p = _variant()
    assert [t.agent for t in p.trivial_tasks] == ["3"] and "3" not in {t.agent for t in p.tasks}
    compiled = compile_problem(p)
    assert "3" not in compiled.design.tasks and set(compiled.design.tasks) == {"1", "2", "4", "5"}
    # the true conjunct of agent 1 leaves its design as it was
    base = compile_problem(load_spec(EXAMPLE), do_build=False).design.tasks["1"]
    assert compiled.design.tasks["1"].rho_max == base.rho_max and len(compiled.design.tasks["1"].conjuncts) == 3
    result = run_compiled(compiled.design, compiled.built)
    ver = verify(compiled.design, result)
    v3 = next(tv for tv in ver.tasks if tv.agent == "3")
    assert v3.satisfied and v3.min_robustness is None and "trivially true" in v3.reason
    assert ver.satisfied, [(tv.agent, tv.reason, tv.min_robustness) for tv in ver.tasks]


def test_design_reports_the_trivial_task(tmp_path):
    spec = _variant(tmp_path)
    res = CliRunner().invoke(main, ["design", str(spec)])
    assert res.exit_code == 0, res.output
    assert "task of agent 3: G[1,2] true: trivially true" in res.output
    res = CliRunner().invoke(main, ["design", str(spec), "--json"])
    assert '"3": "G[1,2] true"' in res.output


def test_a_problem_whose_tasks_are_all_true_designs_runs_and_is_satisfied():
    import re

    p = load_spec_text(re.sub(r'task: "G\[1,2\].*"', 'task: "G[1,2] true"', EXAMPLE.read_text()))
    assert p.tasks == () and len(p.trivial_tasks) == 5
    compiled = compile_problem(p)
    assert compiled.design.tasks == {}
    result = run_compiled(compiled.design, compiled.built, t_end=0.5)
    ver = verify(compiled.design, result)
    assert result.ok and ver.satisfied and all(tv.reason.startswith("trivially true") for tv in ver.tasks)
