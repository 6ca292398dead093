"""Faults a careful or hostile user meets: outputs that never destroy what stlgen did not write, names that never
collide, one check of every run setting, resource limits before work, exit codes, no tracebacks (issue 15)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from support.cli import SMALL, cache_in_environment, cli
from support.problems import EXAMPLE, ROOT

from stlgen.cli import main
from stlgen.codegen import folder as generated_folder
from stlgen.errors import ResultMismatchError
from stlgen.files import atomic as outputs
from stlgen.files import result_set as results
from stlgen.limits import MAX_NESTING, MAX_SPEC_BYTES, MAX_TEXT_CHARS
from stlgen.names import MAX_C_NAME, c_names, decode_key_part, key_part, npz_key, split_npz_key
from stlgen.sim.trajectory import TRAJECTORY_KINDS, load_trajectory

# ids whose underscores made two estimates share the key xhat_p_q_r before names.key_part
IDS = """\
name: ids
models:
  integ: {state: [p1, p2], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: p_q, model: integ, initial_state: [-2, 0], task: "G[0.5,1]( norm(x[p_q] - x[r])^2 <= 20 )"}
  - {id: p, model: integ, initial_state: [-1, 0], task: "G[0.5,1]( norm(x[p] - x[q_r])^2 <= 20 )"}
  - {id: r, model: integ, initial_state: [2, 0]}
  - {id: q_r, model: integ, initial_state: [3, 0], task: "G[0.5,1]( norm(x[q_r] - [3, 3]) <= 4 )"}
communication: [[p_q, p], [p, r], [r, q_r]]
initial_estimates:
  explicit: [{estimator: p_q, estimated: r, value: [2.1, 0.1]}, {estimator: p, estimated: q_r, value: [2.9, -0.1]}]
disturbance: {kind: uniform, bound: 0.2, seed: 1}
simulation: {t_end: 1, dt: 1.0e-3, save_every: 10}
design: {observer: {decay: 3, floor: 0.05}}
"""


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    yield from cache_in_environment(tmp_path_factory)


def spec(tmp_path, text=SMALL, name="spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def run(*args, cwd=None, env=None):
    proc = subprocess.run([sys.executable, "-m", "stlgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    assert "Traceback" not in proc.stderr + proc.stdout
    return proc


def folder_is_consistent(target: Path) -> dict:
    """Every file stlgen's manifest in ``target`` lists is there with the listed digest."""
    owned = generated_folder.owned_files(target)
    assert owned is not None, f"{target} has no stlgen manifest"
    for rel, digest in owned.items():
        if digest:
            assert outputs.sha256_file(target / rel) == digest, rel
    return owned


# ----------------------------------------------------------------------------------------------------------
# 1. outputs never destroy what stlgen did not write
# ----------------------------------------------------------------------------------------------------------
def test_generate_refuses_a_folder_it_did_not_write(tmp_path):
    s = spec(tmp_path)
    out = tmp_path / "dl" / "myproject"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "data.csv").write_text("1,2\n")
    (out / "empty").mkdir()
    res = cli("generate", s, "--out", out)
    assert res.exit_code == 2 and "OutputError" in res.stderr and "notes.txt" in res.stderr
    assert sorted(p.name for p in out.rglob("*")) == ["data.csv", "empty", "notes.txt", "sub"]
    res = cli("generate", s, "--out", out, "--force")
    assert res.exit_code == 0
    assert (out / "notes.txt").read_text() == "mine" and (out / "sub" / "data.csv").read_text() == "1,2\n"
    assert "notes.txt" not in folder_is_consistent(out)
    (out / "sub" / "data.csv").chmod(0o600)
    assert cli("generate", spec(tmp_path, SMALL.replace("bound: 0.5", "bound: 0.4")), "--out", out).exit_code == 0
    assert (out / "empty").is_dir() and (out / "sub" / "data.csv").stat().st_mode & 0o777 == 0o600


