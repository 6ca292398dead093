"""The controller of the remark after the proof of Theorem 1 (square symmetric g_i of known sign, no g^T):
its hypothesis, C vs reference parity, and closed-loop satisfaction (tests guard: laws, simulation guarantees)."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from support.problems import EXAMPLE, X0, case_study

from stlgen.analysis.graphs import analyse
from stlgen.build.compile import build
from stlgen.codegen.generate import generate
from stlgen.design.assembly import design as make_design
from stlgen.design.checks.remark import RemarkHypothesisError, check_controllers, check_remark
from stlgen.laws.kernels import build_laws
from stlgen.problem.agent import make_agent
from stlgen.problem.disturbance import Disturbance
from stlgen.reference.simulate import ReferenceLaws, run_reference
from stlgen.sim.compiled import run_compiled
from stlgen.verify.verdict import verify


def _agent(aid, g, controller="remark"):
    """The case study's drift with the input matrix g(x) (a function of the state symbol)."""
    x = ca.SX.sym("x", 2)
    f = [x[0] + 2 * x[1] + 0.6 * ca.atan(x[0]) + 0.3 * ca.tanh(0.8 * x[1]),
         3 * x[0] + 4 * x[1] + 0.5 * ca.sin(0.7 * x[0] + 0.2 * x[1]) + 0.4 * ca.atan(0.5 * x[1])]
    return make_agent(aid, f, g(x), x, X0[aid], ("p1", "p2"), f"g{aid}", controller)


def _positive(x):   # symmetric, positive definite everywhere (diagonally dominant), state dependent
    return [[1.5 + 0.5 * ca.cos(x[0]), 0.3], [0.3, 1.2 + 0.2 * ca.sin(x[1]) ** 2]]


def _negative(x):   # constant, negative definite
    return [[-1.0, 0.2], [0.2, -0.8]]


def _remark_problem():
    """The case study with symmetric input matrices: agents 1-3 positive definite (state dependent), 4-5
    negative definite (constant), every agent on the remark's controller."""
    base = case_study()
    agents = tuple(_agent(a.id, _positive if a.id in "123" else _negative) for a in base.agents)
    return dataclasses.replace(base, agents=agents, disturbance=Disturbance("uniform_interpolated", 6.0, 3, 0.01))


def test_the_hypothesis_gives_the_sign_and_says_how_it_was_checked():
    p = _remark_problem()
    checks = check_controllers(p)
    assert {a: c.sign for a, c in checks.items()} == {"1": 1, "2": 1, "3": 1, "4": -1, "5": -1}
    assert checks["4"].exact and checks["4"].region is None
    # derived: the same eigenvalue of a 2 x 2 matrix with entries <= 1, computed twice to a few ulp (2.2e-16 each);
    # 1e-12 is generous
    assert abs(checks["4"].min_abs_eigenvalue - min(abs(np.linalg.eigvalsh([[-1, 0.2], [0.2, -0.8]])))) < 1e-12
    # state dependent: numerical over a stated box that contains every initial state
    c1 = checks["1"]
    assert not c1.exact and c1.region is not None
    for x0 in X0.values():
        assert all(lo <= v <= hi for v, (lo, hi) in zip(x0, c1.region, strict=True))
    assert 0 < c1.min_abs_eigenvalue < 1.0 + 1e-9  # generous: a sanity range, with a roundoff allowance
    # definiteness that sympy can prove for every x is exact
    proven = _agent("2", lambda x: [[-(2 + x[0] ** 2), 0.0], [0.0, -(1 + x[1] ** 2)]])
    c2 = check_remark(p, proven)
    assert (c2.sign, c2.exact, c2.region) == (-1, True, None) and c2.min_abs_eigenvalue == 5.0  # 1 + (-2)^2


@pytest.mark.parametrize("g, message", [
    (lambda x: [[ca.cos(0.5 * x[1]), -ca.sin(0.5 * x[1])], [ca.sin(0.5 * x[1]), ca.cos(0.5 * x[1])]],
     "not symmetric"),
    (lambda x: [[1.0, 0.0], [0.0, -1.0]], "not definite of one sign"),
    (lambda x: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], "is 2 x 3"),
    (lambda x: [[x[0], 0.0], [0.0, 1.0]], "not definite of one sign"),
], ids=["rotation", "indefinite", "not square", "sign changes over the region"])
def test_a_failed_hypothesis_names_the_agent_and_the_remark(g, message):
    base = case_study()
    agents = tuple(_agent(a.id, g, "remark" if a.id == "2" else "gradient") for a in base.agents)
    with pytest.raises(RemarkHypothesisError, match=rf"agent 2: controller 'remark' needs the remark after the "
                                                    rf"proof of Theorem 1 .*{message}"):
        problem = dataclasses.replace(base, agents=agents)  # a value: only the controller's name is checked here
        make_design(problem, analyse(problem))  # the design checks the hypothesis, once
    # the gradient controller of eq. (agent's input) is not restricted
    plain = tuple(_agent(a.id, _positive, "gradient") for a in base.agents)
    check_remark(dataclasses.replace(base, agents=plain), plain[0])


