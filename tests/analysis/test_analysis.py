"""Graph analysis (Sections 2.2-2.5) and Assumptions 1-3 (tests guard: analysis)."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from support.problems import EDGES, X0, case_study, integrator_agent, paper_agent

from stlgen import stl
from stlgen.analysis.graphs import analyse, require_assumptions
from stlgen.errors import AssumptionError, SpecError, TaskGraphCycleError
from stlgen.problem.problem import Problem, Task


def test_case_study_clusters_k_and_khop_sets():
    an = analyse(case_study())
    assert an.clusters == (("1", "2", "3"), ("4", "5"))
    assert sorted(an.cluster_graph.edges) == [(0, 1)]
    assert an.k == 3
    assert an.khop_neighbors == {"1": ("4", "5"), "2": ("4", "5"), "3": ("5",), "4": ("1", "2"), "5": ("1", "2", "3")}
    assert an.estimated_in_task["2"] == ("4", "5")
    assert all(an.estimated_in_task[a] == () for a in "1345")
    # observers run only for agents some task estimates (4 and 5), with all their k-hop estimators
    assert an.estimates == {"1": ("4", "5"), "2": ("4", "5"), "3": ("5",), "4": (), "5": ()}
    assert len(an.estimator_pairs) == 5
    assert all(c.holds for c in an.assumptions)


def test_observer_scope_all_runs_every_khop_estimator():
    import dataclasses

    p = case_study()
    p = dataclasses.replace(p, design=dataclasses.replace(p.design, observer_scope="all"))
    an = analyse(p)
    assert an.estimates == an.khop_neighbors
    assert len(an.estimator_pairs) == 10


def test_observer_coupling_matrices_and_lambda_min():
    import dataclasses

    p = case_study()
    an = analyse(dataclasses.replace(p, design=dataclasses.replace(p.design, observer_scope="all")))
    lam = {r: c.lambda_min for r, c in an.observers.items()}
    assert lam["4"] == pytest.approx(1.0)
    assert lam["5"] == pytest.approx(2 - math.sqrt(3))
    assert lam["1"] == pytest.approx((3 - math.sqrt(5)) / 2)
    assert lam["2"] == pytest.approx((3 - math.sqrt(5)) / 2)
    assert lam["3"] == pytest.approx(1.0)
    # agent 2 estimating 4: peer 1 (also estimates 4), relay 3 (hears 4)
    inp = an.estimator_inputs[("2", "4")]
    assert inp.peers == ("1",) and inp.relays == ("3",)
    m5 = np.array(an.observers["5"].matrix)
    assert np.allclose(m5, [[2, -1, -1], [-1, 2, -1], [-1, -1, 3]])


def test_task_terms_routing():
    an = analyse(case_study())
    assert an.term_targets["2"] == ("2", "3")    # 4 and 5 are estimated: no term to them
    assert an.term_sources["3"] == ("1", "2", "3")
    assert an.term_sources["4"] == ("4",)


def test_khop_is_shortest_distance_not_path_length():
    # on the triangle 1-2-3, a 2-edge path 1-3-2 exists but 2 is a direct neighbour of 1: not a k-hop neighbour
    an = analyse(case_study())
    assert "2" not in an.khop_neighbors["1"] and "3" not in an.khop_neighbors["1"]


def _problem(edges, tasks, agents=None):
    agents = agents or tuple(paper_agent(a, X0[a]) for a in "12345")
    return Problem("t", agents, tuple(edges), tuple(tasks))


def test_assumption_2_disconnected_graph_names_components():
    p = _problem([("1", "2"), ("2", "3"), ("4", "5")], [Task("1", stl.always(1, 2, stl.ball("1", [0, 0], 1)))])
    an = analyse(p)
    check = [c for c in an.assumptions if c.number == 2][0]
    assert check.holds is False and "{1, 2, 3}" in check.detail and "{4, 5}" in check.detail
    with pytest.raises(AssumptionError) as err:
        require_assumptions(an)
    assert err.value.number == 2


def test_assumption_3_cycle_names_agents():
    def near(a, b):
        return stl.near(a, b, 10.0, dimension=2)
    p = _problem(EDGES, [Task("2", stl.always(1, 2, near("2", "4"))), Task("4", stl.always(1, 2, near("4", "2")))])
    with pytest.raises(TaskGraphCycleError) as err:
        require_assumptions(analyse(p))
    assert err.value.number == 3
    assert "2 \u2192 4 \u2192 2" in str(err.value)


def test_self_loops_are_not_cycles():
    p = _problem(EDGES, [Task("1", stl.always(1, 2, stl.ball("1", [0, 0], 3)))])
    assert all(c.holds for c in analyse(p).assumptions if c.number == 3)


def test_assumption_4_intra_cluster_task_without_communication():
    # 1-2 and 2-3 communicate; 1's task uses 2 and 3, so 3 is in 1's cluster but 1 does not hear 3
    def near(a, b):
        return stl.near(a, b, 10.0, dimension=2)
    edges = [("1", "2"), ("2", "3"), ("3", "4"), ("4", "5")]
    p = _problem(edges, [Task("1", stl.always(1, 2, near("1", "2"), near("1", "3"))),
                         Task("2", stl.always(1, 2, near("2", "3")))])
    an = analyse(p)
    check = [c for c in an.assumptions if c.number == 4][0]
    assert check.holds is False and "1 \u2192 3" in check.detail
    with pytest.raises(AssumptionError) as err:
        require_assumptions(an)
    assert err.value.number == 4


def test_heterogeneous_state_sizes():
    agents = (paper_agent("a", (0.0, 0.0)), integrator_agent("b", (1.0, 2.0, 3.0)),
              integrator_agent("c", (0.5, 0.5, 0.5)), integrator_agent("d", (4.0, 4.0, 4.0)))
    tasks = [Task("b", stl.always(1, 2, stl.near("b", "d", 30.0, dimension=3),
                                  stl.ball("b", [0, 0, 0], 20.0, squared=True))),
             Task("a", stl.always(1, 2, stl.ball("a", [1, 1], 2.0)))]
    p = Problem("het", agents, (("a", "b"), ("b", "c"), ("c", "d")), tuple(tasks))
    an = analyse(p)
    assert an.k == 2 and an.khop_neighbors["b"] == ("d",)
    assert an.observers["d"].estimators == ("b",)          # a is 3 hops from d > k = 2
    assert an.khop_neighbors["a"] == ("c",)
    assert an.estimated_in_task["b"] == ("d",)


@pytest.mark.parametrize("edges, message", [
    ([("1", "9")], "agent '9', which does not exist"),
    ([("1", "1")], "self-edge"),
    ([("1", "2"), ("2", "1")], "listed twice"),
])
def test_bad_edges_are_spec_errors(edges, message):
    with pytest.raises(SpecError, match=message):
        _problem(edges, [])


def test_duplicate_agent_and_wrong_dimension():
    with pytest.raises(SpecError, match="duplicate agent id '1'"):
        Problem("t", (paper_agent("1", (0, 0)), paper_agent("1", (1, 1))), (), ())
    with pytest.raises(SpecError, match="centre has 3 components"):
        _problem(EDGES, [Task("1", stl.always(1, 2, stl.ball("1", [0, 0, 0], 1)))])
    with pytest.raises(SpecError, match="unknown agent '7'"):
        _problem(EDGES, [Task("1", stl.always(1, 2, stl.near("1", "7", 1.0, dimension=2)))])
    with pytest.raises(SpecError, match="a > b"):
        stl.always(2, 1, stl.ball("1", [0, 0], 1))
    with pytest.raises(SpecError, match="initial state has 3 components"):
        x = ca.SX.sym("x", 2)
        from stlgen.problem.agent import make_agent

        make_agent("1", [x[0], x[1]], ca.SX.eye(2), x, (0, 0, 0))
    with pytest.raises(SpecError, match="only a predicate can be negated"):
        stl.negate(stl.Conjunction((stl.ball("1", [0, 0], 1),)))
