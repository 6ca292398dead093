"""Guards the scenario generator (stlgen.spec.scenarios): the generated problems have the structure the paper's
assumptions need (Assumptions 1-3: acyclic task graph, communicating cluster-mates, estimated neighbours exactly
`hops` hops away in another cluster), the strict design passes at every size, a small closed loop of each kind
satisfies every task, the output is deterministic and goes through the spec loader, and agents of one structure
share kernels so that their number does not grow with N."""
from __future__ import annotations

import functools

import networkx as nx
import numpy as np
import pytest
import yaml

from stlgen.analysis.graphs import analyse
from stlgen.design.assembly import design
from stlgen.errors import SpecError
from stlgen.laws.kernels import build_laws
from stlgen.spec import scenario_geometry, scenarios
from stlgen.spec.reader import TOP_KEYS, load_spec
from stlgen.stl.forms import Relative
from stlgen.stl.robustness import form_of

KINDS = scenarios.KINDS


@functools.lru_cache(maxsize=None)
def designed(kind: str, n: int, heterogeneous: bool = False, hops: int = 2):
    """(problem, analysis, design), strict design. Timings are measured by benchmarks/scale.py, not here."""
    problem = scenarios.scenario_problem(kind, n, hops=hops, heterogeneous=heterogeneous)
    an = analyse(problem)
    dz = design(problem, an)
    return problem, an, dz


def kernel_counts(kind: str, n: int, heterogeneous: bool) -> dict[str, int]:
    laws = build_laws(designed(kind, n, heterogeneous)[2])
    counts = {"total": len(laws.kernels)}
    for k in laws.kernels:
        counts[k.kind] = counts.get(k.kind, 0) + 1
    return counts


