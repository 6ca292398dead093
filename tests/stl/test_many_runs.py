"""evaluate_runs (stlgen.stl.many_runs): G and F tasks of many runs at once give evaluate's results run by run,
value for value, ties included; what it does not cover (F G, psi = true, an uncovered window) it leaves to evaluate."""
from __future__ import annotations

import numpy as np
import pytest

from stlgen import stl
from stlgen.stl.many_runs import evaluate_runs
from stlgen.stl.semantics import conjunct_values, evaluate


def _runs(seed: int, runs: int = 6, samples: int = 301):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, samples)
    states = [{a: rng.uniform(-3, 3, (samples, 2)).round(1) for a in "123"} for _ in range(runs)]  # rounded: ties
    return t, states


@pytest.mark.parametrize("make", [stl.always, stl.eventually])
def test_g_and_f_of_many_runs_are_evaluate_run_by_run(make):
    formula = make(1.0, 2.0, stl.ball("1", [0, 2], 2.5), stl.near("1", "2", 4.0, dimension=2),
                   stl.negate(stl.near("2", "3", 0.5, dimension=2)))
    t, states = _runs(3)
    values = [conjunct_values(formula.body, s) for s in states]
    many = evaluate_runs(formula, t, values)
    assert many is not None and len(many) == len(states)
    for ev, s in zip(many, states, strict=True):
        assert ev == evaluate(formula, t, s)


def test_what_it_does_not_cover_is_left_to_evaluate():
    t, states = _runs(4)
    body = (stl.ball("1", [0, 0], 2.0),)
    fg = stl.eventually_always(0.5, 1.0, 0.0, 0.5, *body)
    assert evaluate_runs(fg, t, [conjunct_values(fg.body, s) for s in states]) is None
    late = stl.always(2.5, 3.5, *body)      # runs past the last sample
    assert evaluate_runs(late, t, [conjunct_values(late.body, s) for s in states]) is None
    true = stl.always(1.0, 2.0, stl.TRUE)
    assert evaluate_runs(true, t, [conjunct_values(true.body, s) for s in states]) is None
    assert evaluate_runs(stl.always(1.0, 2.0, *body), t, []) is None