def test_generate_replaces_only_its_own_files(tmp_path):
    three = SMALL.replace("communication: [[a, b]]", "communication: [[a, b], [b, c]]").replace(
        "agents:\n", "agents:\n  - {id: c, model: integ, initial_state: [5, 0]}\n")
    out = tmp_path / "gen"
    assert cli("generate", spec(tmp_path, three), "--out", out).exit_code == 0
    assert (out / "agent_c.h").is_file()
    (out / "notes.txt").write_text("mine")
    assert cli("generate", spec(tmp_path, SMALL, "two.yaml"), "--out", out).exit_code == 0
    assert not (out / "agent_c.h").exists()  # stlgen's own file of an agent that is gone
    assert (out / "notes.txt").read_text() == "mine"
    assert set(folder_is_consistent(out)) == {p.name for p in out.iterdir()} - {"notes.txt"}
    (out / "agent_a.c").write_text("/* edited */")
    res = cli("generate", spec(tmp_path, SMALL, "two.yaml"), "--out", out)
    assert res.exit_code == 2 and "agent_a.c (edited since stlgen wrote it)" in res.stderr
    assert (out / "agent_a.c").read_text() == "/* edited */"
    (out / "agent_a.c").unlink()
    (out / "agent_c.h").write_text("user's own")  # a name stlgen did not write now, but would
    res = cli("generate", spec(tmp_path, three), "--out", out)
    assert res.exit_code == 2 and "agent_c.h (not written by stlgen)" in res.stderr
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".gen.")]


def test_generate_into_the_current_folder_and_its_parent_path(tmp_path, monkeypatch):
    s = spec(tmp_path)
    inner = tmp_path / "inner"
    inner.mkdir()
    monkeypatch.chdir(inner)
    assert cli("generate", s, "--out", "../inner").exit_code == 0
    assert Path.cwd() == inner and inner.is_dir()
    first = folder_is_consistent(inner)
    (inner / "notes.txt").write_text("mine")
    assert cli("generate", s, "--out", ".").exit_code == 0
    assert folder_is_consistent(inner) == first and (inner / "notes.txt").read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".inner")] == []


def test_generate_through_a_symlink_writes_the_folder_it_points_to(tmp_path):
    real, link = tmp_path / "real", tmp_path / "link"
    assert cli("generate", spec(tmp_path), "--out", real).exit_code == 0
    link.symlink_to(real)
    assert cli("generate", spec(tmp_path, SMALL.replace("bound: 0.5", "bound: 0.3")), "--out", link).exit_code == 0
    assert link.is_symlink() and folder_is_consistent(real)
    assert "0.3" in (real / "small_disturbance.c").read_text()   # the new disturbance bound
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real", "spec.yaml"]


def test_update_is_the_source_trees_golden_folder_not_cwd(tmp_path, monkeypatch):
    import stlgen.cli as cli_module

    s = spec(tmp_path)
    assert cli("generate", s, "--update", "--out", tmp_path / "x").exit_code == 2
    fake = tmp_path / "checkout"
    (fake / "generated").mkdir(parents=True)
    (fake / "pyproject.toml").write_text("")
    monkeypatch.setattr(cli_module, "SOURCE_ROOT", fake)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert cli("generate", s, "--update").exit_code == 0
    folder_is_consistent(fake / "generated" / "small")
    assert list(elsewhere.iterdir()) == []
    monkeypatch.setattr(cli_module, "SOURCE_ROOT", tmp_path / "not-a-checkout")
    res = cli("generate", s, "--update")
    assert res.exit_code == 2 and "source checkout" in res.stderr


KILL = textwrap.dedent("""
    import os, signal, sys
    from stlgen.codegen import folder as generated_folder
    from stlgen.files import atomic as outputs
    from stlgen.files import result_set as results
    point, fallback = sys.argv[1], sys.argv[2] == "1"
    def hook(name):
        if name == point:
            os.kill(os.getpid(), signal.SIGKILL)
    outputs.HOOK = hook
    if fallback:
        generated_folder._exchange = lambda a, b: False
    from stlgen.cli import main
    main(sys.argv[3:])
""")


