"""Guards the YAML spec loader: the paper's example loads with the right structure, every malformed input is a
SpecError naming the item and the right line, and (hypothesis) nothing but SpecError ever escapes."""
from __future__ import annotations

import math
import pathlib
import textwrap

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlgen import stl
from stlgen.errors import SpecError
from stlgen.problem.problem import Problem
from stlgen.spec.reader import load_spec, load_spec_text

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "zaccherini2025.yaml"
EXAMPLE_TEXT = EXAMPLE.read_text(encoding="utf-8")

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------------------------------------
# the paper's example
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def example() -> Problem:
    return load_spec(EXAMPLE)


def test_example_structure(example):
    assert example.name == "zaccherini2025"
    assert example.agent_ids == ("1", "2", "3", "4", "5")
    assert example.communication == (("1", "2"), ("1", "3"), ("2", "3"), ("3", "4"), ("4", "5"))
    assert [t.agent for t in example.tasks] == ["1", "2", "3", "4", "5"]
    assert len(example.task_of("2").formula.body.literals) == 3
    assert example.source == str(EXAMPLE)


def test_example_tasks_are_the_papers(example):
    phi = {t.agent: t.formula for t in example.tasks}
    assert all(isinstance(f, stl.Always) and (f.a, f.b) == (1.0, 2.0) for f in phi.values())
    forms = {a: [stl.form_of(lit) for lit in f.body.literals] for a, f in phi.items()}
    assert forms["1"] == [
        stl.Ball("1", (0.0, 2.0), 7.0, False),
        stl.Relative("1", "2", (0.0, 0.0), 26.75, True),
        stl.Relative("1", "3", (0.0, 0.0), 70.05, True),
    ]
    assert forms["2"] == [
        stl.Relative("2", "3", (0.0, 0.0), 26.75, True),
        stl.Relative("2", "4", (0.0, 0.0), 70.05, True),
        stl.Relative("2", "5", (0.0, 0.0), 70.05, True),
    ]
    assert forms["3"] == [stl.Ball("3", (-1.175, -1.618), 7.0, True)]
    assert forms["4"] == [stl.Relative("4", "5", (0.0, 0.0), 26.75, True)]
    assert forms["5"] == [stl.Ball("5", (1.9, 0.618), 7.0, True)]


def test_example_dynamics_are_the_papers(example):
    x = np.array([0.7, -1.3])
    f = np.array(
        [
            x[0] + 2 * x[1] + 0.6 * np.arctan(x[0]) + 0.3 * np.tanh(0.8 * x[1]),
            3 * x[0] + 4 * x[1] + 0.5 * np.sin(0.7 * x[0] + 0.2 * x[1]) + 0.4 * np.arctan(0.5 * x[1]),
        ]
    )
    c, s = np.cos(0.5 * x[1]), np.sin(0.5 * x[1])
    for agent in example.agents:
        assert agent.model == "paper" and agent.n == 2 and agent.m == 2
        assert agent.state_names == ("p1", "p2")
        # derived: CasADi (glibc) against numpy, two libm calls (<= 1 ulp each) and ~8 roundings of terms <= 5.2 on
        # results >= 1.7 in size: <= ~30 u = 3.3e-15 relative < 1e-14
        np.testing.assert_allclose(np.array(agent.drift(x)).ravel(), f, rtol=1e-14)
        # derived: one cos or sin per entry, <= 1 ulp each side: 4.4e-16
        np.testing.assert_allclose(np.array(agent.input_matrix(x)), [[c, -s], [s, c]], rtol=1e-14)


def test_example_settings(example):
    assert [a.initial_state for a in example.agents] == [(-4, 5), (-6, -2), (0, -5), (6, -3), (5, 4)]
    d = example.disturbance
    assert (d.kind, d.bound, d.seed, d.hold) == ("uniform", 6.0, 1, None)
    s = example.simulation
    assert (s.t_end, s.dt, s.save_every, s.method) == (2.5, 1e-4, 10, "rk4")
    assert example.design.smoothness == 2.0
    assert (example.design.observer.decay, example.design.observer.floor) == (10.0, 0.03)
    assert example.default_estimate == "own"
    assert len(example.initial_estimates) == 10                     # every estimator of the case study
    assert example.initial_estimates[("2", "4")] == (5.51, -2.93)   # 0.5 from x_4(0) = (6, -3)


