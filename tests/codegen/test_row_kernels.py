"""The batches' row kernels (stlgen.codegen.row_kernels): a batch of ROWS_RUNS runs or more reads and writes the
rows where the values live instead of copying them; in strict its runs are the single runs bit for bit, and the
same batch through the copies (ROWS_RUNS raised) gives the same bits; a group whose output would overwrite one of
its own inputs keeps the copies."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.codegen import row_kernels
from stlgen.codegen.targets import sim as sim_target
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.spec.reader import load_spec
from stlgen.spec.scenarios import scenario_problem

#: one more run than a vector of 8 doubles: the lane loop's remainder runs too
SEEDS = tuple(range(11, 11 + row_kernels.ROWS_RUNS + 1))


def _problem(which: str):
    if which == "case_study_all":
        q = load_spec(EXAMPLE)
        return dataclasses.replace(q, design=dataclasses.replace(q.design, observer_scope="all"))
    return scenario_problem("chain", 13)


def _states(r) -> np.ndarray:
    assert r.status == "ok", r.status
    parts = [r.x[a] for a in sorted(r.x)] + [r.xhat[k] for k in sorted(r.xhat)] + [r.u[a] for a in sorted(r.u)]
    return np.concatenate(parts + [r.e[a][:, None] for a in sorted(r.e)], axis=1)


@pytest.mark.parametrize("which", ["case_study_all", "chain13"])
def test_row_kernels_give_the_single_runs_and_the_copies_bits(which, tmp_path, monkeypatch):
    problem = _problem(which)
    comp = compile_problem(problem, cache_dir=tmp_path / "rows")
    assert "_rows(runs, " in comp.code.files[f"{comp.code.cname}_sim.c"]
    rows = run_compiled_batch(comp.design, comp.built, list(SEEDS), t_end=0.05, save_every=25)
    for k in (0, len(SEEDS) - 1):    # the first lane and the remainder's
        single = run_compiled(comp.design, comp.built, t_end=0.05, save_every=25, seed=SEEDS[k])
        np.testing.assert_array_equal(_states(rows[k]), _states(single))
    monkeypatch.setattr(sim_target, "ROWS_RUNS", 10**6)       # the same batch through the gathers and scatters
    copies = compile_problem(problem, cache_dir=tmp_path / "copies")
    assert copies.code.content_hash != comp.code.content_hash
    for a, b in zip(run_compiled_batch(copies.design, copies.built, list(SEEDS), t_end=0.05, save_every=25), rows,
                    strict=True):
        np.testing.assert_array_equal(_states(a), _states(b))


def test_a_group_writing_one_of_its_inputs_keeps_the_copies():
    comp = compile_problem(load_spec(EXAMPLE))
    plan = sim_target._routing_tables(comp.laws, comp.code.layout, comp.code.cname).plan
    task = next(g for g in plan.groups if g.kind == "task" and g.scatters.get("terms"))
    args, results = sim_target._LANE_ARGS["task"], sim_target._LANE_RESULTS["task"]
    assert row_kernels.row_tables(task, args, results, sim_target._OUT_BUFFER) is not None
    m = len(task.slots)
    own = [task.rows["x_own"] + k for k in range(task.comps["x_own"] * m)]
    own[0] = task.scatters["terms"][0]    # slot 0 reads a row the group's terms are sent to
    clash = dataclasses.replace(task, gathers={**task.gathers, "x_own": tuple(own)})
    assert row_kernels.row_tables(clash, args, results, sim_target._OUT_BUFFER) is None
    twice = list(task.scatters["terms"])
    twice[1] = twice[0]                   # two terms sent to one row
    double = dataclasses.replace(task, scatters={**task.scatters, "terms": tuple(twice)})
    assert row_kernels.row_tables(double, args, results, sim_target._OUT_BUFFER) is None