def killed(point: str, *args, fallback: bool = False, env=None):
    proc = subprocess.run([sys.executable, "-c", KILL, point, "1" if fallback else "0", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return proc


@pytest.mark.parametrize("point, fallback", [("generate:before-swap", False), ("generate:after-swap", False),
                                             ("generate:between-renames", True)])
def test_generate_killed_in_its_rename_window_loses_nothing(tmp_path, point, fallback):
    old, new = spec(tmp_path, SMALL, "old.yaml"), spec(tmp_path, SMALL.replace("bound: 0.5", "bound: 0.25"), "new.yaml")
    out = tmp_path / "gen"
    assert cli("generate", old, "--out", out).exit_code == 0
    (out / "notes.txt").write_text("mine")
    before = folder_is_consistent(out)
    killed(point, "generate", new, "--out", out, fallback=fallback)
    if point == "generate:between-renames":
        assert not out.exists()  # the window the exchange closes; the next run puts the old folder back
        generated_folder._recover(out)
    after = folder_is_consistent(out)
    assert after == before if point != "generate:after-swap" else after != before
    assert (out / "notes.txt").read_text() == "mine"
    assert cli("generate", new, "--out", out).exit_code == 0  # and the next run cleans what the kill left
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".gen.")] == []
    assert (out / "notes.txt").read_text() == "mine"


def test_generate_killed_before_its_first_rename_leaves_no_half_folder(tmp_path):
    out = tmp_path / "fresh"
    killed("generate:before-rename", "generate", spec(tmp_path), "--out", out)
    assert not out.exists()
    assert cli("generate", spec(tmp_path), "--out", out).exit_code == 0
    folder_is_consistent(out)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".fresh.")] == []


def test_simulate_killed_between_its_writes_never_pairs_two_runs(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "run"
    assert cli("simulate", s, "--out", out, "--seed", "1").exit_code == 0
    arrays, report = load_trajectory(out)
    assert report["seed"] == 1 and bytes(arrays["run_id"]).hex() == report["run_id"]
    killed("results:before-record", "simulate", s, "--out", out, "--seed", "5", "--t-end", "0.9", env=cache)
    with pytest.raises(ResultMismatchError, match="trajectory.npz does not belong"):
        load_trajectory(out)
    assert json.loads((out / "report.json").read_text())["seed"] == 1  # the old report is intact
    assert np.load(out / "trajectory.npz")["t"].size == 91  # the new trajectory, detected as not its pair
    assert cli("simulate", s, "--out", out, "--seed", "5").exit_code == 0
    assert load_trajectory(out)[1]["seed"] == 5


def test_montecarlo_killed_before_its_summary_is_detected(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "mc"
    assert cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--out", out).exit_code == 0
    assert results.load_results(out, "summary.json")["runs"] == 2
    killed("results:before-record", "montecarlo", s, "--runs", "3", "--jobs", "1", "--out", out, env=cache)
    assert json.loads((out / "summary.json").read_text())["runs"] == 2
    assert len((out / "runs.csv").read_text().splitlines()) == 4  # the new CSV, 3 runs ...
    with pytest.raises(ResultMismatchError, match="does not belong"):  # ... never read as the old one's
        results.load_results(out, "summary.json")


def test_outputs_have_normal_permissions(tmp_path, cache):
    proc = subprocess.run(
        [sys.executable, "-c", "import os, sys; os.umask(0o027); from stlgen.cli import main; main(sys.argv[1:])",
         "simulate", spec(tmp_path), "--out", tmp_path / "run"],
        capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), **cache})
    assert proc.returncode == 0, proc.stderr
    assert {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "run").iterdir()} == {
        "trajectory.npz": 0o640, "report.json": 0o640}
    old = os.umask(0o022)
    try:
        assert cli("generate", spec(tmp_path), "--out", tmp_path / "gen").exit_code == 0
    finally:
        os.umask(old)
    assert (tmp_path / "gen").stat().st_mode & 0o777 == 0o755
    assert {p.stat().st_mode & 0o777 for p in (tmp_path / "gen").iterdir()} == {0o644}
    old = os.umask(0o022)
    try:
        assert cli("design", spec(tmp_path), "--plot", tmp_path / "plots").exit_code == 0
    finally:
        os.umask(old)
    assert {p.stat().st_mode & 0o777 for p in (tmp_path / "plots").iterdir()} == {0o644}