# ----------------------------------------------------------------------------------------------------------
# a small spec to break, line by line
# ----------------------------------------------------------------------------------------------------------
BASE = textwrap.dedent(
    """\
    name: small
    models:
      unicycle:
        state: [px, py]
        input: 2
        f: ["0.1*px", "-py"]
        g: [[1, 0], [0, "cos(px)"]]
    agents:
      - id: 1
        model: unicycle
        initial_state: [0, 1]
        task: "G[0,2] norm(x[1] - [1, 1]) <= 2 & norm(x[1] - x[2])^2 <= 9"
      - id: 2
        model: unicycle
        initial_state: [1, 0]
        task: "F[0,2] norm(x[2] - x[3]) <= 3"
      - id: 3
        model: unicycle
        initial_state: [2, 2]
    communication: [[1, 2], [2, 3]]
    initial_estimates:
      default: zero
      explicit:
        - {estimator: 1, estimated: 3, value: [0.5, 0.5]}
    disturbance: {kind: uniform, bound: 0.5, seed: 7}
    simulation: {t_end: 2, dt: 1e-3, save_every: 5, method: rk4}
    design:
      smoothness: 3
      observer: {decay: 8, floor: 0.05}
      observers: {3: {decay: 12}}
      tasks:
        1: {rho_max: 1.5, conjuncts: [{gamma0: 10, gamma_inf: 0.5, decay: 2}, {}]}
    """
)


def line_of(text: str, needle: str) -> int:
    hits = [k + 1 for k, line in enumerate(text.splitlines()) if needle in line]
    assert len(hits) == 1, f"{needle!r} found on lines {hits}"
    return hits[0]


def replace(old: str, new: str, text: str = BASE) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def test_base_loads_with_every_section():
    p = load_spec_text(BASE)
    assert p.agent_ids == ("1", "2", "3")
    assert p.task_of("3") is None
    assert p.initial_estimates == {("1", "3"): (0.5, 0.5)}
    assert p.initial_estimate("2", "1") == (0.0, 0.0)  # default: zero
    assert p.simulation.dt == 1e-3  # "1e-3" is a string to YAML 1.1; accepted as a number
    assert p.design.observer_for("3").decay == 12.0 and p.design.observer_for("3").floor == 0.05  # merged
    assert p.design.observer_for("2").decay == 8.0
    td = p.design.tasks["1"]
    assert td.rho_max == 1.5 and td.t_star is None
    assert td.conjuncts[0].gamma0 == 10.0 and td.conjuncts[1].gamma0 is None
    g = np.array(p.agent("1").input_matrix([0.3, 0.0]))
    np.testing.assert_allclose(g, [[1, 0], [0, math.cos(0.3)]])


