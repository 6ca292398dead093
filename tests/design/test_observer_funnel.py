"""Observer funnels other than the exponential (issue: "any prescribed performance function allowed")."""
from __future__ import annotations

import numpy as np
import pytest
from support.problems import EXAMPLE

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design
from stlgen.errors import AssumptionError
from stlgen.laws.kernels import build_laws
from stlgen.reference.simulate import run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec_text

BASE = EXAMPLE.read_text()
OBS = "observer: {decay: 10, floor: 0.03}"


def spec_with(observer: str):
    assert OBS in BASE
    return load_spec_text(BASE.replace(OBS, observer), filename="funnel.yaml")


def test_a_custom_exponential_equals_the_built_in_one(tmp_path):
    builtin = spec_with("observer: {decay: 10, floor: 0.03, rho0: 2.5}")
    custom = spec_with('observer: {funnel: "(2.5 - 0.03)*exp(-10*t) + 0.03"}')
    d1, d2 = design(builtin, analyse(builtin)), design(custom, analyse(custom))
    t = np.linspace(0, 2.5, 101)
    for r in d1.error_bounds:
        assert d2.error_bounds[r].funnel is not None
        # derived: the same funnel in another evaluation order: a few roundings and one exp (<= 1 ulp), ~1e-15 relative;
        # 1e-12 is generous over that
        assert np.allclose(d1.error_bounds[r].value(t), d2.error_bounds[r].value(t), rtol=1e-12, atol=0)
    r1 = run_compiled(d1, build(generate(build_laws(d1)), cache_dir=tmp_path), t_end=0.5)
    r2 = run_compiled(d2, build(generate(build_laws(d2)), cache_dir=tmp_path), t_end=0.5)
    assert r1.ok and r2.ok
    for a in r1.x:
        # generous: the funnel's values differ by a few ulp (above), carried over 5000 RK4 steps of a contracting closed
        # loop; a different funnel moves x by far more
        assert np.max(np.abs(r1.x[a] - r2.x[a])) < 1e-10


def test_a_rational_funnel_designs_simulates_and_matches_the_reference(tmp_path):
    p = spec_with('observer: {funnel: "0.03 + 2.47/(1 + 5*t)^2"}')
    d = design(p, analyse(p))
    assert all(c.holds is not False for c in d.assumptions)
    assert any("prescribed performance function" in c.title for c in d.assumptions)
    res = run_compiled(d, build(generate(build_laws(d)), cache_dir=tmp_path), t_end=0.05)
    ref = run_reference(d, t_end=0.05, progress=False)
    assert res.ok and ref.ok and res.max_error_ratio() < 1
    for a in res.x:
        # generous: C against the reference: a few ulp per evaluation (docs/numerics.md) over 500 RK4 steps; the full
        # case study's 25,000 steps stay within 1e-13 (test_parity_full), a wrong law is off at once by much more
        assert np.max(np.abs(res.x[a] - ref.x[a])) < 1e-9
    for k in res.xhat:
        assert np.max(np.abs(res.xhat[k] - ref.xhat[k])) < 1e-9  # generous: as for x above


def test_a_funnel_that_is_not_a_prescribed_performance_function_is_rejected():
    p = spec_with('observer: {funnel: "2.5 - t"}')  # negative after t = 2.5
    with pytest.raises(AssumptionError) as err:
        design(p, analyse(p))
    assert err.value.number == 5 and "prescribed performance function" in str(err.value)