def test_montecarlo_and_demo_bind_their_files_to_one_record(tmp_path, cache):
    s = spec(tmp_path)
    out = tmp_path / "mc"
    res = cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--out", out)
    assert res.exit_code == 0, res.output
    summary = results.load_results(out, "summary.json")
    assert set(summary["outputs"]) == {"runs.csv", "histogram.png", "campaign.json"} and summary["runs"] == 2
    (out / "runs.csv").write_text((out / "runs.csv").read_text() + "99,0,ok,True\n")
    with pytest.raises(ResultMismatchError, match="runs.csv"):
        results.load_results(out, "summary.json")
    demo = tmp_path / "demo"
    res = cli("demo", "--spec", s, "--out", demo)
    assert res.exit_code == 0, res.output
    record = results.load_results(demo, "report.json")
    assert {"trajectory.npz", "timings.json", "generated/manifest.json", "figures/funnel_a.png"} <= set(
        record["outputs"])
    assert all((demo / rel).stat().st_mode & 0o077 == 0o044 for rel in record["outputs"])


def test_a_record_removes_only_stale_files_of_its_own_kind(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside.txt"
    outside.write_text("keep")
    first = results.ResultSet(out, "demo")
    for rel in ("figures/funnel_4.png", "figures/funnel_1.png"):
        first.write(rel, b"png")
    (out / "generated").mkdir()
    (out / "generated" / "manifest.json").write_text("{}")
    first.adopt(out / "generated" / "manifest.json", owned=False)
    first.commit("report.json", {})
    sealed = (out / "report.json").read_text()
    record = json.loads(sealed)
    record["owned"] += [str(outside), "../outside.txt"]  # a tampered record cannot make stlgen delete anything
    (out / "report.json").write_text(json.dumps(record))
    tampered = results.ResultSet(out, "demo")
    tampered.write("figures/funnel_1.png", b"png1")
    tampered.commit("report.json", {})
    assert (out / "figures" / "funnel_4.png").is_file() and outside.read_text() == "keep"
    (out / "report.json").write_text(sealed)  # the record stlgen sealed: its stale funnel_4.png goes
    second = results.ResultSet(out, "demo")  # a smaller demo
    second.write("figures/funnel_1.png", b"png2")
    second.commit("report.json", {})
    assert not (out / "figures" / "funnel_4.png").exists()
    assert results.load_results(out, "report.json")["outputs"] == {"figures/funnel_1.png": outputs.sha256_file(
        out / "figures" / "funnel_1.png")}
    assert (out / "generated" / "manifest.json").is_file() and outside.read_text() == "keep"
    other = results.ResultSet(out, "simulate")  # another kind removes nothing of the demo's
    other.write("trajectory.npz", b"npz")
    other.commit("report.json", {})
    assert (out / "figures" / "funnel_1.png").read_bytes() == b"png2"


def test_a_full_disk_is_a_named_error_and_keeps_the_old_results(tmp_path, cache, monkeypatch):
    s, out = spec(tmp_path), tmp_path / "run"
    assert cli("simulate", s, "--out", out).exit_code == 0
    before = (out / "report.json").read_text()
    real_open = os.open

    def full(path, flags, mode=0o777, **kw):
        if ".report.json.tmp" in str(path) or ".trajectory.npz.tmp" in str(path):
            raise OSError(28, "No space left on device", str(path))
        return real_open(path, flags, mode, **kw)

    monkeypatch.setattr(outputs.os, "open", full)
    res = cli("simulate", s, "--out", out, "--seed", "3")
    assert res.exit_code == 2 and "No space left on device" in res.stderr and "OutputError" in res.stderr
    monkeypatch.undo()
    assert (out / "report.json").read_text() == before
    load_trajectory(out)


def test_an_unwritable_output_folder_is_refused_before_work(tmp_path, monkeypatch):
    _forbid_compiling(monkeypatch, lambda *a, **k: pytest.fail("compiled first"))
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(outputs.os, "access", lambda p, mode: Path(p) != locked and real_access(p, mode))
    for command in (("generate", spec(tmp_path)), ("simulate", spec(tmp_path))):
        res = cli(*command, "--out", locked / "new" / "folder")
        assert res.exit_code == 2 and f"the folder {locked} is not writable" in res.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_refused_before_work(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    res = cli("generate", spec(tmp_path), "--out", ro / "gen")
    assert res.exit_code == 2 and "not writable" in res.stderr


def test_out_under_a_file_is_refused_before_any_work(tmp_path, monkeypatch):

    def no_work(*a, **k):
        raise AssertionError("compiled before the output folder was checked")

    _forbid_compiling(monkeypatch, no_work)
    s = spec(tmp_path)
    for command in (("simulate", s), ("generate", s), ("montecarlo", s, "--runs", "1"), ("demo", "--spec", s)):
        res = cli(*command, "--out", tmp_path / "spec.yaml" / "x")
        assert res.exit_code == 2 and "is under the file" in res.stderr, (command, res.output)
    res = cli("design", s, "--plot", s)
    assert res.exit_code == 2 and "is a file" in res.stderr


# ----------------------------------------------------------------------------------------------------------
# 2. names
# ----------------------------------------------------------------------------------------------------------
def test_key_escaping_is_reversible_and_keeps_plain_ids():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    assert [key_part(a) for a in ("1", "agent7", "A")] == ["1", "agent7", "A"]
    assert npz_key("xhat", "2", "4") == "xhat_2_4"
    for a in ("p_q", "x/../../tmp/pwn.npy", "a b", "-41-", "é", "_"):
        k = key_part(a)
        assert decode_key_part(k) == a and not set(k) & set("_/. \\")

    @settings(max_examples=300, deadline=None)
    @given(st.text(min_size=1, max_size=12), st.text(min_size=1, max_size=12))
    def roundtrip(i, r):
        assert split_npz_key(npz_key("xhat", i, r), TRAJECTORY_KINDS) == ("xhat", (i, r))
        assert split_npz_key(npz_key("robustness_true", i), TRAJECTORY_KINDS) == ("robustness_true", (i,))

    roundtrip()
    for bad in ("a_b", "-zz-", "a-5f", ""):
        with pytest.raises(ValueError):
            decode_key_part(bad)


def test_c_names_are_unique_under_case_folding_and_short():
    ids = ["a", "A", "a b", "a_x20_b", "x" * 300, "x" * 300 + "y", "1", "a_2"]
    names = c_names(ids)
    assert names == c_names(list(ids))  # deterministic
    assert len({v.casefold() for v in names.values()}) == len(ids)
    assert all(len(v) <= MAX_C_NAME for v in names.values())
    assert names["1"] == "1" and names["a_2"] == "a_2"  # unique plain ids keep their spelling
    assert names["a"] != "a" and names["A"] != "A"  # case-only collision: both resolved, not by file order


def test_underscore_ids_keep_every_array_and_the_estimation_error(tmp_path, cache):
    out = tmp_path / "run"
    res = cli("simulate", spec(tmp_path, IDS), "--out", out)
    assert res.exit_code == 0, res.output
    arrays, _report = load_trajectory(out)
    decoded = {split_npz_key(k, TRAJECTORY_KINDS) for k in arrays}
    assert len(decoded) == len(arrays)
    pairs = {ids for kind, ids in decoded if kind == "xhat"}
    assert pairs == {("p_q", "r"), ("p", "q_r")}
    agents, tasks = 4, 3
    assert len(arrays) == 2 + 3 * agents + 4 * len(pairs) + 4 * tasks
    for i, r in pairs:
        err = arrays[npz_key("estimation_error", i, r)]
        assert np.array_equal(err, arrays[npz_key("xhat", i, r)] - arrays[npz_key("x", r)])
        ratio = np.linalg.norm(err, axis=1) / arrays[npz_key("delta", i, r)]
        assert 0 < ratio.max() < 1
        assert np.abs(arrays[npz_key("observer_normalized_error", i, r)]).max() < 1
    assert not [k for k in arrays if k.startswith("observer_error")]
    with zipfile.ZipFile(out / "trajectory.npz") as z:
        assert all("/" not in n for n in z.namelist())


def test_case_only_and_path_like_and_long_ids_generate_distinct_files(tmp_path, cache):
    text = (SMALL.replace("id: b,", "id: A,").replace("x[b]", "x[A]").replace("[[a, b]]", "[[a, A]]"))
    out = tmp_path / "case"
    assert cli("generate", spec(tmp_path, text), "--out", out).exit_code == 0
    headers = sorted(p for p in out.iterdir() if p.name.startswith("agent_") and p.suffix == ".h")
    assert len({p.name.casefold() for p in headers}) == 2
    own = [line.split()[1] for p in headers for line in p.read_text().splitlines()
           if line.startswith("#define") and line.split()[1].startswith("SMALL_AGENT_")]
    assert len(set(own)) == len(own) > 2  # one include guard and one set of size macros per agent
    both = tmp_path / "both.c"
    both.write_text("".join(f'#include "{p.name}"\n' for p in headers) + "int main(void) { return 0; }\n")
    gcc = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-I", str(out), "-c", str(both), "-o",
                          str(tmp_path / "both.o")], capture_output=True, text=True)
    assert gcc.returncode == 0, gcc.stderr
    long_id, long_name = "a" * 300, "n" * 300
    text = (SMALL.replace("id: a,", f"id: {long_id},").replace("x[a]", f"x[{long_id}]")
            .replace("[[a, b]]", f"[[{long_id}, 'x/../../b']]").replace("id: b,", "id: 'x/../../b',")
            .replace("x[b]", "x['x/../../b']").replace("name: small", f"name: {long_name}"))
    out = tmp_path / "long"
    assert cli("simulate", spec(tmp_path, text), "--out", out).exit_code == 0
    assert cli("generate", spec(tmp_path, text), "--out", tmp_path / "gen").exit_code == 0
    # the longest name: the C name (at most MAX_C_NAME) and the suffix of the disturbance's file
    assert max(len(p.name) for p in (tmp_path / "gen").iterdir()) <= MAX_C_NAME + len("_disturbance.c")
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "trajectory.npz"]
    assert not (tmp_path.parent / "b").exists()


