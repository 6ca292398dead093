"""run_compiled_batch(signals="states"): the C skips the signals it is not given (NULL outputs), the states and
estimates are those of the full batch bit for bit, and the verdicts are the same (what a Monte Carlo batch keeps)."""
from __future__ import annotations

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.errors import SimulationError
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled_batch
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify_runs


def test_a_batch_of_states_alone_keeps_the_states_bits_and_the_verdicts(tmp_path):
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path)
    every = run_compiled_batch(comp.design, comp.built, [3, 4], t_end=1.2, save_every=20)
    states = run_compiled_batch(comp.design, comp.built, [3, 4], t_end=1.2, save_every=20, signals="states")
    for a, b in zip(every, states, strict=True):
        assert (a.status, a.steps_done, a.t.size) == (b.status, b.steps_done, b.t.size) == ("ok", 12000, 601)
        for name in ("x", "xhat", "robustness_true", "conjuncts_true", "delta"):
            mine, theirs = getattr(a, name), getattr(b, name)
            assert mine.keys() == theirs.keys() and mine
            for k in mine:
                np.testing.assert_array_equal(mine[k], theirs[k])
        assert a.u and a.e and a.observer_error
        assert not (b.u or b.w or b.e or b.robustness_estimated or b.tightened_funnel or b.observer_error)
    assert verify_runs(comp.design, every) == verify_runs(comp.design, states)
    with pytest.raises(SimulationError, match="signals must be 'all' or 'states', not 'some'"):
        run_compiled_batch(comp.design, comp.built, [3], signals="some")
