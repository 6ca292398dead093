"""Output folders that cannot be turned against their user (issue 24): each test is one item of the issue, and
docs/reliability.md says what stlgen promises for it. Planted records and links, concurrent writers, kill points,
a full disk on a small tmpfs, special files, sizes and numbers at their limits, and a fuzz of every command and
option of the CLI."""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import resource
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from support.cli import SMALL, cache_in_environment, cli
from support.problems import ROOT

from stlgen.build import cache as build_cache
from stlgen.cli import main
from stlgen.errors import BuildError, ResultMismatchError
from stlgen.files import atomic as outputs
from stlgen.files import result_set as results
from stlgen.sim.trajectory import load_trajectory

# agent p estimates q_r (k-hop observer): the observer's floor and the design options matter
ESTIMATED = """\
name: est
models:
  integ: {state: [p1, p2], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: p, model: integ, initial_state: [-1, 0], task: "G[0.5,1]( norm(x[p] - x[q]) <= 5 )"}
  - {id: r, model: integ, initial_state: [2, 0]}
  - {id: q, model: integ, initial_state: [3, 0], task: "G[0.5,1]( norm(x[q] - [3, 3]) <= 4 )"}
communication: [[p, r], [r, q]]
disturbance: {kind: uniform, bound: 0.2, seed: 1}
simulation: {t_end: 1, dt: 1.0e-3, save_every: 10}
design: {observer: {decay: 3, floor: 0.05}}
"""


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    yield from cache_in_environment(tmp_path_factory)


def spec(tmp_path, text=SMALL, name="spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _limits(address_space: int):
    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))
    return apply


def run(*args, env=None, timeout=60.0, memory=3 * 2**30, script=None):
    """The CLI in a subprocess (its address space capped at ``memory``: a test never takes the machine's RAM)."""
    cmd = [sys.executable, "-c", script, *map(str, args)] if script else [sys.executable, "-m", "stlgen",
                                                                         *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout, preexec_fn=_limits(memory),
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})


# a CLI whose writer stops at a named point: killed there, or held there until a file appears
POINT = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    from stlgen.files import atomic as outputs
    point, action, flag = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    def hook(name):
        if name != point:
            return
        if action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        flag.with_suffix(".held").write_text(str(os.getpid()))
        while not flag.exists():
            time.sleep(0.02)
    outputs.HOOK = hook
    from stlgen.cli import main
    main(sys.argv[4:])