# ----------------------------------------------------------------------------------------------------------
# 4. one validation path, limits, exit codes, no tracebacks
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, code, words", [
    (("--t-end", "0.01"), 1, "not decided"),
    (("--dt", "100"), 2, "--dt = 100 is larger than"),
    (("--dt", "inf"), 2, "--dt must be finite"),
    (("--t-end", "inf"), 2, "--t-end must be finite"),
    (("--t-end", "nan"), 2, "--t-end must be finite"),
    (("--seed", "-1"), 2, "--seed must be in [0, 2^63)"),
    (("--seed", str(2**63)), 2, "--seed must be in [0, 2^63)"),
    (("--t-end", "1e9"), 2, "LimitError"),
    (("--dt", "1e-300"), 2, "LimitError"),
    (("--save-every", str(10**21)), 2, "--save-every must be in [1, 1000]"),
    (("--save-every", "0"), 2, "--save-every must be in [1, 1000]"),
    (("--t-end", "0.9995"), 2, "not a whole number of steps"),
])
def test_every_override_goes_through_the_one_check(tmp_path, cache, args, code, words):
    res = cli("simulate", spec(tmp_path), "--out", tmp_path / "run", *args)
    assert res.exit_code == code and words in res.output, res.output


@pytest.mark.parametrize("change, words", [
    ("t_end: 1e9", "simulation: t_end / simulation: dt"),
    ("dt: 1.0e-300", "steps, more than the limit"),
    ("save_every: 100000000000000000000", "simulation: save_every must be in [1, 1000]"),
    ("t_end: 1.0005", "not a whole number of steps"),
])
def test_spec_settings_go_through_the_same_check(tmp_path, change, words):
    key = change.split(":")[0]
    default = {"t_end": "t_end: 1", "dt": "dt: 1.0e-3", "save_every": "save_every: 10"}[key]
    res = cli("check", spec(tmp_path, SMALL.replace(default, change)))
    assert res.exit_code == 2 and words in res.stderr and "spec.yaml:9" in res.stderr, res.stderr


