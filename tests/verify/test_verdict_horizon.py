"""A run that ends before a task's window does (a shorter ``--t-end``) leaves the task not decided, never "NOT
satisfied": the verdict marks it, says the horizon that would decide it, and report.json records it."""
from __future__ import annotations

from support.problems import EXAMPLE

from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.reader import load_spec
from stlgen.verify.verdict import verify


def test_a_run_shorter_than_the_window_leaves_its_tasks_not_decided(tmp_path):
    comp = compile_problem(load_spec(EXAMPLE), cache_dir=tmp_path)
    ver = verify(comp.design, run_compiled(comp.design, comp.built, t_end=0.5))
    assert not ver.satisfied and all(tv.past_the_run for tv in ver.tasks)
    for tv in ver.tasks:
        assert tv.undecided_outcome().startswith("not decided") and "t_end >= 2" in tv.undecided_outcome()
        assert ver.as_dict()["tasks"][tv.agent]["decided"] is False
    full = verify(comp.design, run_compiled(comp.design, comp.built))
    assert full.satisfied and not any(tv.past_the_run for tv in full.tasks)
