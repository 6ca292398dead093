"""Monte Carlo on a dask.distributed cluster: connect within a timeout, check every worker before any work is sent,
then run recomputable chunks of runs.

:func:`connect` fails with a named :class:`ClusterError` (CLI exit code 2) when the scheduler cannot be reached
within ``timeout`` seconds, has no worker, or a worker runs another stlgen, CasADi, cffi, numpy or Python ABI than
this process (each offending worker is named), and with a :class:`~stlgen.errors.BuildError` (exit code 4) naming
every worker whose C compiler does not work or differs from this machine's.

What ``--scheduler`` sends (:func:`dask_executor`): one task holding the pickled :class:`~stlgen.montecarlo.worker.Job`
(the spec's text and the generated C sources, as bytes: any worker can hold it, and the scheduler can recompute it
when the workers holding it are lost), and one task per chunk of runs naming that job, the run numbers and their
seeds. Nothing is ``scatter``-ed, so losing any or all workers only delays the campaign: the scheduler re-runs the
lost tasks on the workers that come back. Each worker process unpickles the job, checks itself against this
process once, and builds the module once into its own cache (:func:`stlgen.build.cache.cache_root` on that machine).
Finished chunks are gathered in batches and released at once, so a later worker loss never recomputes them.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
import pickle
import subprocess
import sys
import tempfile
import threading
import uuid
from pathlib import Path

from stlgen import __version__
from stlgen.build import compile as build
from stlgen.errors import BuildError, SimulationError, StlgenError
from stlgen.montecarlo.worker import run_chunk

__all__ = ["ClusterError", "connect", "dask_executor", "worker_chunk", "worker_report"]


class ClusterError(SimulationError):
    """The cluster cannot run the campaign: scheduler unreachable, no workers, an incompatible worker (exit 2)."""


# ----------------------------------------------------------------------------------------------------------
# What must agree between this process and every worker
# ----------------------------------------------------------------------------------------------------------
def _source_digest() -> str:
    """SHA-256 of stlgen's own files (modules, grammar, templates): two trees that differ may give other rows."""
    here = Path(__file__).resolve().parents[1]  # the stlgen package
    templates = here / "templates" if (here / "templates").is_dir() else here.parent / "templates"  # a checkout
    files = sorted([*here.rglob("*.py"), *here.rglob("*.lark"), *templates.glob("*.j2")])
    h = hashlib.sha256()
    for p in files:
        name = p.relative_to(here if here in p.parents else templates.parent).as_posix()
        h.update(name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def environment() -> dict:
    import casadi
    import cffi
    import numpy

    return {"stlgen": __version__, "stlgen sources": _source_digest(), "python": sys.implementation.cache_tag,
            "casadi": casadi.__version__,  # type: ignore[attr-defined]  # at run time; casadi's stubs omit it
            "cffi": cffi.__version__, "numpy": numpy.__version__}


def _compiler() -> tuple[str | None, str | None]:
    """(version line, None) when the C compiler compiles a test file here, else (None, what went wrong)."""
    cc = build._compiler()
    try:
        version = build.compiler_version(cc)
        with tempfile.TemporaryDirectory(prefix="stlgen-cc-") as tmp:
            (Path(tmp) / "probe.c").write_text("double stlgen_probe(double x) { return 2.0 * x; }\n")
            proc = subprocess.run([cc, "-c", "probe.c", "-o", "probe.o"], cwd=tmp, capture_output=True, text=True,
                                  timeout=60)
        if proc.returncode != 0:
            return None, f"{cc} cannot compile a test file: {(proc.stderr or proc.stdout).strip()[:300]}"
        return version, None
    except (BuildError, OSError, subprocess.SubprocessError) as exc:
        return None, str(exc)


def worker_report() -> dict:
    """This process's :func:`environment` and compiler (run on every worker by :func:`connect`)."""
    version, error = _compiler()
    return {**environment(), "compiler": version, "compiler error": error}


_PROBE = "__import__('stlgen.montecarlo.cluster', fromlist=['worker_report']).worker_report()"


def _differences(report: dict, expected: dict) -> tuple[list[str], str | None]:
    """(what differs from this process, the compiler problem) of one worker's report."""
    diffs = [f"{k} {report.get(k)} there, {v} here" for k, v in expected.items()
             if k not in ("compiler", "compiler error") and report.get(k) != v]
    if report.get("compiler error"):
        return diffs, report["compiler error"]
    if expected.get("compiler") and report.get("compiler") != expected["compiler"]:
        return diffs, f"compiler {report.get('compiler')!r} there, {expected['compiler']!r} here"
    return diffs, None


def _check_workers(client, reports: dict, expected: dict) -> None:
    problems, compilers = [], []
    for address, report in sorted(reports.items()):
        if isinstance(report, BaseException):
            problems.append(f"{address}: cannot run stlgen ({type(report).__name__}: {report})")
            continue
        diffs, compiler = _differences(report, expected)
        if diffs:
            problems.append(f"{address}: " + "; ".join(diffs))
        if compiler:
            compilers.append(f"{address}: {compiler}")
    if problems:
        raise ClusterError(f"{len(problems)} of {len(reports)} dask workers are not compatible with this stlgen "
                           "(install the same versions on every worker): " + " | ".join(problems + compilers))
    if compilers:
        raise BuildError(f"{len(compilers)} of {len(reports)} dask workers cannot build the simulation: "
                         + " | ".join(compilers))


@functools.lru_cache(maxsize=1)
def _expected() -> dict:
    version, _ = _compiler()
    return {**environment(), "compiler": version}


def connect(scheduler, *, timeout: float = 2.0):
    """A Client of ``scheduler`` (an address, a cluster object or a Client) whose workers all passed the checks."""
    try:
        from distributed import Client
    except ImportError as exc:

        raise DaskMissingError("dask.distributed is not installed: pip install 'stlgen[dask]'") from exc
    if isinstance(scheduler, Client):
        client, own = scheduler, False
    else:
        address = getattr(scheduler, "scheduler_address", scheduler)
        try:
            client, own = Client(address, timeout=timeout, set_as_default=False), True
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f"cannot reach the dask scheduler at {address!r} within {timeout:g} s "
                               f"({type(exc).__name__}: {exc}); is `dask scheduler` running there? "
                               "(raise --connect-timeout for a slow network)") from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            raise ClusterError(f"the dask scheduler at {client.scheduler.address} has no workers (waited "
                               f"{timeout:g} s); start one with `dask worker {client.scheduler.address}`") from None
        _check_workers(client, client.run(eval, _PROBE, on_error="return"), _expected())
    except BaseException:
        if own:
            client.close()
        raise
    return client


