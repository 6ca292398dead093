"""The README as a user runs it: every Python block runs as written and prints what its comments say, every YAML
block is a spec that loads and designs, every command it mentions exists with the options it shows, the compile
flags it lists are the ones the build uses, and every file it or docs/ link to is in the repository."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys

import click
import pytest
from support.problems import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")


def blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README, re.S | re.M)


def expected_outputs(code: str) -> list[str]:
    """What a block says it prints: ``print(...)  # text`` and a comment line right after a ``print(...)`` line."""
    out, lines = [], code.splitlines()
    for k, line in enumerate(lines):
        if not line.startswith("print("):
            continue
        inline = re.search(r"\)\s+#\s*(.+)$", line)
        if inline:
            out.append(inline.group(1).strip())
        elif k + 1 < len(lines) and lines[k + 1].startswith("# "):
            out.append(lines[k + 1][2:].strip())
    return out


def test_the_readme_has_the_blocks_these_tests_run():
    assert len(blocks("python")) >= 1 and len(blocks("yaml")) >= 1 and len(blocks("sh")) >= 2


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_blocks_run_as_written(index, tmp_path):
    code = blocks("python")[index]
    script = tmp_path / "block.py"
    script.write_text(code, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("STLGEN_CACHE", str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    printed = [line.strip() for line in proc.stdout.splitlines()]
    for expected in expected_outputs(code):
        assert expected in printed, (expected, printed)


def test_the_api_example_runs_to_satisfaction():
    (code,) = [b for b in blocks("python") if "stl.predicate(" in b]
    assert expected_outputs(code)[-1] == "True"  # the block's last print says every task is satisfied
    assert ">= 0" in expected_outputs(code)[0]    # and its general predicate prints with its comparison


@pytest.mark.parametrize("index", range(len(blocks("yaml"))))
def test_yaml_blocks_are_specs_that_load_and_design(index):
    from stlgen.analysis.graphs import analyse, require_assumptions
    from stlgen.design.assembly import design
    from stlgen.spec.reader import load_spec_text

    problem = load_spec_text(blocks("yaml")[index], filename=f"README.md yaml block {index}")
    an = analyse(problem)
    require_assumptions(an)
    d = design(problem, an, strict=True)
    assert all(c.holds is not False for c in d.assumptions)


def _cli_commands():
    from stlgen.cli import main

    return main.commands


def _mentions():
    """(command, options) for every ``stlgen COMMAND ...`` the README mentions, in code spans and blocks."""
    spans = re.findall(r"`([^`\n]+)`", README) + [line for b in blocks("sh") for line in b.splitlines()]
    out = []
    for text in spans:
        text = text.replace("\\|", "/")  # an escaped | inside a table cell: c\|reference
        for m in re.finditer(r"(?:python3 -m )?\bstlgen ([a-z][a-z-]*)((?: [^|;&]*)?)", text):
            out.append((m.group(1), re.findall(r"--[a-z][a-z-]*", m.group(2))))
    return out


def test_every_command_the_readme_mentions_exists_with_its_options():
    commands = _cli_commands()
    mentions = _mentions()
    assert {c for c, _ in mentions} >= {"check", "design", "generate", "build", "simulate", "demo", "montecarlo",
                                        "scenario"}
    for command, options in mentions:
        assert command in commands, f"README mentions `stlgen {command}`, which is no command"
        known = {"--help"}
        for param in commands[command].params:
            if isinstance(param, click.Option):
                known.update(param.opts + param.secondary_opts)
        for opt in options:
            assert opt in known, f"README shows `stlgen {command} {opt}`, which {command} does not take"


def test_shell_blocks_name_files_and_extras_that_exist():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for block in blocks("sh"):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            for command in filter(None, (c.strip() for c in line.split("&&"))):
                words = shlex.split(command)
                if words[:2] == ["python3", "-m"] and words[2] == "pip":
                    for target in words[4:]:
                        extra = re.fullmatch(r"\.\[(\w+)\]", target)
                        assert target == "." or (extra and extra.group(1) in extras), command
                elif words[0] == "python3" and words[1].endswith(".py"):
                    assert (ROOT / words[1]).is_file(), command
                elif words[:3] == ["python3", "-m", "stlgen"]:
                    assert words[3] in _cli_commands(), command


def test_the_build_profiles_line_lists_the_flags_the_build_uses():
    from stlgen.codegen.flags import FAST_FLAGS, STRICT_FLAGS

    (line,) = [p for p in README.split("\n\n") if p.startswith("Build profiles:")]
    strict, fast = line.split("`fast`", 1)
    assert re.findall(r"`(-[^`]+)`", strict)[0].split() == list(STRICT_FLAGS)
    assert re.findall(r"`(-[^`]+)`", fast)[0].split() == list(FAST_FLAGS)


def test_links_point_into_the_repository():
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s#]+)\)", doc.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            assert (doc.parent / target).exists(), f"{doc.name} links to {target}, which does not exist"


def test_the_repository_stands_on_its_own():
    """No file points outside the repository (to notes a clone does not have)."""
    outside = re.compile("|".join([r"DESIGN" + r"\.md", r"STYLE" + r"\.md", r"\.\./" + "shared", "/work/" + "shared"]))
    found = []
    for folder in ("stlgen", "tests", "docs", "examples", "benchmarks", "templates", "generated"):
        for path in sorted((ROOT / folder).rglob("*")):
            if path.is_file() and path.suffix in {".py", ".md", ".yaml", ".json", ".j2", ".c", ".h", ".lark", ".txt"}:
                for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
                    if outside.search(line):
                        found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    for name in ("README.md", "pyproject.toml"):
        found += [f"{name}: {line}" for line in (ROOT / name).read_text().splitlines() if outside.search(line)]
    assert not found, "\n".join(found)


def test_the_api_example_counterexample_is_refused_as_the_readme_says(tmp_path):
    """The README's note: with 4 - xa[0]^2 - 0.1 ||xa - xc||^2 the design is refused by Assumption 8 (it used to be
    accepted, and the run left agent a's funnel at t = 1.33)."""
    (code,) = [b for b in blocks("python") if "stl.predicate(" in b]
    assert "`4 - xa[0]^2 - 0.1 ||xa - xc||^2` instead" in README and "refuses the design (Assumption 8" in README
    changed = code.replace("9 - xa[0]**2 - 0.05 * ca.sumsqr", "4 - xa[0]**2 - 0.1 * ca.sumsqr")
    assert changed != code
    script = tmp_path / "counterexample.py"
    script.write_text(changed, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("STLGEN_CACHE", str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode != 0
    assert "AssumptionError: Assumption 8: task of agent a" in proc.stderr