BAD_INPUTS = [
    # (description, old, new, line marker, words the message must contain)
    ("unknown top-level key", "name: small", "name: small\nnmae: typo", "nmae:", ["nmae"]),
    ("unknown agent key", "    model: unicycle\n    initial_state: [0, 1]",
     "    model: unicycle\n    intial_state: [0, 1]",
     "intial_state", ["intial_state", "initial_state"]),
    ("unknown model key", "    input: 2", "    inputs: 2", "inputs:", ["inputs"]),
    ("unknown simulation key", "save_every: 5,", "save_evry: 5,", "save_evry", ["save_evry"]),
    ("unknown observer key", "{decay: 8, floor: 0.05}", "{decay: 8, flor: 0.05}", "flor", ["flor"]),
    ("unknown conjunct key", "gamma_inf: 0.5", "gamma_infinity: 0.5", "gamma_infinity", ["gamma_infinity"]),
    ("unknown disturbance key", "seed: 7}", "seed: 7, sed: 3}", "sed: 3", ["sed"]),
    ("key not for this kind", "seed: 7}", "seed: 7, frequency: 3}", "frequency", ["frequency", "uniform"]),
    ("initial_state length", "initial_state: [1, 0]", "initial_state: [1, 0, 3]", "[1, 0, 3]",
     ["agent 2", "3 components"]),
    ("f length", 'f: ["0.1*px", "-py"]', 'f: ["0.1*px"]', 'f: ["0.1*px"]', ["unicycle", "f has 1"]),
    ("g rows", 'g: [[1, 0], [0, "cos(px)"]]', "g: [[1, 0]]", "g: [[1, 0]]", ["unicycle", "g has 1 rows"]),
    ("g row length", 'g: [[1, 0], [0, "cos(px)"]]', 'g: [[1, 0], [0]]', "g: [[1, 0], [0]]", ["g[1]", "input has 2"]),
    ("initial estimate length", "value: [0.5, 0.5]", "value: [0.5]",
     "value: [0.5]", ["agent 3", "agent 1", "1 components"]),
    ("edge to missing agent", "[[1, 2], [2, 3]]", "[[1, 2], [2, 9]]", "[2, 9]", ["(2, 9)", "'9'"]),
    ("self-edge", "[[1, 2], [2, 3]]", "[[1, 2], [2, 2]]", "communication:", ["(2, 2)", "self-edge"]),
    ("duplicate edge", "[[1, 2], [2, 3]]", "[[1, 2],\n  [2, 3],\n  [3, 2]]", "[3, 2]", ["(3, 2)", "twice"]),
    ("duplicate agent id", "  - id: 3", "  - id: 2", None, ["duplicate agent id '2'"]),
    ("unknown agent in formula", "norm(x[2] - x[3]) <= 3", "norm(x[2] - x[8]) <= 3",
     "x[8]", ["'8'", "norm(x[2] - x[8]) <= 3"]),
    ("a > b", 'task: "F[0,2]', 'task: "F[3,2]', "F[3,2]", ["agent 2", "a > b"]),
    ("negation of a conjunction", 'task: "F[0,2] norm(x[2] - x[3]) <= 3"',
     'task: "F[0,2] !(norm(x[2] - x[3]) <= 3 & x[2][0] <= 1)"', "!(norm", ["agent 2", "negation", "fragment"]),
    ("unparsable expression", '"-py"', '"-py +* 2"', "-py +* 2", ["unicycle", "f[1]", "cannot parse"]),
    ("unknown name in expression", '"-py"', '"-pz"', '"-pz"', ["f[1]", "'pz'", "px, py"]),
    ("unknown model", "  - id: 2\n    model: unicycle", "  - id: 2\n    model: bicycle",
     "bicycle", ["bicycle", "unicycle"]),
    ("missing required key", "name: small\n", "", None, ["name"]),
    ("not a number", "bound: 0.5", "bound: lots", "lots", ["bound", "number"]),
    ("bool is not a number", "t_end: 2,", "t_end: yes,", "t_end: yes", ["t_end"]),
    ("negative dt", "dt: 1e-3", "dt: -1e-3", "dt: -1e-3", ["dt"]),
    ("dt > t_end", "dt: 1e-3", "dt: 3", "dt: 3", ["dt"]),
    ("bad integrator", "method: rk4", "method: rk5", "rk5", ["rk5", "rk4"]),
    ("bad kind", "kind: uniform", "kind: gaussian", "gaussian", ["gaussian"]),
    ("bad default estimate", "default: zero", "default: random", "random", ["random", "own"]),
    ("conjunct count", "conjuncts: [{gamma0: 10, gamma_inf: 0.5, decay: 2}, {}]",
     "conjuncts: [{gamma0: 10, gamma_inf: 0.5, decay: 2}]", "conjuncts", ["agent 1", "2 conjuncts"]),
    ("design for agent without task", "    1: {rho_max", "    3: {rho_max", "3: {rho_max", ["agent 3", "no task"]),
    ("observer for unknown agent", "observers: {3:", "observers: {6:", "observers: {6:", ["'6'"]),
    ("bad observer gain", "floor: 0.05}", "floor: 0.05, gain: fancy}", "fancy", ["gain", "fancy"]),
    ("bad smoothness", "smoothness: 3", "smoothness: 0", "smoothness: 0", ["smoothness"]),
    ("estimate of self", "{estimator: 1, estimated: 3", "{estimator: 3, estimated: 3",
     "estimator: 3", ["agent 3", "own state"]),
    ("task without own state", "norm(x[2] - x[3]) <= 3", "norm(x[3] - [0, 0]) <= 3", "norm(x[3] - [0, 0])",
     ["agent 2", "x[2]", "Assumption 7"]),
    ("duplicate key", "  smoothness: 3", "  smoothness: 3\n  smoothness: 4", "smoothness: 4", ["smoothness", "twice"]),
    ("wrong type", "communication: [[1, 2], [2, 3]]", "communication: {1: 2}",
     "communication:", ["communication", "list"]),
    ("edge not a pair", "[[1, 2], [2, 3]]", "[[1, 2], [2, 3, 1]]", "[2, 3, 1]", ["pair"]),
    ("state name reserved", "state: [px, py]", "state: [px, sin]", "state: [px, sin]", ["sin", "reserved"]),
    ("YAML syntax error", "  - id: 3\n", "  - id: 3\n  - : : [\n", None, ["invalid YAML"]),
    ("lipschitz not positive", "    initial_state: [2, 2]", "    initial_state: [2, 2]\n    lipschitz: -1",
     "lipschitz", ["lipschitz", "> 0"]),
]