def test_memory_of_a_run_is_checked_before_work(tmp_path, cache, monkeypatch):
    _forbid_compiling(monkeypatch, lambda *a, **k: pytest.fail("compiled first"))
    monkeypatch.setenv("STLGEN_MAX_RUN_BYTES", "10000")
    res = cli("simulate", spec(tmp_path), "--out", tmp_path / "run")
    assert res.exit_code == 2 and "LimitError" in res.stderr and "101 samples" in res.stderr


def test_input_size_limits(tmp_path):
    res = cli("check", "/dev/zero")  # a device: refused before a byte is read
    assert res.exit_code == 2 and "is a character device, not a regular file" in res.stderr
    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:
        fh.truncate(MAX_SPEC_BYTES + 1)  # sparse: no disk used
    res = cli("check", big)
    assert res.exit_code == 2 and f"limit of {MAX_SPEC_BYTES // 2**20} MiB" in res.stderr
    huge = "G[0.5,1]( " + " & ".join(["norm(x[a] - [1, 1]) <= 2"] * 200_000) + " )"
    res = cli("check", spec(tmp_path, SMALL.replace("G[0.5,1]( norm(x[a] - [1, 1]) <= 2 )", huge)))
    assert res.exit_code == 2 and f"more than the limit of {MAX_TEXT_CHARS}" in res.stderr
    flat = "G[0.5,1]( " + " & ".join(["x[a][0] <= 2"] * 1000) + " )"
    res = cli("check", spec(tmp_path, SMALL.replace("G[0.5,1]( norm(x[a] - [1, 1]) <= 2 )", flat)))
    assert res.exit_code == 0, res.stderr
    deep = "(" * (MAX_NESTING + 1) + "p1" + ")" * (MAX_NESTING + 1)
    res = cli("check", spec(tmp_path, SMALL.replace('f: ["0", "0"]', f'f: ["{deep}", "0"]')))
    assert res.exit_code == 2 and "nested" in res.stderr and "spec.yaml:3" in res.stderr