# ----------------------------------------------------------------------------------------------------------
# structure
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("heterogeneous", [False, True])
@pytest.mark.parametrize("hops", [1, 2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_structure_meets_assumptions_1_to_3(kind, hops, heterogeneous):
    problem, an, _dz = designed(kind, 60, heterogeneous, hops)
    assert [a.holds for a in an.assumptions] == [True, True, True]
    comm = an.communication
    assert nx.is_connected(comm)
    if kind == "chain":
        assert comm.number_of_edges() == 59
    elif kind == "ring":
        assert comm.number_of_edges() == 60 and comm.has_edge("60", "1")
    else:  # 8 columns: 7 full rows of right edges and 52 down edges; last row 4 agents
        assert comm.number_of_edges() == 7 * 7 + 3 + 52

    # every task edge points to a lower index (so G_T and G' are acyclic)
    for (i, j) in an.task_graph.edges:
        assert i == j or int(j) < int(i)
    assert nx.is_directed_acyclic_graph(an.cluster_graph)
    # clusters are short segments of consecutive agents
    for cluster in an.clusters:
        ids = [int(a) for a in cluster]
        assert len(ids) <= scenario_geometry.SEGMENT and ids == list(range(ids[0], ids[0] + len(ids)))

    estimated = {(i, j) for i in an.agents for j in an.estimated_in_task[i]}
    if hops == 1:
        assert not estimated and an.k == 1 and not an.observers
        return
    assert len(estimated) >= 10 and an.k == hops
    for (i, j) in estimated:
        assert an.hops[(i, j)] == hops                       # exactly `hops` hops away
        assert an.cluster_of[i] != an.cluster_of[j]           # in another cluster
        assert problem.agent(i).n == problem.agent(j).n
    # initial estimates are given for every running estimator, within 0.3 of the truth
    for (i, r) in an.estimator_pairs:
        assert (i, r) in problem.initial_estimates
        err = np.array(problem.initial_estimates[(i, r)]) - np.array(problem.agent(r).initial_state)
        # derived: (x + e) - x is e up to a rounding of x's size (ulp(10) = 1.8e-15)
        assert np.max(np.abs(err)) <= scenario_geometry.ESTIMATE_ERROR + 1e-9


@pytest.mark.parametrize("kind", KINDS)
def test_three_task_shapes_with_the_right_forms(kind):
    problem, an, _dz = designed(kind, 50)
    shapes = {}
    for t in problem.tasks:
        forms = [form_of(lit) for lit in t.formula.body.literals]
        assert forms[0].agents == (t.agent,) and forms[0].squared       # containment, a squared ball
        for f in forms[1:]:
            assert isinstance(f, Relative) and f.squared and f.agent == t.agent
        shapes[len(forms)] = shapes.get(len(forms), 0) + 1
        if len(forms) >= 2:
            assert forms[1].other in an.comm_neighbors[t.agent]         # formation with a neighbour
        if len(forms) == 3:
            assert forms[2].other in an.estimated_in_task[t.agent]      # the estimated neighbour
    assert set(shapes) == {1, 2, 3}


def test_heterogeneous_models_are_valid_and_mixed():
    problem, an, _dz = designed("chain", 60, True)
    models = [a.model for a in problem.agents]
    assert set(models) == {"paper", "integrator", "damped", "body3d"}
    assert [models[i - 1] for i in (3, 6, 9, 12)] == ["integrator", "damped", "integrator", "damped"]
    assert models[27:36] == ["body3d"] * 9 and problem.agent("28").n == 3
    rng = np.random.default_rng(0)
    for a in problem.agents:  # Assumption 1 (ii): g g^T positive definite
        for _ in range(5):
            g = np.array(a.input_matrix(rng.normal(scale=3.0, size=a.n)))
            # derived: g g^T is I (rotations) or 1.09 I (damped): smallest eigenvalue >= 1, up to roundoff
            assert np.linalg.eigvalsh(g @ g.T)[0] > 0.5
    # 3-D agents keep formations and estimated offsets among themselves
    assert len(problem.task_of("32").formula.body.literals) == 3 and an.estimated_in_task["32"] == ("30",)
    # the grid: every third column the 2-D alternates, every fourth band of three rows 3-D; 2-D agents
    # estimate 3-D ones and the other way round
    problem, an, _dz = designed("grid", 200, True)
    assert {problem.agent(str(i)).model for i in (3, 18)} == {"integrator", "damped"}
    assert problem.agent(str(9 * 15 + 1)).model == "body3d"
    dims = {a.id: a.n for a in problem.agents}
    mixed = [(i, r) for (i, r) in an.estimator_pairs if dims[i] != dims[r]]
    assert {dims[r] for _i, r in mixed} == {2, 3}


def test_large_hops_scale_the_geometry_and_still_design():
    # grid, hops 4: 36 estimators of an agent, lambda_min(M_r) ~ 0.19, delta ~ 0.9 in the window
    problem, an, dz = designed("grid", 100, False, 4)
    assert an.k == 4
    ball = form_of(problem.task_of("1").formula.body.literals[0])
    assert ball.bound > scenarios.TARGET_BOUND
    assert dz.ok
    small = form_of(designed("chain", 60)[0].task_of("1").formula.body.literals[0])
    assert small.bound == scenarios.TARGET_BOUND


# ----------------------------------------------------------------------------------------------------------
# the design passes at every size
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [5, 20, 50, 200])
@pytest.mark.parametrize("kind", KINDS)
def test_design_passes(kind, n):
    for heterogeneous in (False, True):
        problem, an, dz = designed(kind, n, heterogeneous)
        assert dz.ok and len(problem.agents) == n
        assert all(c.holds is not False for c in dz.assumptions)
        assert set(dz.tasks) == set(problem.agent_ids)
        if n >= 20:
            assert an.k == 2 and dz.observer_funnels


@pytest.mark.parametrize("kind,heterogeneous", [("chain", False), ("grid", True)])
def test_design_passes_at_1000_agents(kind, heterogeneous):
    problem, an, dz = designed(kind, 1000, heterogeneous)
    assert dz.ok and len(dz.tasks) == 1000
    assert len(an.clusters) > 300


# ----------------------------------------------------------------------------------------------------------
# a small closed loop of each kind satisfies every task
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_simulated_tasks_are_satisfied(kind, tmp_path):
    from stlgen.pipeline import compile_problem
    from stlgen.sim.compiled import run_compiled
    from stlgen.verify.verdict import verify

    problem = scenarios.scenario_problem(kind, 10, heterogeneous=(kind != "chain"))
    compiled = compile_problem(problem, cache_dir=tmp_path)
    result = run_compiled(compiled.design, compiled.built)
    assert result.ok, result.violation
    verdict = verify(compiled.design, result)
    assert verdict.satisfied
    assert len(verdict.tasks) == 10 and all(v.satisfied and v.min_robustness > 0 for v in verdict.tasks)
    assert verdict.observer_ok and verdict.observer_max_ratio < 1.0
    assert compiled.analysis.observers  # the k-hop observer is exercised


def test_simulated_heterogeneous_with_3d_agents(tmp_path):
    from stlgen.pipeline import compile_problem
    from stlgen.sim.compiled import run_compiled
    from stlgen.verify.verdict import verify

    problem = scenarios.scenario_problem("chain", 40, hops=3, heterogeneous=True)
    compiled = compile_problem(problem, cache_dir=tmp_path)
    an = compiled.analysis
    dims = {a.id: a.n for a in problem.agents}
    assert an.k == 3 and any(dims[i] != dims[r] for (i, r) in an.estimator_pairs)
    assert any(dims[r] == 3 for i in an.agents for r in an.estimated_in_task[i])
    result = run_compiled(compiled.design, compiled.built)
    assert result.ok, result.violation
    verdict = verify(compiled.design, result)
    assert verdict.satisfied and all(v.min_robustness > 0 for v in verdict.tasks)


# ----------------------------------------------------------------------------------------------------------
# spec data, loader, determinism, files
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_text_is_the_data_and_deterministic(kind):
    for heterogeneous in (False, True):
        data = scenarios.scenario(kind, 40, hops=3, heterogeneous=heterogeneous, seed=7)
        text = scenarios.scenario_text(kind, 40, hops=3, heterogeneous=heterogeneous, seed=7)
        assert yaml.safe_load(text) == data
        assert text == scenarios.scenario_text(kind, 40, hops=3, heterogeneous=heterogeneous, seed=7)
        assert set(data) <= set(TOP_KEYS)
    other = scenarios.scenario_text(kind, 40, hops=3, seed=8)
    assert other != scenarios.scenario_text(kind, 40, hops=3, seed=7)


def test_seed_changes_numbers_not_structure():
    a = designed("grid", 50)[1]
    b = analyse(scenarios.scenario_problem("grid", 50, seed=3))
    assert a.clusters == b.clusters and a.estimator_pairs == b.estimator_pairs
    pa = designed("grid", 50)[0]
    pb = scenarios.scenario_problem("grid", 50, seed=3)
    assert pa.agent("7").initial_state != pb.agent("7").initial_state


def test_write_scenario_and_load_it(tmp_path):
    path = scenarios.write_scenario("ring", 12, tmp_path / "sub" / "ring.yaml", hops=3, heterogeneous=True, seed=2)
    assert path == tmp_path / "sub" / "ring.yaml"
    assert path.read_text(encoding="utf-8") == scenarios.scenario_text("ring", 12, hops=3, heterogeneous=True, seed=2)
    assert [p.name for p in path.parent.iterdir()] == ["ring.yaml"]  # no temporary left behind
    problem = load_spec(path)
    assert problem.name == "ring12_h3_het_s2" and len(problem.agents) == 12


def test_cli_writes_a_scenario(tmp_path):
    from click.testing import CliRunner

    from stlgen.cli import main

    out = tmp_path / "grid.yaml"
    res = CliRunner().invoke(main, ["scenario", "grid", "--agents", "30", "--out", str(out), "--heterogeneous"])
    assert res.exit_code == 0, res.output
    assert out.read_text(encoding="utf-8") == scenarios.scenario_text("grid", 30, heterogeneous=True)
    bad = CliRunner().invoke(main, ["scenario", "ring", "--agents", "2", "--out", str(tmp_path / "x.yaml")])
    assert bad.exit_code == 2 and "ring needs at least 3 agents" in bad.output


@pytest.mark.parametrize("args,message", [
    (("star", 10), "kind 'star'"),
    (("chain", 0), "integer >= 1"),
    (("ring", 2), "at least 3"),
    (("chain", 10, {"hops": 0}), "hops"),
    (("chain", 10, {"seed": -1}), "seed"),
])
def test_bad_arguments_are_spec_errors(args, message):
    kw = args[2] if len(args) > 2 else {}
    with pytest.raises(SpecError, match=message):
        scenarios.scenario(args[0], args[1], **kw)


def test_tiny_scenarios_load_and_design():
    for kind, n in (("chain", 1), ("chain", 2), ("ring", 3), ("grid", 1), ("grid", 4)):
        problem = scenarios.scenario_problem(kind, n)
        assert design(problem, analyse(problem)).ok


# ----------------------------------------------------------------------------------------------------------
# agents of one structure share kernels
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("heterogeneous", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_task_kernels_do_not_grow_with_n(kind, heterogeneous):
    # three task shapes, per state dimension (2-D, and 3-D in the heterogeneous scenarios; a grid needs ten
    # rows for its first 3-D band)
    sizes = (100, 200) if (kind == "grid" and heterogeneous) else (50, 200)
    small, large = (kernel_counts(kind, n, heterogeneous) for n in sizes)
    assert small["task"] == large["task"] == (6 if heterogeneous else 3)


@pytest.mark.parametrize("heterogeneous", [False, True])
@pytest.mark.parametrize("kind", KINDS)
def test_kernels_do_not_grow_with_n(kind, heterogeneous):
    if not heterogeneous:  # one model: the same kernels for any N (chain 7, ring 7, grid 20)
        small, large = (kernel_counts(kind, n, False) for n in (50, 200))
        assert small == large and small["total"] <= 20
        return
    # mixed models repeat with a period (36 agents on the chain and the ring, 12 rows on the grid); the count
    # is bounded, within the few boundary classes a given N happens to realise
    sizes = (200, 300) if kind == "grid" else (50, 200)
    small, large = (kernel_counts(kind, n, True)["total"] for n in sizes)
    assert large <= small + max(2, 0.1 * small) and large <= 60