@pytest.mark.parametrize("desc, old, new, marker, words", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_input_is_located(desc, old, new, marker, words):
    text = replace(old, new)
    with pytest.raises(SpecError) as err:
        load_spec_text(text, filename="bad.yaml")
    e = err.value
    for w in words:
        assert w in str(e), f"{desc}: {w!r} not in {str(e)!r}"
    assert e.file == "bad.yaml"
    assert e.line is not None
    if marker is not None:
        assert e.line == line_of(text, marker), f"{desc}: {e}"


def test_duplicate_agent_id_line():
    text = replace("  - id: 3", "  - id: 2")
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert err.value.line == 17  # the second `- id: 2`
    assert "first on line 13" in str(err.value)


def test_missing_name_points_at_the_document():
    with pytest.raises(SpecError) as err:
        load_spec_text(replace("name: small\n", ""))
    assert err.value.line == 1 and "missing key 'name'" in str(err.value)


def test_yaml_syntax_error_line():
    text = BASE.replace("  - id: 3\n", "  - id: 3\n    task: [unclosed\n")
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert "invalid YAML" in str(err.value)
    assert err.value.line is not None and err.value.line >= line_of(text, "[unclosed")


def test_message_carries_file_and_line():
    with pytest.raises(SpecError) as err:
        load_spec_text(replace("method: rk4", "method: rk5"), filename="my.yaml")
    assert str(err.value).startswith(f"my.yaml:{line_of(BASE, 'method: rk4')}: ")


def test_load_spec_missing_file(tmp_path):
    with pytest.raises(SpecError) as err:
        load_spec(tmp_path / "nope.yaml")
    assert err.value.file == str(tmp_path / "nope.yaml")


def test_load_spec_not_utf8(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(SpecError, match="UTF-8"):
        load_spec(path)


@pytest.mark.parametrize("text", ["", "   \n# only a comment\n", "- a\n- b\n", "just a string",
                                  "name: x\n---\nname: y\n"])
def test_not_a_spec(text):
    with pytest.raises(SpecError):
        load_spec_text(text)


# ----------------------------------------------------------------------------------------------------------
# other valid specs
# ----------------------------------------------------------------------------------------------------------
HETERO = textwrap.dedent(
    """\
    name: hetero
    models:
      planar: {state: [x, y], input: 2, f: ["-x", "-y"], g: [[1, 0], [0, 1]]}
    agents:
      - id: ground
        model: planar
        initial_state: [0, 0]
        task: "G[0,1] norm(x[ground] - [1, 0]) <= 1"
      - id: 7
        state: [x, y, z]
        input: 1
        f: ["y", "z", "-x - 0.5*z^3"]
        g: [[0], [0], [1]]
        initial_state: [1, 2, 3]
        lipschitz: 2.5
        task: "F[0,3] G[0,1] (x[7].z <= 1 & x[7][0]*x[7][1] <= 4 & !(norm(x[7] - [0, 0, 0])^2 <= 0.01))"
      - id: drone
        state: [a, b, c]
        input: 3
        f: [0, 0, 0]
        g: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        initial_state: [0, 0, 1]
        task: "G[0,2] norm(x[drone] - x[7] - [0, 0, 1])^2 <= 4"
    communication: [[ground, 7], [7, drone]]
    disturbance:
      kind: expression
      expressions:
        ground: ["0.1*sin(t)", 0]
        7: ["0", "0", "0.2*cos(2*t)"]
    """
)


def test_heterogeneous_spec_loads():
    p = load_spec_text(HETERO)
    assert [(a.id, a.n, a.m, a.model) for a in p.agents] == [("ground", 2, 2, "planar"), ("7", 3, 1, ""),
                                                             ("drone", 3, 3, "")]
    f7 = p.task_of("7").formula
    assert isinstance(f7, stl.EventuallyAlways)
    lits = f7.body.literals
    assert stl.form_of(lits[0]) == stl.Linear((("7", (0.0, 0.0, 1.0)),), 1.0)
    assert isinstance(stl.form_of(lits[1]), stl.General) and stl.form_of(lits[1]).lipschitz == 2.5
    assert isinstance(lits[2], stl.Negation) and stl.form_of(lits[2]) == stl.Ball("7", (0.0, 0.0, 0.0), 0.01, True)
    assert stl.form_of(p.task_of("drone").formula.body.literals[0]) == stl.Relative(
        "drone", "7", (0.0, 0.0, 1.0), 4.0, True
    )
    np.testing.assert_allclose(np.array(p.agent("7").drift([1.0, 2.0, 2.0])).ravel(), [2.0, 2.0, -1 - 0.5 * 8])
    w = p.disturbance.expressions
    assert set(w) == {"ground", "7"}
    np.testing.assert_allclose(np.array(w["7"](0.3)).ravel(), [0, 0, 0.2 * math.cos(0.6)])
    assert p.initial_estimate("ground", "7") == (0.0, 0.0, 0.0)  # "own" impossible across dimensions


def test_heterogeneous_dimension_mismatch_in_task():
    text = HETERO.replace("norm(x[drone] - x[7] - [0, 0, 1])", "norm(x[drone] - x[ground])")
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert err.value.line == line_of(text, "x[ground])^2")
    assert "norm(x[drone] - x[ground])^2 <= 4" in str(err.value)


def test_disturbance_expression_wrong_length():
    text = HETERO.replace('ground: ["0.1*sin(t)", 0]', 'ground: ["0.1*sin(t)"]')
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert "agent ground" in str(err.value) and err.value.line == line_of(text, "0.1*sin(t)")


def test_disturbance_expression_uses_state():
    text = HETERO.replace('"0.2*cos(2*t)"', '"0.2*cos(2*z)"')
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert "'z'" in str(err.value) and err.value.line == line_of(text, "cos(2*z)")


def test_inline_and_model_conflict():
    text = HETERO.replace("    model: planar\n", "    model: planar\n    input: 2\n")
    with pytest.raises(SpecError) as err:
        load_spec_text(text)
    assert "either model" in str(err.value) and err.value.line == line_of(text, "    input: 2")


# ----------------------------------------------------------------------------------------------------------
# hypothesis: nothing but SpecError escapes; well-formed specs round-trip
# ----------------------------------------------------------------------------------------------------------
def _load_or_spec_error(text: str) -> None:
    try:
        p = load_spec_text(text)
    except SpecError as err:
        assert err.file == "<string>"
        assert str(err)
    else:
        assert isinstance(p, Problem)


@FAST
@given(st.text(max_size=300))
def test_random_text_gives_spec_error_or_problem(text):
    _load_or_spec_error(text)


YAML_TOKENS = list("abn xyz01.-:[]{},#&*!|>'\"%@`\n\t?~=<") + [
    "name: s\n", "agents:\n", "  - id: 1\n", "    model: m\n", "    initial_state: [0, 1]\n", "models:\n",
    "  m: {state: [p, q], input: 2, f: [p, q], g: [[1, 0], [0, 1]]}\n", "    task: G[0,1] norm(x[1]) <= 1\n",
    "communication: [[1, 2]]\n", "simulation: {dt: 1e-3}\n", "design: {tasks: {1: {}}}\n", "&a ", "*a", "!!int ",
    "!!float ", "!!timestamp ", "!!binary ", "!!set ", "<<: ", ".inf", ".nan", "~", "null", "yes",
]
YAMLISH = st.lists(st.sampled_from(YAML_TOKENS), max_size=60).map("".join)


@FAST
@given(YAMLISH)
def test_random_yamlish_text_gives_spec_error_or_problem(text):
    _load_or_spec_error(text)


EXAMPLE_LINES = EXAMPLE_TEXT.splitlines(keepends=True)
MUTATION_CHARS = list("0123456789-.:,[]{}#&*!|>'\" \n\tabcxyzGF()^<=~_")


@st.composite
def mutated_example(draw):
    lines = list(EXAMPLE_LINES)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["delete", "duplicate", "char"]))
        if op == "delete" and len(lines) > 1:
            del lines[draw(st.integers(0, len(lines) - 1))]
        elif op == "duplicate":
            k = draw(st.integers(0, len(lines) - 1))
            lines.insert(k, lines[k])
        else:
            text = "".join(lines)
            pos = draw(st.integers(0, max(0, len(text) - 1)))
            text = text[:pos] + draw(st.sampled_from(MUTATION_CHARS)) + text[pos + 1 :]
            lines = text.splitlines(keepends=True) or [""]
    return "".join(lines)


