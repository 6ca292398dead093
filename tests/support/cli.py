"""What the CLI tests of faults and reliability share: a build cache of their own, set in the environment for the
CLI's subprocesses and in-process calls, and the CLI run in this process with its output checked."""
from __future__ import annotations

import os

from click.testing import CliRunner

from stlgen.cli import main

#: two integrators, a ball task and a relative F task, heard by each other: the faults' and reliability tests' spec
SMALL = """\
name: small
models:
  integ: {state: [p1, p2], input: 2, f: ["0", "0"], g: [["1", "0"], ["0", "1"]]}
agents:
  - {id: a, model: integ, initial_state: [0, 0], task: "G[0.5,1]( norm(x[a] - [1, 1]) <= 2 )"}
  - {id: b, model: integ, initial_state: [3, 0], task: "F[0.5,1]( norm(x[b] - x[a])^2 <= 20 )"}
communication: [[a, b]]
disturbance: {kind: uniform, bound: 0.5, seed: 1}
simulation: {t_end: 1, dt: 1.0e-3, save_every: 10}
"""


def cache_in_environment(tmp_path_factory):
    """A fresh STLGEN_CACHE for one test module (a generator for a module-scoped fixture); the old value comes
    back afterwards. Yields the environment entry to pass to subprocesses."""
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("STLGEN_CACHE")
    os.environ["STLGEN_CACHE"] = str(path)
    yield {"STLGEN_CACHE": str(path)}
    if old is None:
        os.environ.pop("STLGEN_CACHE", None)
    else:
        os.environ["STLGEN_CACHE"] = old


def cli(*args):
    """The CLI in this process; a crash (anything but an exit), a traceback or an internal error fails the test."""
    res = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=True)
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exc_info
    assert "Traceback" not in res.output and "internal error" not in res.output, res.output
    return res