def test_overflow_in_an_expression_is_a_named_error(tmp_path):
    res = cli("check", spec(tmp_path, SMALL.replace('f: ["0", "0"]', 'f: ["1e308*p1*1e308", "0"]')))
    assert res.exit_code == 2 and "NumericOverflowError" in res.stderr and "f[0] overflows" in res.stderr
    res = cli("check", spec(tmp_path, SMALL.replace('f: ["0", "0"]', 'f: ["0", "exp(p2 + 800)"]')))
    assert res.exit_code == 2 and "f[1] overflows: its value is infinite" in res.stderr


@pytest.mark.parametrize("profile", ["strict", "fast"])
def test_nan_drift_stops_at_step_0_naming_the_agent_in_every_profile(tmp_path, cache, profile):
    out = tmp_path / "run"
    res = cli("simulate", spec(tmp_path, SMALL.replace('f: ["0", "0"]', 'f: ["sqrt(p1 - 10)", "0"]')),
              "--out", out, "--profile", profile)
    assert res.exit_code == 1
    _arrays, report = load_trajectory(out)
    assert report["status"] == "not_finite" and report["steps_done"] == 0
    assert report["violation"]["agent"] == "a" and report["violation"]["t"] == 0.0


def test_no_traceback_and_no_numpy_warning_reach_the_user(tmp_path, cache):
    proc = run("simulate", spec(tmp_path, SMALL.replace('f: ["0", "0"]', 'f: ["sqrt(p1 - 10)", "0"]')),
               "--out", tmp_path / "run", env=cache)
    assert proc.returncode == 1 and "Warning" not in proc.stderr, proc.stderr
    proc = run("simulate", spec(tmp_path), "--out", tmp_path / "run", "--t-end", "0.01", env=cache)
    assert proc.returncode == 1 and "Warning" not in proc.stderr and "not decided" in proc.stdout
    far = spec(tmp_path, SMALL.replace("initial_state: [3, 0]", "initial_state: [1e200, 0]"), "far.yaml")
    proc = run("design", far)
    # the failed assumption is reported on stdout, in the line that gives the result
    assert proc.returncode == 3 and "Warning" not in proc.stderr and "Assumption" in proc.stdout + proc.stderr
    proc = subprocess.run([sys.executable, "-m", "stlgen", "--debug", "design", str(far)], capture_output=True,
                          text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert "RuntimeWarning" in proc.stderr  # what --debug shows


def test_an_internal_error_is_one_line_unless_debug(tmp_path, monkeypatch):
    import stlgen.workflows.check_run

    def broken(*a, **k):
        raise ValueError("boom")

    monkeypatch.setattr(stlgen.workflows.check_run, "analyse", broken)  # `stlgen check` runs it from there
    res = CliRunner().invoke(main, ["check", str(spec(tmp_path))])  # not cli(): the internal error is the point
    assert res.exit_code == 1 and "internal error: ValueError: boom (run with --debug" in res.stderr
    res = CliRunner().invoke(main, ["--debug", "check", str(spec(tmp_path))])
    assert isinstance(res.exception, ValueError)


def test_the_new_options_have_help_and_show_their_default():
    import click

    def commands(group):
        yield group
        for c in getattr(group, "commands", {}).values():
            yield from commands(c)

    for option in (p for c in commands(main) for p in c.params if isinstance(p, click.Option)):
        if option.name in ("debug", "force"):
            assert option.help and option.show_default, option.name


# ----------------------------------------------------------------------------------------------------------
# 5. fuzz: the CLI on mutated specs
# ----------------------------------------------------------------------------------------------------------
TOKENS = ["1e309", "-1", "nan", ".inf", "0", "abc", "[", "]", "{", "}", ":", "x[zz]", "'", '"', "&", "1e308*p1",
          "G[", "~", "null", "[1, 2, 3]", "a" * 300, "!!python/object:os.system", "*anchor", "&anchor x", "\t",
          "99999999999999999999999", "-0.0", "1e-320", "p1/0", "sqrt(-1)", "log(0)"]


NUMBERS = ["2", "0.5", "7", "1e-4", "-3", "0.25", "10", "0.1", "3", "1.5"]


def mutations(text: str, count: int, seed: int):
    """``count`` mutants of ``text``: mostly one number, id or word replaced by a hostile token (so that most
    mutants stay YAML and reach the deeper checks), sometimes characters cut, tokens inserted, lines repeated."""
    import re

    rng = np.random.default_rng(seed)
    words = [m.span() for m in re.finditer(r"[A-Za-z0-9_.+-]+", text)]
    numbers = [m.span() for m in re.finditer(r"(?<![\w.])-?\d+(\.\d+)?(e-?\d+)?(?![\w.])", text)]
    for _ in range(count):
        t = text
        for _k in range(1 if rng.random() < 0.7 else int(rng.integers(2, 4))):
            kind = int(rng.integers(0, 10))
            token = TOKENS[int(rng.integers(0, len(TOKENS)))]
            if kind < 6 and t == text:
                spans = words
                if rng.random() < 0.5:  # a plausible value for a number: the mutant often stays a valid spec
                    token, spans = NUMBERS[int(rng.integers(0, len(NUMBERS)))], numbers
                a, b = spans[int(rng.integers(0, len(spans)))]
                t = t[:a] + token + t[b:]
                continue
            pos = int(rng.integers(0, len(t)))
            if kind < 8:
                t = t[:pos] + t[pos + int(rng.integers(1, 6)):]
            elif kind == 8:
                t = t[:pos] + token + t[pos:]
            else:
                lines = t.splitlines(keepends=True)
                lines.insert(int(rng.integers(0, len(lines))), lines[int(rng.integers(0, len(lines)))])
                t = "".join(lines)
        yield t


def test_fuzz_the_cli_in_process(tmp_path):
    codes = []
    for k, text in enumerate(mutations(SMALL, 150, seed=15)):
        s = spec(tmp_path, text, f"m{k}.yaml")
        for command in (("check", s), ("generate", s, "--out", tmp_path / f"g{k}")):
            res = cli(*command)
            assert res.exit_code in (0, 1, 2, 3, 4), (text, res.output)
            codes.append(res.exit_code)
    assert 0 in codes and 2 in codes  # the mutations reach both the valid and the invalid side


def test_fuzz_the_cli_in_subprocesses(tmp_path, cache):
    for k, text in enumerate(mutations(SMALL, 6, seed=4)):
        proc = run("simulate", spec(tmp_path, text, f"m{k}.yaml"), "--out", tmp_path / f"r{k}", env=cache)
        assert proc.returncode in (0, 1, 2, 3, 4), (text, proc.stderr)
    assert run("check", EXAMPLE).returncode == 0


def _forbid_compiling(monkeypatch, replacement) -> None:
    """Replace compile_problem wherever it is bound: in stlgen.pipeline (modules imported later take it from there)
    and in every stlgen module already imported that holds it under that name (the workflows import it at the
    top), so a command that compiles before its checks is caught whatever ran before in this process."""
    import sys

    import stlgen.pipeline

    original = stlgen.pipeline.compile_problem
    for name, module in list(sys.modules.items()):
        if name.startswith("stlgen") and getattr(module, "compile_problem", None) is original:
            monkeypatch.setattr(module, "compile_problem", replacement)