@FAST
@given(mutated_example())
def test_mutated_example_gives_spec_error_or_problem(text):
    _load_or_spec_error(text)


IDENT_IDS = ["a", "b", "leader", "follower", "uav_1", "r2d2", "x", "node"]


@st.composite
def well_formed_spec(draw):
    count = draw(st.integers(1, 6))
    ids = draw(
        st.lists(st.one_of(st.integers(0, 99), st.sampled_from(IDENT_IDS)), min_size=count, max_size=count,
                 unique_by=str)
    )
    ids = [str(i) if isinstance(i, str) else i for i in ids]
    finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
    bound = st.floats(0.01, 100, allow_nan=False, allow_infinity=False)
    dims = {str(i): draw(st.integers(1, 3)) for i in ids}
    agents_yaml, expected_forms = [], {}
    for aid in ids:
        a = str(aid)
        n = dims[a]
        entry = {
            "id": aid,
            "state": [f"s{k}" for k in range(n)],
            "input": n,
            "f": [f"-{0.5 + k}*s{k}" for k in range(n)],
            "g": [[1 if r == c else 0 for c in range(n)] for r in range(n)],
            "initial_state": draw(st.lists(finite, min_size=n, max_size=n)),
        }
        if draw(st.booleans()):
            partners = [str(j) for j in ids if str(j) != a and dims[str(j)] == n]
            texts, forms = [], []
            for _ in range(draw(st.integers(1, 3))):
                squared = draw(st.booleans())
                power = "^2" if squared else ""
                c = draw(bound)
                vec = draw(st.lists(finite, min_size=n, max_size=n))
                vtext = "[" + ", ".join(repr(v) for v in vec) + "]"
                if partners and draw(st.booleans()):
                    other = draw(st.sampled_from(partners))
                    norm = f"norm(x[{a}] - x[{other}] - {vtext}){power}"
                    forms.append(stl.Relative(a, other, tuple(vec), c, squared))
                else:
                    norm = f"norm(x[{a}] - {vtext}){power}"
                    forms.append(stl.Ball(a, tuple(vec), c, squared))
                texts.append(f"{norm} <= {c!r}" if draw(st.booleans()) else f"{c!r} >= {norm}")
            lo = draw(st.floats(0, 5, allow_nan=False))
            hi = lo + draw(st.floats(0, 5, allow_nan=False))
            op = draw(st.sampled_from(["G", "F", "always", "eventually"]))
            entry["task"] = f"{op}[{lo!r}, {hi!r}] (" + " & ".join(texts) + ")"
            expected_forms[a] = (op in ("G", "always"), lo, hi, forms)
        agents_yaml.append(entry)
    edges = []
    for k in range(1, count):
        edges.append([ids[draw(st.integers(0, k - 1))], ids[k]])
    seen = {frozenset(map(str, e)) for e in edges}
    for _ in range(draw(st.integers(0, 4))):
        u, v = draw(st.sampled_from(ids)), draw(st.sampled_from(ids))
        if str(u) != str(v) and frozenset((str(u), str(v))) not in seen:
            seen.add(frozenset((str(u), str(v))))
            edges.append([u, v])
    doc = {
        "name": draw(st.sampled_from(["random", "spec-1", "a_b"])),
        "agents": agents_yaml,
        "communication": edges,
        "disturbance": {"kind": "uniform", "bound": draw(bound), "seed": draw(st.integers(0, 2**32))},
        "simulation": {"t_end": 1.0, "dt": draw(st.sampled_from([1e-3, 1e-4, 2.5e-4])), "save_every": 3},
    }
    return yaml.safe_dump(doc, sort_keys=False), doc, expected_forms


