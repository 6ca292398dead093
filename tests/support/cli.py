"""What the CLI tests of faults and reliability share: a build cache of their own, set in the environment for the
CLI's subprocesses and in-process calls, and the CLI run in this process with its output checked."""
from __future__ import annotations

import os

from click.testing import CliRunner

from stlgen.cli import main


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
