"""A single run's straight-line copies and padded lane groups (stlgen.codegen.targets.sim: MAX_COPIES, PAD_LANES):
on problems whose groups have 5 to 15 lanes, the single run is a batch lane bit for bit in strict (batches keep
the table-driven copies and the unpadded calls), and the same run with the table-driven loops gives the same bits."""
from __future__ import annotations

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.codegen.targets import sim as sim_target
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled, run_compiled_batch
from stlgen.spec.reader import load_spec
from stlgen.spec.scenarios import scenario_problem


def _states(r) -> np.ndarray:
    assert r.status == "ok", r.status
    return np.concatenate([r.x[a] for a in sorted(r.x)] + [r.u[a] for a in sorted(r.u)], axis=1)


@pytest.mark.parametrize("which", ["stiff_funnels", "chain13"])
def test_padded_groups_and_straight_copies_keep_the_bits(which, tmp_path, monkeypatch):
    problem = (load_spec(EXAMPLE.parent / "stiff_funnels.yaml") if which == "stiff_funnels"
               else scenario_problem("chain", 13))
    comp = compile_problem(problem, cache_dir=tmp_path / "a")
    sim_c = comp.code.files[f"{comp.code.cname}_sim.c"]
    assert "padded copies of the buffers" in sim_c
    single = _states(run_compiled(comp.design, comp.built, t_end=0.2, save_every=40, seed=3))
    lane = _states(run_compiled_batch(comp.design, comp.built, [9, 3], t_end=0.2, save_every=40)[1])
    np.testing.assert_array_equal(single, lane)
    monkeypatch.setattr(sim_target, "MAX_COPIES", 0)          # table-driven copies, no padded calls
    plain = compile_problem(problem, cache_dir=tmp_path / "b")
    assert "padded copies of the buffers" not in plain.code.files[f"{plain.code.cname}_sim.c"]
    np.testing.assert_array_equal(_states(run_compiled(plain.design, plain.built, t_end=0.2, save_every=40, seed=3)),
                                  single)