@FAST
@given(well_formed_spec())
def test_well_formed_specs_round_trip(case):
    text, doc, expected = case
    p = load_spec_text(text)
    assert p.agent_ids == tuple(str(a["id"]) for a in doc["agents"])
    for a, entry in zip(p.agents, doc["agents"], strict=True):
        assert a.initial_state == tuple(float(v) for v in entry["initial_state"])
        assert a.n == len(entry["state"])
    assert p.communication == tuple((str(u), str(v)) for u, v in doc["communication"])
    assert p.disturbance.bound == doc["disturbance"]["bound"] and p.disturbance.seed == doc["disturbance"]["seed"]
    assert p.simulation.dt == doc["simulation"]["dt"]
    assert {t.agent for t in p.tasks} == set(expected)
    for aid, (is_always, lo, hi, forms) in expected.items():
        f = p.task_of(aid).formula
        assert isinstance(f, stl.Always if is_always else stl.Eventually)
        assert (f.a, f.b) == (lo, hi)
        assert [lit.form for lit in f.body.literals] == forms


def _inline_agent(k: int, n: int) -> str:
    state = ", ".join(f"s{j}" for j in range(n))
    f = ", ".join(f'"-{0.5 + j}*s{j}"' for j in range(n))
    g = ", ".join("[" + ", ".join("1" if r == c else "0" for c in range(n)) + "]" for r in range(n))
    return (f"  - {{id: a{k}, state: [{state}], input: {n}, f: [{f}], g: [{g}], "
            f"initial_state: [{', '.join('1.0' for _ in range(n))}]}}\n")


def test_inline_models_of_other_dimensions_each_get_their_own_overflow_check():
    """Found by a longer run of test_well_formed_specs_round_trip (it failed once in a session, then passed): the
    reader cached each model's overflow check under id(model), an inline model died with its agent, and the next
    agent's model (another dimension) could get the same id: "Input 0 (i0) has mismatching shape". Forty inline
    agents of dimensions 1, 2, 3, read twenty times, hit the reuse every time before the fix."""
    text = "name: reuse\nagents:\n" + "".join(_inline_agent(k, 1 + k % 3) for k in range(40)) + "communication: []\n"
    for _ in range(20):
        p = load_spec_text(text)
    assert [a.n for a in p.agents] == [1 + k % 3 for k in range(40)]
