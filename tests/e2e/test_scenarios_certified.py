"""Every shipped scenario kind up to 5 hops: `design` either refuses it naming the paper's assumption, or the closed
loop satisfies every task at the step the design recommends (seen to hold at dt and dt/2, stlgen.verify.certify) — here
replayed with another disturbance seed than the one certified."""
from __future__ import annotations

import pytest

from stlgen.errors import AssumptionError
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec import scenarios
from stlgen.verify.certify import certify_step_size
from stlgen.verify.verdict import verify


@pytest.mark.parametrize("kind,hops", [("chain", 3), ("chain", 5), ("ring", 5), ("grid", 4), ("grid", 5)])
def test_scenario_holds_at_the_recommended_dt_or_is_refused(kind, hops, tmp_path):
    problem = scenarios.scenario_problem(kind, 20, hops=hops)
    try:
        comp = compile_problem(problem, cache_dir=tmp_path)
    except AssumptionError as err:
        assert 1 <= err.number <= 9 and str(err).startswith(f"Assumption {err.number}:")
        return
    cert = certify_step_size(comp, cache_dir=tmp_path, budget_s=90.0)
    assert cert.recommended_dt is not None, cert.message()
    seed = problem.disturbance.seed + 17
    res = run_compiled(comp.design, comp.built, dt=cert.recommended_dt, seed=seed)
    assert res.ok, f"design and dt = {cert.recommended_dt:g} certified, run with seed {seed} failed: {res.violation}"
    assert verify(comp.design, res).satisfied