def test_the_spec_selects_the_controller_per_model_and_per_agent():
    from stlgen.errors import SpecError
    from stlgen.spec.reader import load_spec_text

    text = EXAMPLE.read_text()
    # the loader reads the choice; the design checks the hypothesis (RemarkHypothesisError is a SpecError)
    def designed(spec_text):
        problem = load_spec_text(spec_text)
        return make_design(problem, analyse(problem))

    with pytest.raises(SpecError, match="agent 1: controller 'remark'.*not symmetric at x = \\[-4.0, 5.0\\]"):
        designed(text.replace("    input: 2\n", "    input: 2\n    controller: remark\n", 1))
    with pytest.raises(SpecError, match="agent 3: controller 'remark'"):
        designed(text.replace("  - id: 3\n    model: paper\n", "  - id: 3\n    model: paper\n"
                                                               "    controller: remark\n", 1))
    with pytest.raises(SpecError, match="controller: 'lqr' is not one of gradient, remark"):
        load_spec_text(text.replace("  - id: 3\n    model: paper\n", "  - id: 3\n    model: paper\n"
                                                                     "    controller: lqr\n", 1))
    p = load_spec_text(text.replace("  - id: 3\n    model: paper\n", "  - id: 3\n    model: paper\n"
                                                                     "    controller: gradient\n", 1))
    assert {a.controller for a in p.agents} == {"gradient"}


@pytest.fixture(scope="module")
def remark_design():
    p = _remark_problem()
    return make_design(p, analyse(p))


def test_remark_input_law_parity_casadi_vs_reference(remark_design):
    """u = -s sum terms in both backends, and not -g^T sum terms."""
    d = remark_design
    laws, ref = build_laws(d), ReferenceLaws(d)
    rng = np.random.default_rng(2)
    for al in laws.agents:
        n_src = len(d.analysis.term_sources[al.agent])
        sign = 1.0 if al.agent in "123" else -1.0
        for _ in range(5):
            x = rng.uniform(-5, 5, 2)
            terms = rng.uniform(-3, 3, 2 * n_src)
            u_c = np.array(al.input.function(x, terms)).ravel()
            # derived: u = -s sum of <= 5 terms |t| <= 3, possibly summed in another order: <= 4 roundings of values <=
            # 15, 4 u 15 = 6.7e-15 < atol
            np.testing.assert_allclose(ref.input(al.agent, x, terms), u_c, rtol=1e-14, atol=1e-14)
            # derived: as the line above
            np.testing.assert_allclose(u_c, -sign * terms.reshape(n_src, 2).sum(axis=0), rtol=1e-14, atol=1e-14)


def test_remark_closed_loop_c_equals_reference_and_satisfies_every_task(remark_design, tmp_path):
    d = remark_design
    built = build(generate(build_laws(d)), cache_dir=tmp_path)
    res_c = run_compiled(d, built)
    assert res_c.ok, res_c.violation
    ver = verify(d, res_c)
    assert ver.satisfied and all(tv.min_robustness > 0 for tv in ver.tasks)
    res_r = run_reference(d, t_end=0.05, progress=False)
    short = run_compiled(d, built, t_end=0.05)
    for a in short.x:
        # generous: C against the reference, a few ulp per evaluation over 500 RK4 steps (docs/numerics.md); a wrong law
        # is off at once by much more
        assert np.max(np.abs(short.x[a] - res_r.x[a])) < 1e-10
        # generous: u amplifies x's deviation by the funnel gains, hence 100 times x's allowance
        assert np.max(np.abs(short.u[a] - res_r.u[a])) < 1e-8


def test_design_reports_the_remark_controllers(tmp_path):
    import json

    from click.testing import CliRunner

    from stlgen.cli import main

    rotation = '      - ["cos(0.5*p2)", "-sin(0.5*p2)"]\n      - ["sin(0.5*p2)", "cos(0.5*p2)"]\n'
    text = EXAMPLE.read_text().replace(rotation, '      - ["2 + p1^2", "0.5"]\n      - ["0.5", "1"]\n'
                                                 '    controller: remark\n')
    assert "controller: remark" in text
    spec = tmp_path / "remark.yaml"
    spec.write_text(text)
    res = CliRunner().invoke(main, ["design", str(spec)])
    # det = 1.75 + p1^2 > 0 and trace > 0 for every x: sympy proves it, so the check is exact
    assert "controller of agent 1: remark (u = -s sum of the terms), s = +1, g definite (exact)" in res.output
    res = CliRunner().invoke(main, ["design", str(spec), "--json"])
    report = json.loads(res.output[res.output.index("{"):])
    assert sorted(report["remark_controllers"]) == ["1", "2", "3", "4", "5"]
    c1 = report["remark_controllers"]["1"]
    assert (c1["sign"], c1["exact"], c1["region"]) == (1, True, None)
    # at x_1(0) = (-4, 5): eigenvalues of [[18, 0.5], [0.5, 1]]
    # derived: the JSON float round-trips exactly; the eigenvalue (about 0.99) is computed twice to a few ulp; 1e-12 is
    # generous
    assert abs(c1["min_abs_eigenvalue"] - min(np.linalg.eigvalsh([[18, 0.5], [0.5, 1]]))) < 1e-12
