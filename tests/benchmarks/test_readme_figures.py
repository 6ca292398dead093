"""The README's measured figures are figures of results files: each figure block is the rendering of its file in
benchmarks/results (``benchmarks/readme_figures.py``), the MCU table that of mcu.json (``benchmarks/mcu.py``), each
file says when, where and with what it was measured, and the demo's robustness figures are what a fresh run of the
case study gives."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import readme_figures  # noqa: E402

from stlgen.pipeline import compile_problem  # noqa: E402
from stlgen.sim.compiled import run_compiled  # noqa: E402
from stlgen.spec.reader import load_spec  # noqa: E402
from stlgen.verify.verdict import verify  # noqa: E402

README = (ROOT / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(readme_figures.BLOCKS))
def test_each_figure_block_of_the_readme_is_the_rendering_of_its_results_file(name):
    blocks = readme_figures.readme_blocks(README)
    assert name in blocks, f"the README has no figures:{name} block"
    assert blocks[name] == readme_figures.BLOCKS[name](), (
        f"README block figures:{name} differs from its results file: run python3 benchmarks/readme_figures.py --write")


def test_the_mcu_table_is_the_rendering_of_mcu_json():
    import mcu

    data = json.loads(mcu.RESULTS.read_text())
    head, rest = README.split(mcu.BEGIN, 1)
    table = rest.split(mcu.END, 1)[0].strip("\n")
    assert table == mcu._table(data["resources"]), "run python benchmarks/mcu.py (it rewrites the README's table)"


@pytest.mark.parametrize("name", ["demo.json", "case_study.json", "parity_case_study.json", "montecarlo.json",
                                  "montecarlo_jax.json", "scale.json", "packed_calls.json",
                                  "scale_x86-64-v3.json", "scale_x86-64-v3_before_chunks.json",
                                  "single_run_profile.json", "montecarlo_cli.json", "lane_widths.json",
                                  "batch_profile.json", "batch_split.json", "batch_split_x86-64-v3.json",
                                  "case_study_x86-64-v3.json", "single_run_profile_x86-64-v3.json",
                                  "libm_lanes.json", "batch_profile_x86-64-v3.json",
                                  "strict_flags.json", "strict_flags_x86-64-v3.json", "build_reuse.json"])
def test_every_results_file_names_its_date_machine_and_versions(name):
    m = json.loads((readme_figures.RESULTS / name).read_text())["machine"]
    for key in ("date", "cpu", "simd", "cores", "gcc", "python", "casadi", "numpy", "stlgen", "load_average"):
        assert m.get(key) not in (None, ""), (name, key)


def test_the_demo_figures_are_what_a_fresh_strict_run_gives(tmp_path):
    """The strict profile's C gives the same bits on every machine (tests/codegen/test_strict_reproducible.py), so
    the trajectory is the file's; the robustness is numpy's min over samples of sums and products, whose summation
    order may differ with numpy's CPU dispatch. 1e-12 relative is generous for that (a few ulps of values of order
    10), not measured."""
    d = json.loads((readme_figures.RESULTS / "demo.json").read_text())
    comp = compile_problem(load_spec(ROOT / "examples" / "zaccherini2025.yaml"), cache_dir=tmp_path)
    result = run_compiled(comp.design, comp.built, dt=d["dt"], seed=d["seed"])
    assert result.status == d["status"] and result.steps_done == d["steps"]
    ver = verify(comp.design, result)
    # generous: see the docstring (a few ulps of numpy's sums)
    assert ver.observer_max_ratio == pytest.approx(d["observer_max_error_ratio"], rel=1e-12)
    for tv in ver.tasks:
        want = d["tasks"][tv.agent]
        assert tv.satisfied == want["satisfied"]
        # generous: see the docstring
        assert tv.min_robustness == pytest.approx(want["robustness"], rel=1e-12), tv.agent
        assert [c.min_robustness for c in tv.conjuncts] == pytest.approx(
            [c["min_robustness"] for c in want["conjuncts"]], rel=1e-12), tv.agent  # generous: see the docstring