""")


@contextlib.contextmanager
def held_at(point: str, tmp_path: Path, *args, env=None):
    """A CLI subprocess held at ``point`` while the body runs; yields it; released at exit."""
    flag = tmp_path / f"release-{time.monotonic_ns()}"
    proc = subprocess.Popen([sys.executable, "-c", POINT, point, "hold", flag, *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    try:
        deadline = time.monotonic() + 120
        while not flag.with_suffix(".held").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the writer never reached its point"
            time.sleep(0.05)
        yield proc
    finally:
        flag.write_text("go")
        proc.communicate(timeout=120)


def killed_at(point: str, tmp_path: Path, *args, env=None):
    proc = run(point, "kill", tmp_path / "unused", *args, env=env, script=POINT)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return proc


# ----------------------------------------------------------------------------------------------------------
# 1. a planted record deletes nothing
# ----------------------------------------------------------------------------------------------------------
def test_1a_a_planted_record_deletes_nothing_through_a_symlinked_folder(tmp_path, cache):
    victim, out = tmp_path / "victim", tmp_path / "out"
    victim.mkdir()
    out.mkdir()
    (victim / "thesis.tex").write_text("precious")
    (out / "figs").symlink_to(victim)
    digest = hashlib.sha256(b"precious").hexdigest()  # even with the right digest
    (out / "report.json").write_text(json.dumps({"record_kind": "simulate", "run_id": "x", "owned": [
        "figs/thesis.tex"], "outputs": {"figs/thesis.tex": digest}}))
    assert cli("simulate", spec(tmp_path), "--out", out).exit_code == 0
    assert (victim / "thesis.tex").read_text() == "precious"
    load_trajectory(out)


def test_1b_a_planted_record_deletes_no_file_stlgen_never_wrote(tmp_path, cache):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("mine")
    for outputs_listed in ({}, {"mine.txt": hashlib.sha256(b"mine").hexdigest()}):
        (out / "report.json").write_text(json.dumps({"record_kind": "simulate", "run_id": "x", "owned": [
            "mine.txt"], "outputs": outputs_listed}))
        assert cli("simulate", spec(tmp_path), "--out", out).exit_code == 0
        assert (out / "mine.txt").read_text() == "mine"


# ----------------------------------------------------------------------------------------------------------
# 2. one writer per folder; a mixed folder is refused
# ----------------------------------------------------------------------------------------------------------
def test_2a_two_campaigns_on_one_folder_never_mix(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "mc"
    with held_at("results:before-record", tmp_path, "montecarlo", s, "--runs", "2", "--jobs", "1", "--out", out,
                 env=cache) as first:
        res = cli("montecarlo", s, "--runs", "3", "--jobs", "1", "--seed", "7", "--out", out)
        assert res.exit_code == 2 and f"is in use by pid {first.pid}" in res.stderr, res.output
    assert first.returncode == 0, first.stderr
    assert results.load_results(out, "summary.json")["runs"] == 2
    other = tmp_path / "other"  # a complete campaign of other settings ...
    assert cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--seed", "7", "--out", other).exit_code == 0
    (out / "campaign.json").write_bytes((other / "campaign.json").read_bytes())  # ... its record planted, and
    summary = json.loads((out / "summary.json").read_text())  # the digest made to agree
    summary["outputs"]["campaign.json"] = outputs.sha256_file(out / "campaign.json")
    (out / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ResultMismatchError, match="another campaign"):
        results.load_results(out, "summary.json")


def test_2b_a_second_simulate_on_a_folder_in_use_is_refused(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "run"
    with held_at("results:wrote:trajectory.npz", tmp_path, "simulate", s, "--out", out, "--seed", "3",
                 env=cache) as first:
        res = cli("simulate", s, "--out", out, "--seed", "4")
        assert res.exit_code == 2 and f"is in use by pid {first.pid}" in res.stderr, res.output
    assert first.returncode == 0, first.stderr
    assert load_trajectory(out)[1]["seed"] == 3


# ----------------------------------------------------------------------------------------------------------
# 3. a campaign's identity
# ----------------------------------------------------------------------------------------------------------
def test_3a_resume_with_other_settings_is_a_named_error(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "mc"
    assert cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--out", out).exit_code == 0
    for option in (["--precision", "single"], ["--exchange-period", "0.002"], ["--profile", "fast"]):
        res = cli("montecarlo", s, "--runs", "3", "--jobs", "1", "--out", out, "--resume", *option)
        assert res.exit_code == 2 and "holds another campaign" in res.stderr, (option, res.output)
        assert option[0].strip("-").replace("-", "_") in res.stderr, res.stderr
    assert results.load_results(out, "summary.json")["runs"] == 2


def test_3b_a_new_campaign_never_binds_the_run_records_of_an_older_one(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "mc"
    assert cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--vary-initial", "0.01", "--out", out).exit_code == 0
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["run_0.json", "run_1.json"]
    assert cli("montecarlo", s, "--runs", "1", "--jobs", "1", "--seed", "5", "--out", out).exit_code == 0
    summary = results.load_results(out, "summary.json")
    assert not [rel for rel in summary["outputs"] if rel.startswith("runs/")], summary["outputs"]
    assert not (out / "runs" / "run_0.json").exists()  # the older campaign's own files, unchanged, are removed


# ----------------------------------------------------------------------------------------------------------
# 4-6. the cache key, generate's swap window, a kill between two writes
# ----------------------------------------------------------------------------------------------------------
def test_4_a_fresh_cache_key_is_never_read_half_written(tmp_path):
    failures = 0  # the code before failed 34 and 6 of 150 (the window is timing-dependent): 300 tries
    for k in range(300):
        root = tmp_path / f"c{k}"
        root.mkdir(mode=0o700)
        barrier, keys = threading.Barrier(4), []

        def read(root=root, barrier=barrier, keys=keys):
            barrier.wait()
            try:
                keys.append(build_cache._secret(root))
            except BuildError:
                keys.append(None)

        threads = [threading.Thread(target=read) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        failures += None in keys or len(set(keys)) != 1
    assert failures == 0


def test_5_generate_keeps_files_written_during_its_plan_swap_window(tmp_path, monkeypatch):
    s, out = spec(tmp_path), tmp_path / "gen"
    assert cli("generate", s, "--out", out).exit_code == 0
    (out / "notes.txt").write_text("old notes")

    def another_program(name):
        if name == "generate:before-swap":
            (out / "late.txt").write_text("written during generate")
            (out / "data").mkdir()
            (out / "data" / "x.csv").write_text("1,2")
            tmp = out / ".notes.new"
            tmp.write_text("new notes")
            os.replace(tmp, out / "notes.txt")  # an editor's atomic save of a kept file

    monkeypatch.setattr(outputs, "HOOK", another_program)
    assert cli("generate", spec(tmp_path, SMALL.replace("bound: 0.5", "bound: 0.25"), "new.yaml"), "--out",
               out).exit_code == 0
    monkeypatch.setattr(outputs, "HOOK", None)
    assert (out / "late.txt").read_text() == "written during generate"
    assert (out / "data" / "x.csv").read_text() == "1,2"
    assert (out / "notes.txt").read_text() == "new notes"


def test_6_a_kill_between_the_npz_and_the_report_keeps_the_previous_run(tmp_path, cache):
    s, out = spec(tmp_path), tmp_path / "run"
    assert cli("simulate", s, "--out", out, "--seed", "1").exit_code == 0
    killed_at("results:before-record", tmp_path, "simulate", s, "--out", out, "--seed", "5", "--t-end", "0.9",
              env=cache)
    with pytest.raises(ResultMismatchError, match="previous complete run is kept"):
        load_trajectory(out)
    restored = results.restore_previous(out, "report.json")
    arrays, report = load_trajectory(out)
    assert restored["run_id"] == report["run_id"] and report["seed"] == 1 and arrays["t"].size == 101
    killed_at("atomic:before-replace:trajectory.npz", tmp_path, "simulate", s, "--out", out, "--seed", "6",
              env=cache)
    assert [p.name for p in out.iterdir() if ".tmp-" in p.name]  # what the kill left ...
    (out / ".notes.txt.tmp-4194304-deadbeef").write_text("another program's")  # named like one, not stlgen's
    assert cli("simulate", s, "--out", out, "--seed", "7").exit_code == 0
    left = [p.name for p in out.iterdir() if ".tmp-" in p.name]
    assert left == [".notes.txt.tmp-4194304-deadbeef"]  # ... the next writer cleans its own kind only
    assert load_trajectory(out)[1]["seed"] == 7


# ----------------------------------------------------------------------------------------------------------
# 7-11. named errors for numbers, special files, sizes, a full disk, exit codes and one-line messages
# ----------------------------------------------------------------------------------------------------------
def test_7_numbers_that_overflow_are_named_errors(tmp_path, cache):
    res = cli("design", spec(tmp_path, ESTIMATED.replace("floor: 0.05", "floor: 1e155")), "--no-certify-dt")
    assert res.exit_code == 2 and "NumericOverflowError" in res.stderr and "floor" in res.stderr, res.output
    slack = ESTIMATED.replace("floor: 0.05}}", "floor: 0.05}, initial_slack: 1e200}")
    res = cli("design", spec(tmp_path, slack, "slack.yaml"), "--dt-budget", "0.001")
    assert res.exit_code in (0, 1, 3), res.output
    s, out = spec(tmp_path), tmp_path / "run"
    res = cli("simulate", s, "--out", out, "--exchange-period", "nan")
    assert res.exit_code == 2 and "--exchange-period must be finite" in res.stderr, res.output
    mc = tmp_path / "mc"
    assert cli("montecarlo", s, "--runs", "1", "--jobs", "1", "--out", mc).exit_code == 0
    (mc / "campaign.json").write_text("[1, 2]")
    res = cli("montecarlo", s, "--runs", "2", "--jobs", "1", "--out", mc, "--resume")
    assert res.exit_code == 2 and "campaign.json is not a campaign record" in res.stderr, res.output


def test_8_special_files_are_refused_at_once(tmp_path, cache):
    fifo = tmp_path / "spec.fifo"
    os.mkfifo(fifo)
    proc = run("check", fifo, timeout=30)
    assert proc.returncode == 2 and "is a FIFO, not a regular file" in proc.stderr, proc.stderr
    s, out = spec(tmp_path), tmp_path / "run"
    assert cli("simulate", s, "--out", out).exit_code == 0
    (out / "trajectory.npz").unlink()
    (out / "trajectory.npz").symlink_to("/dev/zero")
    probe = "import sys; from stlgen.files.result_set import load_results; load_results(sys.argv[1], 'report.json')"
    proc = subprocess.run([sys.executable, "-c", probe, str(out)], capture_output=True, text=True, cwd=ROOT,
                          timeout=30, env={**os.environ, "PYTHONPATH": str(ROOT)}, preexec_fn=_limits(2**31))
    assert proc.returncode == 1 and "symbolic link: refused" in proc.stderr, proc.stderr
    mc = tmp_path / "mc"
    assert cli("montecarlo", s, "--runs", "1", "--jobs", "1", "--out", mc).exit_code == 0
    (mc / "runs.csv").unlink()
    (mc / "runs.csv").symlink_to("/dev/zero")
    proc = run("montecarlo", s, "--runs", "2", "--jobs", "1", "--out", mc, "--resume", env=cache, timeout=60,
               memory=2**31)
    assert proc.returncode == 2 and "runs.csv" in proc.stderr and "MemoryError" not in proc.stderr, proc.stderr


def test_9_sizes_are_bounded_before_anything_is_allocated(tmp_path, cache):
    s = spec(tmp_path)
    for args, words in ((("montecarlo", s, "--runs", "1000000000", "--out", tmp_path / "mc"), "--runs"),
                        (("scenario", "chain", "--agents", "10000000", "--out", tmp_path / "a.yaml"), "--agents"),
                        (("scenario", "chain", "--agents", "100000", "--out", tmp_path / "b.yaml"), "--agents")):
        start = time.perf_counter()
        proc = run(*args, env=cache, timeout=60, memory=2**31)
        assert proc.returncode == 2 and "LimitError" in proc.stderr and words in proc.stderr, proc.stderr
        assert time.perf_counter() - start < 30
    assert not (tmp_path / "b.yaml").exists() and not (tmp_path / "mc").exists()
    held = SMALL.replace("seed: 1}", "seed: 1, hold: 1e-320}")  # knots: t_end / hold hold intervals
    for kind in ("uniform", "uniform_interpolated"):
        res = cli("simulate", spec(tmp_path, held.replace("kind: uniform", f"kind: {kind}"), "held.yaml"), "--out",
                  tmp_path / "held")
        assert res.exit_code == 2 and "LimitError: disturbance: hold = " in res.stderr, res.output
        assert "hold intervals" in res.stderr


@pytest.fixture
def full_disk(tmp_path):
    """A 1 MiB tmpfs, filled up (root only: skipped with a message where mounting is not permitted)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or 'not root'}): the full-disk test needs it")
    try:
        fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
        with contextlib.suppress(OSError):
            while os.write(fd, b"\0" * 4096):
                pass
        os.close(fd)
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_10_a_full_disk_names_the_path(tmp_path, cache, full_disk):
    s = spec(tmp_path)
    for args, where in ((("montecarlo", s, "--runs", "1", "--jobs", "1", "--out", full_disk / "mc"), "mc"),
                        (("design", s, "--no-certify-dt", "--plot", full_disk / "plots"), "plots"),
                        (("demo", "--spec", s, "--out", full_disk / "demo"), "demo")):
        res = cli(*args)
        assert res.exit_code == 2, res.output
        line = res.stderr.strip().splitlines()[-1]
        assert "No space left on device" in line and str(full_disk / where) in line, line