# ----------------------------------------------------------------------------------------------------------
# Worker side
# ----------------------------------------------------------------------------------------------------------
class WorkerFailure(Exception):
    """A chunk's set-up failed on a worker (pickles by value: the driver turns it into a named error)."""

    def __init__(self, worker: str, kind: str, message: str):
        super().__init__(worker, kind, message)
        self.worker, self.kind, self.message = worker, kind, message

    def as_error(self) -> StlgenError:
        if self.kind == "BuildError":
            return BuildError(f"on dask worker {self.worker}: {self.message}")
        if self.kind == "ClusterError":
            return ClusterError(f"on dask worker {self.worker}: {self.message}")
        return ClusterError(f"on dask worker {self.worker}: {self.kind}: {self.message}")


_JOBS: dict[str, object] = {}
_JOBS_LOCK = threading.Lock()


def _job(blob: bytes, digest: str, expected: dict, worker: str):
    """The campaign's Job, unpickled and this worker checked once per process."""
    with _JOBS_LOCK:
        job = _JOBS.get(digest)
        if job is None:
            diffs, compiler = _differences(worker_report(), expected)
            if diffs:
                raise ClusterError("not compatible with the driver: " + "; ".join(diffs))
            if compiler:
                raise BuildError(compiler)
            job = _JOBS[digest] = pickle.loads(blob)
    return job


