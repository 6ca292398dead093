"""Figures: Fig. 2 of the paper for the case study, the funnel and design plots.

Beyond "the file exists", these tests check the numbers the plots are drawn from (the ``*_series`` helpers of
:mod:`stlgen.figures.paper`): the focus agent, the estimation errors below delta, the estimated robustness against the
funnel and the controller's own value, the true robustness positive in the task window.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from stlgen import cli, figures
from stlgen.figures import canvas, paper, series
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.stl import semantics
from stlgen.verify.verdict import verify

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "zaccherini2025.yaml"
PAPER_STEMS = ("fig_a_trajectories", "fig_b_estimation_errors", "fig_c_estimated_robustness",
               "fig_d_true_robustness", "fig2")


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    return compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def case(compiled):
    """The case study up to t = 2.1 (the task window is [1, 2]): compiled once, run once."""
    comp = compiled
    result = run_compiled(comp.design, comp.built, t_end=2.1)
    return comp.design, result, verify(comp.design, result)


@pytest.fixture(scope="module")
def drawn(case, tmp_path_factory):
    design, result, ver = case
    out = tmp_path_factory.mktemp("figures")
    paths = figures.paper_figures(design, result, ver, out)
    paths += figures.closed_loop_figures(design, result, out)
    paths += figures.funnel_figures(design, result, out)
    paths += figures.design_figures(design, out)
    return out, paths


def test_case_study_run_completes_and_is_satisfied(case):
    design, result, ver = case
    assert result.ok, result.violation
    assert ver.satisfied


def test_focus_is_the_agent_with_most_estimates(case):
    design, _, _ = case
    assert figures.focus_agent(design) == "2"


def test_focus_falls_back_to_the_first_tasked_agent():
    tasks = [SimpleNamespace(agent="b"), SimpleNamespace(agent="a")]
    fake = SimpleNamespace(problem=SimpleNamespace(name="p", tasks=tasks),
                           analysis=SimpleNamespace(estimated_in_task={"a": (), "b": ()}))
    assert figures.focus_agent(fake) == "b"
    fake.analysis.estimated_in_task["a"] = ("c",)
    assert figures.focus_agent(fake) == "a"


def test_every_file_is_written_and_non_trivial(drawn, case):
    out, paths = drawn
    design, _, _ = case
    stems = list(PAPER_STEMS) + ["funnel_errors", "observer_ratios"]
    stems += [f"funnel_{a}" for a in design.tasks] + [f"design_{a}" for a in design.tasks]
    expected = [out / f"{s}.{ext}" for s in stems for ext in ("png", "pdf")]  # raster and vector
    assert sorted(paths) == sorted(expected)
    for p in expected:
        data = p.read_bytes()
        if p.suffix == ".png":
            assert data[:8] == b"\x89PNG\r\n\x1a\n", p
            assert len(data) > 10_000, p
        else:
            assert data[:5] == b"%PDF-", p
            assert len(data) > 5_000, p
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left behind


def test_a_trajectories_targets_and_estimates(case):
    design, result, _ = case
    s = figures.trajectory_series(design, result)
    assert s.focus == "2"
    assert sorted(s.paths) == ["1", "2", "3", "4", "5"]
    assert all(p.shape == (result.t.size, 2) for p in s.paths.values())
    targets = {a: (c, r) for a, c, r, neg in s.targets if not neg}
    assert targets["1"] == ((0.0, 2.0), 7.0)                       # norm(x1 - [0, 2]) <= 7
    assert np.allclose(targets["3"][0], (-1.175, -1.618)) and np.isclose(targets["3"][1], np.sqrt(7.0))
    assert np.allclose(targets["5"][0], (1.9, 0.618)) and np.isclose(targets["5"][1], np.sqrt(7.0))
    assert sorted(s.estimates) == ["4", "5"]
    span = max(s.limits[0][1] - s.limits[0][0], s.limits[1][1] - s.limits[1][0])
    for r, discs in s.discs.items():
        assert len(discs) >= 3
        k = [int(np.argmin(np.abs(result.t - d.t))) for d in discs]
        assert np.allclose([d.radius for d in discs], result.delta[("2", r)][k])       # radius = delta_r(t)
        assert np.allclose([d.center for d in discs], result.xhat[("2", r)][k])        # centred on the estimate
        radii = [d.radius for d in discs]
        assert radii == sorted(radii, reverse=True) and max(radii) <= figures.DISC_MAX_FRACTION * span


def test_b_estimation_errors_stay_below_delta(case):
    design, result, _ = case
    s = figures.estimation_error_series(design, result)
    assert sorted(s.error) == ["4", "5"]
    for r in s.error:
        assert np.all(s.error[r] < s.delta[r]), r
        assert np.allclose(s.error[r], np.linalg.norm(result.xhat[("2", r)] - result.x[r], axis=1))
        # generous: start off (0.5 per coordinate) and converge
        assert s.error[r][0] > 0.1 and s.error[r][-1] < 0.05  # they start off and converge


def test_c_estimated_robustness_inside_the_funnel(case):
    design, result, _ = case
    s = figures.estimated_robustness_series(design, result)
    td = design.tasks["2"]
    # the controller's smooth rho_hat is the smooth min of these conjuncts: the estimated states are the right ones
    # generous: the controller's smooth rho_hat uses the guarded norm (<= 1e-9 above the exact, NORM_GUARD) and its own
    # evaluation order (roundoff); 1e-6 catches the wrong estimated states, off at order delta
    assert np.allclose(semantics.smooth_min(s.conjuncts, td.smoothness), s.smooth, atol=1e-6)
    assert np.all(s.lower < s.smooth) and np.all(s.smooth < s.rho_max)
    assert np.all(s.minimum >= s.smooth - 1e-9)  # generous roundoff allowance: a smooth min is <= the min
    assert s.rho_max == td.rho_max
    window = (s.t >= 1.0) & (s.t <= 2.0)
    assert np.all(s.minimum[window] > 0)
    # generous: the same rho^max - Gamma(t) evaluated twice (roundoff of values of order 10, ~1e-14)
    assert np.allclose(s.lower, td.rho_max - td.tightened_funnel(s.t, design.error_bounds), atol=1e-8)


def test_d_true_robustness_positive_in_window(case):
    design, result, ver = case
    s = figures.true_robustness_series(design, result)
    assert s.window == (1.0, 2.0)
    assert s.estimated == (False, True, True)
    part = s.in_window()
    assert part.shape[0] == 3 and part.shape[1] > 50
    assert np.all(part > 0)
    verdict = next(tv for tv in ver.tasks if tv.agent == "2")
    assert np.isclose(part.min(), verdict.min_robustness)
    assert np.min(s.values) < 0  # not trivially true: the conjuncts start violated


def test_funnel_and_design_series(case):
    design, result, _ = case
    for agent in design.tasks:
        f = figures.funnel_series(design, result, agent)
        assert np.all(f.lower < f.robustness) and np.all(f.robustness < f.rho_max)
        assert np.all((-1 < f.e) & (f.e < 0))
    d = figures.design_series(design, "2")
    assert np.allclose(d.tightened, d.gamma - d.tightening)
    assert np.all(d.tightening[0] == 0) and np.all(d.tightening[1:] > 0)   # only conjuncts 2, 3 are estimated
    assert sorted(d.delta) == ["4", "5"] and np.all(np.diff(d.delta["5"]) <= 0)
    assert np.all(d.tightened_psi > 0)                                      # Assumption 5 on [0, t_end]
    assert d.t[0] == 0.0 and d.t[-1] == design.problem.simulation.t_end


def test_figures_are_deterministic(case, tmp_path):
    design, _, _ = case
    a = figures.design_figures(design, tmp_path / "a")
    b = figures.design_figures(design, tmp_path / "b")
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]


def test_an_early_stopped_run_still_draws(compiled, tmp_path):
    short = run_compiled(compiled.design, compiled.built, t_end=0.4)  # ends before the task window
    ver = verify(compiled.design, short)
    assert not ver.satisfied
    paths = figures.paper_figures(compiled.design, short, ver, tmp_path / "out", focus="1")
    assert len(paths) == 10 and all(p.stat().st_size > 0 for p in paths)


def test_safe_file_names():
    assert figures.safe_name("a/b c.d") == "a_b_c_d"
    assert figures.safe_name("agent-7_x") == "agent-7_x"
    assert series._safe_names(["a.b", "a_b", "a?b"]) == {"a.b": "a_b", "a_b": "a_b-2", "a?b": "a_b-3"}


def test_cli_design_plot(tmp_path):
    res = CliRunner().invoke(cli.main, ["design", str(EXAMPLE), "--plot", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"design_{a}.{x}" for a in "12345" for x in ("pdf", "png")]


def test_closed_loop_series_e_and_observer_ratio(case):
    design, result, _ = case
    e = figures.funnel_error_series(design, result)
    assert sorted(e.e) == sorted(design.tasks) and e.stop is None
    for a, v in e.e.items():
        assert np.array_equal(v, result.e[a]) and np.all((-1 < v) & (v < 0))
    agent, margin = e.worst()
    # derived: min(e + 1, -e) <= 0.5 for every e, equal only at e = -0.5
    assert 0 < margin < 0.5 and margin == pytest.approx(min(np.min(np.minimum(v + 1, -v)) for v in e.e.values()))
    o = figures.observer_ratio_series(design, result)
    assert sorted(o.ratio) == sorted(result.xhat)
    for (i, r), ratio in o.ratio.items():  # x_tilde = x_hat - x, from the trajectory itself
        expected = np.linalg.norm(result.xhat[(i, r)] - result.x[r], axis=1) / result.delta[(i, r)]
        assert np.allclose(ratio, expected)
    # generous: the bound is not vacuous (the case study reaches about 0.5, docs/numerics.md) and holds (< 1)
    assert 0.1 < o.maximum() < 1 and o.maximum() == pytest.approx(result.max_error_ratio())


@pytest.fixture(scope="module")
def figure_objects(case, tmp_path_factory):
    """Every figure object the four entry points draw (save_all captured), by file stem."""
    from stlgen.figures import canvas as plotting
    design, result, ver = case
    captured = {}
    original = plotting.save_all

    def keep(fig, out, stem):
        captured[stem] = fig
        return original(fig, out, stem)

    out = tmp_path_factory.mktemp("objects")
    plotting.save_all = keep
    try:
        figures.paper_figures(design, result, ver, out)
        figures.closed_loop_figures(design, result, out)
        figures.funnel_figures(design, result, out)
        figures.design_figures(design, out)
    finally:
        plotting.save_all = original
    return captured


def test_every_axis_is_labelled_with_a_unit(figure_objects):
    units = ("[s]", "units of the state", "units of the predicates", "dimensionless")
    for stem, fig in figure_objects.items():
        for ax in fig.axes:
            if ax.get_label() == "<colorbar>":
                continue
            assert any(u in ax.get_ylabel() for u in units), (stem, ax.get_ylabel())
            if ax.get_xlabel():
                assert any(u in ax.get_xlabel() for u in units), (stem, ax.get_xlabel())


def test_the_lower_funnel_edge_is_not_clipped(case, figure_objects):
    design, result, _ = case
    for agent in design.tasks:
        s = figures.funnel_series(design, result, agent)
        top = figure_objects[f"funnel_{agent}"].axes[0]
        low, high = top.get_ylim()
        assert low < s.lower[0] < high and low <= np.min(s.lower) and high >= s.rho_max  # at t = 0 too
        assert top.child_axes, "the task window is zoomed in an inset"
    c = figures.estimated_robustness_series(design, result)
    ax = figure_objects["fig_c_estimated_robustness"].axes[0]
    assert ax.get_ylim()[0] < c.lower[0]


def test_colours_are_sized_to_n_and_target_labels_do_not_collide(tmp_path):
    from stlgen.figures import canvas as plotting
    for n in (5, 9, 20, 40):
        ids = [str(k + 1) for k in range(n)]
        colours = plotting.agent_colours(ids)
        assert len(set(colours.values())) == n  # no two agents share a colour (x_1 and x_9 did)
    fig = plotting.new_figure((5, 5))
    ax = fig.add_subplot(1, 1, 1)
    ax.set_xlim(-5, 5)
    ax.set_ylim(-5, 5)
    anchors = [(0.0, 0.0), (0.05, 0.0), (0.0, 0.05), (0.1, 0.1), (2.0, 2.0)]  # four nearly on top of each other
    plotting.place_labels(ax, [(f"target of {k}", a, "k") for k, a in enumerate(anchors)])
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in ax.texts]
    assert len(boxes) == len(anchors)
    for k, a in enumerate(boxes):
        for b in boxes[k + 1:]:
            assert not a.overlaps(b), (a, b)


def test_a_nine_agent_ring_gets_nine_colours_and_merged_target_labels(tmp_path):
    from stlgen.spec.scenarios import scenario_problem

    problem = scenario_problem("ring", 9)
    comp = compile_problem(problem, cache_dir=tmp_path / "cache")
    result = run_compiled(comp.design, comp.built, t_end=0.3, save_every=50)
    s = figures.trajectory_series(comp.design, result)
    fig = canvas.new_figure(paper.SIZE_TRAJECTORIES)
    ax = fig.add_subplot(1, 1, 1)
    colours = canvas.agent_colours(comp.design.problem.agent_ids)
    paper._draw_trajectories(ax, comp.design, s, colours, fig)
    line_colours = {line.get_color() if isinstance(line.get_color(), str) else tuple(line.get_color())
                    for line in ax.lines if line.get_label().startswith("$x_")}
    assert len(line_colours) == 9
    labels = [t.get_text() for t in ax.texts]
    centres = {(tuple(c), r) for _a, c, r, _n in s.targets}
    assert len(labels) == len(centres)  # one label per distinct target disc, naming every agent that shares it
    assert sum(len(lab.split(", ")) for lab in labels) == len(s.targets)
