"""The command line: outputs a user reads, exit codes, files written (tests guard: CLI and simulation guarantees)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from support.problems import EXAMPLE, ROOT


def run(*args, cwd=None, env=None):
    import os

    return subprocess.run([sys.executable, "-m", "stlgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return {"STLGEN_CACHE": str(tmp_path_factory.mktemp("cache"))}


def test_check_reports_the_case_study_analysis():
    proc = run("check", EXAMPLE)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "cluster C1: {1, 2, 3}" in out and "cluster C2: {4, 5}" in out
    assert "k = 3" in out
    assert "agent 2: N^C = {1, 2, 3}  N^T = {2, 3, 4, 5}  N^3-hop = {4, 5}  estimated in task = {4, 5}" in out
    # every agent line carries the same labels, empty sets included
    agent_lines = [line for line in out.splitlines() if line.startswith("agent ")]
    assert len(agent_lines) == 5
    assert all("  estimated in task = {" in line and "  observes = {" in line for line in agent_lines)
    assert "agent 4: N^C = {3, 4, 5}  N^T = {4, 5}  N^3-hop = {1, 2}  estimated in task = {}  observes = {}" in out
    assert "lambda_min(M_5) = 0.267949" in out
    proc = run("check", EXAMPLE, "--json")
    data = json.loads(proc.stdout)
    assert data["k"] == 3 and data["agents_detail"]["2"]["khop_neighbors"] == ["4", "5"]
    assert data["clusters"] == [["1", "2", "3"], ["4", "5"]]


def test_spec_error_is_exit_2_with_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    text = EXAMPLE.read_text().replace("communication: [[1, 2], [1, 3], [2, 3], [3, 4], [4, 5]]",
                                       "communication: [[1, 2], [1, 3], [2, 3], [3, 4], [4, 9]]")
    bad.write_text(text)
    proc = run("check", bad)
    assert proc.returncode == 2
    line = text.splitlines().index("communication: [[1, 2], [1, 3], [2, 3], [3, 4], [4, 9]]") + 1
    assert f"bad.yaml:{line}" in proc.stderr and "'9'" in proc.stderr


def test_failed_assumption_is_exit_3_with_its_number(tmp_path):
    cyc = tmp_path / "cycle.yaml"
    text = EXAMPLE.read_text().replace('task: "G[1,2]( norm(x[4] - x[5])^2 <= 26.75 )"',
                                       'task: "G[1,2]( norm(x[4] - x[2])^2 <= 26.75 )"')
    cyc.write_text(text)
    proc = run("check", cyc)
    assert proc.returncode == 3 and "Assumption 3" in proc.stderr and "2 \u2192 4 \u2192 2" in proc.stderr
    slow = tmp_path / "slow.yaml"
    slow.write_text(EXAMPLE.read_text().replace("observer: {decay: 10, floor: 0.03}",
                                                "observer: {decay: 0.5, floor: 0.03}"))
    proc = run("design", slow)
    assert proc.returncode == 3
    assert "Assumption 6" in proc.stdout or "Assumption 8" in proc.stdout
    assert "agent 2" in proc.stdout and "hint" in proc.stdout


def test_design_json_marks_estimated_conjuncts(tmp_path):
    proc = run("design", EXAMPLE, "--json", "--plot", tmp_path / "plots")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    conj = data["tasks"]["2"]["conjuncts"]
    assert [c["estimated"] for c in conj] == [False, True, True]
    assert conj[1]["worst_tightening"] > 0 and conj[2]["worst_tightening"] > 0
    assert all(not c["estimated"] and c["worst_tightening"] == 0
               for a in "1345" for c in data["tasks"][a]["conjuncts"])
    assert all(a["holds"] is not False for a in data["assumptions"])
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [f"design_{a}.{x}" for a in "12345"
                                                                     for x in ("pdf", "png")]
    # progress on stderr, figure by figure
    assert [f"stlgen: drawing design_{a} ..." in proc.stderr for a in "12345"] == [True] * 5


def test_simulate_writes_trajectory_and_report(tmp_path, cache):
    out = tmp_path / "run"
    proc = run("simulate", EXAMPLE, "--out", out, "--t-end", "2.05", env=cache)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    for key in ("backend", "dt", "t_end", "steps", "wall_time_s", "status", "violation", "observer", "satisfied",
                "tasks"):
        assert key in rep
    assert rep["status"] == "ok" and rep["violation"] is None and rep["satisfied"] is True
    assert rep["observer"]["max_error_ratio"] < 1
    assert rep["tasks"]["2"]["window"] == [1.0, 2.0]
    assert [c["estimated"] for c in rep["tasks"]["2"]["conjuncts"]] == [False, True, True]
    traj = np.load(out / "trajectory.npz")
    for key in ("t", "x_1", "u_1", "xhat_2_4", "delta_2_4", "e_2", "robustness_estimated_2", "robustness_true_2",
                "tightened_funnel_2"):
        assert key in traj.files
    # the true robustness over the window is what the report's monitor found
    # derived: sample times are k dt to a few ulp, far below 1e-9 << dt
    window = (traj["t"] >= 1.0 - 1e-9) & (traj["t"] <= 2.0 + 1e-9)
    assert float(traj["robustness_true_2"][window].min()) == pytest.approx(rep["tasks"]["2"]["min_robustness"])
    assert traj["x_1"].shape == (traj["t"].size, 2) and traj["delta_2_4"].shape == traj["t"].shape


def test_large_step_stops_with_a_named_violation_and_no_nan(tmp_path, cache):
    out = tmp_path / "coarse"
    proc = run("simulate", EXAMPLE, "--out", out, "--dt", "1e-2", env=cache)
    assert proc.returncode == 1
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "funnel_violation"
    v = rep["violation"]
    assert v["agent"] in {"1", "2", "3", "4", "5"} and v["kind"] in ("task", "observer") and v["t"] > 0
    assert "warning: dt = 0.01 exceeds the a-priori rk4 stability bound" in proc.stderr
    assert "step-size failure" in proc.stdout.splitlines()[0] and rep["classification"]["kind"] == "step_size"
    traj = np.load(out / "trajectory.npz")
    assert all(np.all(np.isfinite(traj[k])) for k in traj.files)
    assert rep["satisfied"] is False


def test_generate_writes_the_files_atomically(tmp_path):
    out = tmp_path / "gen"
    proc = run("generate", EXAMPLE, "--out", out)
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in out.iterdir()}
    assert {"manifest.json", "zaccherini2025_sim.c", "agent_2.h"} <= names
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".gen.tmp")]


def test_design_says_which_checks_are_asymptotic():
    proc = run("design", EXAMPLE, "--no-certify-dt")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if "Assumption" in line and "[margin" in line]
    gamma = [line for line in lines if "Gamma_psi(t) = smooth min" in line]
    # Assumption 6 is checked on the horizon and, in a line of its own that says so, beyond it
    assert len(gamma) == 10
    assert sum("on [0, 2.5]" in line for line in gamma) == 5
    assert sum("asymptotically" in line and "beyond the horizon" in line for line in gamma) == 5
    for line in lines:
        if "at t = " in line.rsplit("[margin", 1)[1]:
            t = float(line.rsplit("at t = ", 1)[1].split()[0].rstrip("]"))
            assert ("asymptotic" in line) == (t > 2.5), line


def test_a_task_the_run_never_reached_says_so_and_names_the_violation(tmp_path, cache):
    out = tmp_path / "stopped"
    proc = run("simulate", EXAMPLE, "--out", out, "--dt", "0.1", env=cache)
    assert proc.returncode == 1
    rep = json.loads((out / "report.json").read_text())
    v = rep["violation"]
    assert v["kind"] == "observer" and v["t"] < 1.0
    assert proc.stdout.startswith(f"c: funnel_violation at t = {v['t']:.6g} (observer, agent {v['agent']}, value ")
    task_lines = [line for line in proc.stdout.splitlines() if line.strip().startswith("task of agent")]
    assert len(task_lines) == 5
    for line in task_lines:
        assert "not reached: the run stopped before the window [1, 2] began" in line, line
        assert v["message"] in line and f"agent {v['agent']}" in line
        assert "runs past the end" not in line
    for task in rep["tasks"].values():
        assert task["reached"] is False and task["reason"].startswith("not reached") and v["message"] in task["reason"]


def test_montecarlo_counts_rejected_draws_and_warns_about_the_step(tmp_path, cache):
    out = tmp_path / "mc"
    proc = run("montecarlo", EXAMPLE, "--runs", "6", "--jobs", "1", "--vary-initial", "8", "--out", out, env=cache)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rejected"] > 0 and summary["simulated"] == summary["satisfied"]  # simulated ones all satisfied
    assert summary["all_satisfied"] is False and proc.returncode == 1
    assert f"{summary['satisfied']}/6 draws satisfied, {summary['rejected']} rejected" in proc.stdout
    assert proc.stdout.count(": rejected: Assumption") == min(3, summary["rejected"])
    proc = run("montecarlo", EXAMPLE, "--runs", "1", "--jobs", "1", "--dt", "0.01", "--t-end", "0.1",
               "--out", tmp_path / "coarse", env=cache)
    assert "warning: dt = 0.01 exceeds the a-priori rk4 stability bound" in proc.stderr
    horizon = "warning: t_end = 0.1 ends before the window of the task of agents 1, 2, 3, 4, 5 (latest end 2)"
    assert horizon in proc.stderr


def test_a_horizon_shorter_than_the_task_windows_is_warned_about_before_the_run(tmp_path, cache):
    proc = run("simulate", EXAMPLE, "--out", tmp_path / "short", "--t-end", "1.5", env=cache)
    assert proc.returncode == 1  # the tasks' windows [1, 2] are not over: not satisfied
    assert ("warning: t_end = 1.5 ends before the window of the task of agents 1, 2, 3, 4, 5 (latest end 2): those "
            "tasks cannot be verified on this run; use t_end >= 2") in proc.stderr
    assert "exceeds" not in proc.stderr  # the spec's dt is within the guard
    proc = run("simulate", EXAMPLE, "--out", tmp_path / "full", "--t-end", "2", env=cache)
    assert "ends before the window" not in proc.stderr


def _commands(command, path=()):
    """Every command of the click tree under ``command``, with its path of names (groups included)."""
    import click

    yield path, command
    if isinstance(command, click.Group):
        for name, sub in command.commands.items():
            yield from _commands(sub, (*path, name))


def test_every_option_of_every_command_has_help_and_shows_its_default():
    import click

    from stlgen.cli import main

    commands = list(_commands(main))
    assert {p[-1] for p, _ in commands if p} >= {"check", "design", "generate", "build", "simulate", "demo",
                                                 "montecarlo", "scenario"}
    missing = []
    for path, command in commands:
        for param in command.params:
            if not isinstance(param, click.Option) or param.name in ("help", "version"):
                continue
            where = f"stlgen {' '.join(path)} {param.opts[0]}"
            if not (param.help and param.help.strip()) or "\n" in param.help.strip():
                missing.append(f"{where}: no one-line help")
            if not param.show_default:
                missing.append(f"{where}: show_default not set")
        if path and not (command.help or "").strip():
            missing.append(f"stlgen {' '.join(path)}: no command help")
    assert not missing, "\n".join(missing)


def test_commands_report_progress_on_stderr(tmp_path, cache):
    proc = run("build", EXAMPLE, env=cache)
    assert proc.returncode == 0, proc.stderr
    stages = [line for line in proc.stderr.splitlines() if line.startswith("stlgen: ")]
    assert stages[0] == "stlgen: reading the spec ..."
    assert "stlgen: compiling C (or reusing the build cache) ..." in stages
    assert proc.stdout.startswith("module ")  # the result stays on stdout