def worker_chunk(runs, seeds, *, job: bytes, digest: str, expected: dict) -> tuple[str, list[dict]]:
    """One chunk on a dask worker: ``(worker address, rows)``."""
    from distributed import get_worker


    address = get_worker().address
    try:
        return address, run_chunk(_job(job, digest, expected, address), runs, seeds)
    except StlgenError as exc:
        raise WorkerFailure(address, type(exc).__name__, str(exc)) from None


# ----------------------------------------------------------------------------------------------------------
# Driver side
# ----------------------------------------------------------------------------------------------------------
def _erred_on(client, key: str) -> str:
    def find(dask_scheduler, key):
        ts = dask_scheduler.tasks.get(key)
        return sorted(getattr(ts, "erred_on", None) or ()) if ts is not None else []

    try:
        return ", ".join(client.run_on_scheduler(find, key=key)) or "an unknown worker"
    except Exception:  # the scheduler is the place to ask; without it the worker stays unnamed
        return "an unknown worker"


class _Dask:
    def __init__(self, client, job):
        from distributed import as_completed

        self.client, self.chunks = client, 0
        self.slots = max(1, sum(client.nthreads().values()))
        self.campaign = uuid.uuid4().hex[:8]   # keys unique per campaign: a long-lived cluster may serve several
        self.digest, self.expected = job.digest, _expected()
        self.job = client.submit(bytes, pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL), pure=False,
                                 key=f"stlgen-{self.campaign}-job")
        self.done, self.runs = as_completed(loop=client.loop), {}

    def submit(self, chunks):
        keys = [f"stlgen-{self.campaign}-runs-{runs[0]}-{len(runs)}" for runs, _ in chunks]
        futures = self.client.map(worker_chunk, [r for r, _ in chunks], [s for _, s in chunks], key=keys, pure=False,
                                  job=self.job, digest=self.digest, expected=self.expected)
        self.runs.update({f.key: runs for f, (runs, _) in zip(futures, chunks, strict=True)})
        self.done.update(futures)
        self.chunks += len(chunks)

    def next_batch(self):
        batch = self.done.next_batch(block=True)
        for f in batch:
            if f.status == "error":
                self._raise(f)
        try:
            results = self.client.gather(batch)
        except Exception as exc:  # cancelled or lost by the scheduler (a scheduler restart forgets every task)
            raise ClusterError(f"the dask scheduler lost results ({type(exc).__name__}: {exc}); the finished "
                               "runs are kept in runs.csv, `--resume` continues") from None
        for f in batch:
            del self.runs[f.key]
        return results

    def _raise(self, future):
        from distributed.scheduler import KilledWorker

        exc, runs = future.exception(), self.runs[future.key]
        if isinstance(exc, WorkerFailure):
            raise exc.as_error() from None
        if isinstance(exc, KilledWorker):
            raise ClusterError(f"runs {runs[0]}..{runs[-1]} were running on dask workers that died each time "
                               "(a run may crash its worker: replay one with `stlgen simulate SPEC --seed`); "
                               "the finished runs are kept, `--resume` continues") from None
        raise ClusterError(f"runs {runs[0]}..{runs[-1]} failed on dask worker {_erred_on(self.client, future.key)}: "
                           f"{type(exc).__name__}: {exc} (does that worker have stlgen installed?)") from None

    def close(self):
        try:
            self.client.cancel([*self.done.futures, self.job])
        except Exception:  # the scheduler may be gone already; nothing is left to cancel then
            pass
        self.done.clear()
        self.runs.clear()
        self.job = None


def dask_executor(client, job) -> _Dask:
    """An executor (:class:`stlgen.montecarlo.campaign.Executor`) that runs chunks on the cluster behind ``client``."""
    return _Dask(client, job)


class DaskMissingError(SimulationError, ImportError):
    """``scheduler`` was given but dask.distributed is not installed."""


# ----------------------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------------------
def _require_dask():
    if importlib.util.find_spec("distributed") is None:
        raise DaskMissingError(
            "a dask scheduler was given but dask.distributed is not installed: pip install 'stlgen[dask]' "
            "(or pip install 'dask[distributed]')")