def _big_initial_state(tmp_path) -> Path:
    return spec(tmp_path, SMALL.replace("initial_state: [3, 0]", "initial_state: [1e10, 0]"), "stiff.yaml")


def documented_exit_codes() -> dict[str, set[int]]:
    """The README's command table: command -> the exit codes its row lists."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text[text.index("## Command line"):text.index("## Step size")]
    codes = {}
    for line in table.replace("\\|", "/").splitlines():
        m = re.match(r"\| `stlgen (\w+)[^|]*\|[^|]*\| ([^|]+) \|$", line)
        if m:
            codes[m.group(1)] = {int(c) for c in re.findall(r"\b([0-4])\b", m.group(2))}
    return codes


def test_11a_a_failed_dt_search_exits_with_its_documented_code(tmp_path, cache):
    res = cli("design", _big_initial_state(tmp_path))
    assert res.exit_code == 1 and "no step size was seen to hold" in res.stdout, res.output
    assert 1 in documented_exit_codes()["design"]


def test_11b_no_override_is_named_when_none_was_given(tmp_path, cache):
    res = cli("design", _big_initial_state(tmp_path))
    assert "override" not in res.output and "too stiff for a fixed-step run" in res.output, res.output


def test_11c_ids_with_line_separators_keep_errors_on_one_line(tmp_path):
    for sep in ("\\u2028", "\\u2029", "\\x85", "\\x1c", "\\r"):  # YAML escapes of line separators
        text = SMALL.replace("{id: b,", f'{{id: "a{sep}b", model: integ, initial_state: [5, 5]}}\n  - {{id: b,')
        res = cli("check", spec(tmp_path, text.replace("x[b] - x[a]", "x[b] - x[zz]")))
        errors = [line for line in res.stderr.splitlines() if not line.startswith("stlgen: ")]
        assert res.exit_code == 2 and len(errors) == 1 and "a\\u" in errors[0], repr(res.stderr)


# ----------------------------------------------------------------------------------------------------------
# the CLI fuzz: every command, every option, hostile values, specs and output folders
# ----------------------------------------------------------------------------------------------------------
# an assumption of the paper fails (b's task needs a's state, and nothing links them): demo stops early
UNLINKED = SMALL.replace("communication: [[a, b]]", "communication: []")


def make_hostile(base: Path) -> dict[str, Path]:
    """Paths no command may hang on, follow out, or fail on with an internal error; (re)made before each case,
    since a case may legitimately replace one (``scenario --out LINK`` replaces the link, not its target)."""
    import shutil

    for name in ("fifo", "loop", "zero", "file.bin", "folder", "planted"):
        p = base / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif os.path.lexists(p):
            p.unlink()
    os.mkfifo(base / "fifo")
    (base / "loop").symlink_to(base / "loop")
    (base / "zero").symlink_to("/dev/zero")  # never the device itself: a bug would write into /dev
    (base / "file.bin").write_bytes(bytes(range(256)) * 4)
    (base / "folder").mkdir()
    planted = base / "planted"
    planted.mkdir()
    (planted / "figs").symlink_to(base / "folder")
    (planted / "report.json").write_text('{"record_kind": "simulate", "run_id": "x", "owned": ["figs/f"]}')
    (planted / "summary.json").write_text("[]")
    (planted / "campaign.json").write_text("[1]")
    (planted / "runs.csv").symlink_to("/dev/zero")
    return {"fifo": base / "fifo", "zero": base / "zero", "loop": base / "loop", "file": base / "file.bin",
            "folder": base / "folder", "planted": planted, "u2028": base / "a\u2028b",
            "spec": spec(base), "unlinked": spec(base, UNLINKED, "unlinked.yaml")}


@pytest.fixture
def hostile(tmp_path):
    base = tmp_path / "hostile"
    base.mkdir()
    return base


def _values(param, paths) -> list[str]:
    """Hostile values for one parameter, by its type."""
    import click

    t = param.type
    if isinstance(param, click.Option) and param.is_flag:
        return []
    if isinstance(t, click.Choice):
        return ["zz"]
    if isinstance(t, click.types.IntParamType):
        return ["-1", "99999999999999999999999"]
    if isinstance(t, click.types.FloatParamType) or t.name == "DT|auto":
        return ["nan", "-1", "1e308"]
    if isinstance(t, click.Path):  # output folders: special files, links, a planted folder (one valid run)
        return [str(paths[k]) for k in ("fifo", "zero", "loop", "file", "planted")]
    return ["", "tcp://127.0.0.1:9"]


#: flags that start long work, given with a hostile companion (the flag is parsed and checked, the work refused)
EXPENSIVE = {"--worst-case": {"--bound": "nan"}, "--certify-dt": {"--dt-budget": "nan"}}


def _base(command: str, paths, out: Path) -> dict:
    """Cheap valid arguments of each command (positional first, then options)."""
    s = str(paths["spec"])
    return {"check": {0: s}, "design": {0: s, "--no-certify-dt": None}, "generate": {0: s, "--out": out,
            "--no-resources": None}, "build": {0: s}, "simulate": {0: s, "--out": out, "--t-end": "0.1"},
            "demo": {"--spec": str(paths["unlinked"]), "--out": out},
            "montecarlo": {0: s, "--runs": "1", "--jobs": "1", "--out": out, "--t-end": "0.1"},
            "scenario": {0: "chain", "--agents": "3", "--out": out / "s.yaml"}}[command]


def _argv(command: str, args: dict) -> list[str]:
    pos = [str(v) for k, v in sorted((k, v) for k, v in args.items() if isinstance(k, int))]
    opts = [x for k, v in args.items() if isinstance(k, str) for x in ([k] if v is None else [k, str(v)])]
    return [command, *pos, *opts]


def _check(command: str, argv: list[str], documented: dict[str, set[int]], base: Path):
    make_hostile(base)
    res = cli(*argv)
    assert res.exit_code in documented[command], (argv, res.exit_code, res.output)
    for line in res.stderr.splitlines():
        assert line.isprintable(), (argv, line)
    return res.exit_code


def _cases(paths, tmp_path):
    """(command, argv) with one parameter of one command hostile, for every parameter of every command."""
    import click

    for name, command in sorted(main.commands.items()):
        for k, param in enumerate(command.params):
            if param.name == "help":
                continue
            args = dict(_base(name, paths, tmp_path / f"{name}-{k}"))
            if isinstance(param, click.Argument):  # SPEC: special files, a folder, a name with a line separator
                values, key = (_values(param, paths) if name == "scenario" else
                               [str(paths[x]) for x in ("fifo", "zero", "loop", "file", "folder", "u2028")]), 0
            else:
                key = param.opts[0]
                values = _values(param, paths)
                if isinstance(param, click.Option) and param.is_flag:
                    for flag in param.opts[:1] + param.secondary_opts[:1]:
                        yield name, _argv(name, {**args, flag: None, **EXPENSIVE.get(flag, {})})
                    continue
            for v in values:
                yield name, _argv(name, {**args, key: v})


def test_cli_fuzz_reaches_every_command_and_option(tmp_path, cache, hostile):
    documented = documented_exit_codes()
    assert set(documented) == set(main.commands), documented
    reached: dict[str, set[str]] = {}
    for name, argv in _cases(make_hostile(hostile), tmp_path):
        _check(name, argv, documented, hostile)
        reached.setdefault(name, set()).update(a for a in argv if a.startswith("--"))
    for name, command in main.commands.items():  # every option was given a hostile value at least once
        options = {p.opts[0] for p in command.params if p.param_type_name == "option" and p.name != "help"}
        assert options <= reached.get(name, set()), (name, options - reached.get(name, set()))


def test_cli_fuzz_random_combinations(tmp_path, cache, hostile):
    import click
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    documented = documented_exit_codes()
    names = sorted(main.commands)
    counter = iter(range(10**6))
    paths = make_hostile(hostile)

    @settings(max_examples=12, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(names), st.data())
    def one(name, data):
        command = main.commands[name]
        args = dict(_base(name, paths, tmp_path / f"r{next(counter)}"))
        options = [p for p in command.params if isinstance(p, click.Option) and p.name != "help"]
        for param in data.draw(st.lists(st.sampled_from(options), min_size=1, max_size=3, unique_by=id)):
            values = _values(param, paths)
            args[param.opts[0]] = data.draw(st.sampled_from(values)) if values else None
            args.update(EXPENSIVE.get(param.opts[0], {}))
        _check(name, _argv(name, args), documented, hostile)

    one()
