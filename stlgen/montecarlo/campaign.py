"""How a Monte Carlo campaign is cut into chunks of runs and run on an executor, with a progress bar.

:func:`execute` sends a first wave of short chunks (one per slot: each worker builds its module once and
measures a warm run), then keeps two chunks per slot submitted, each sized from the run times measured so far
(:func:`chunk_size`: about :data:`TASK_SECONDS` of work per chunk, and at least four chunks per slot for what
remains, so chunks shrink towards the end of the campaign and it stays balanced, down to
:data:`MIN_TASK_SECONDS`). Results come back in batches of finished chunks and are handed to the caller as they
arrive. An executor is local (this process, or a pool of processes) or a dask.distributed cluster
(:mod:`stlgen.montecarlo.cluster`); both run :func:`stlgen.montecarlo.worker.run_chunk`.
"""
from __future__ import annotations

import math
import os
import statistics
import sys
from collections import Counter, deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Callable, Protocol, Sequence

from stlgen.montecarlo.worker import BATCH, run_chunk

__all__ = ["Executor", "Progress", "chunk_size", "execute", "local_executor"]

TASK_SECONDS = 2.0   # work per chunk: long against the per-task cost of a scheduler, short against a lost worker
MIN_TASK_SECONDS = 0.5  # the smallest chunk, in work, once the run time is known
MAX_CHUNK = 10_000
FIRST_CHUNK = 2      # runs per chunk of the first wave (when there are enough runs)
#: ... with one slot: nothing to spread, so a whole batch (worker.BATCH runs share one C call; a first chunk of 32
#: cost the case study's campaign of 128 runs 0.15 ms per run against one call of 128, docs/performance.md)
FIRST_CHUNK_ONE_SLOT = BATCH

Chunk = tuple[list[int], list[int]]  # run numbers, their seeds


class Executor(Protocol):
    slots: int     # chunks that run at once
    chunks: int    # chunks submitted so far

    def submit(self, chunks: Sequence[Chunk]) -> None: ...

    def next_batch(self) -> list[tuple[str, list[dict]]]:
        """Block until at least one chunk is done; return (worker name, rows) of every finished chunk."""

    def close(self) -> None: ...


def chunk_size(run_seconds: float, remaining: int, slots: int) -> int:
    """Runs per chunk: about TASK_SECONDS of work, but (with more than one slot) at least four chunks per slot for
    what remains, and never under MIN_TASK_SECONDS of work (each chunk costs the driver a few milliseconds). One
    slot has nothing to balance: its chunks stay at TASK_SECONDS, so its batches stay large (a batch's runs share
    one C call: docs/performance.md)."""
    run_seconds = max(run_seconds, 1e-6)
    if slots <= 1:
        return int(max(1, min(TASK_SECONDS / run_seconds, MAX_CHUNK)))
    by_balance = max(math.ceil(remaining / (4 * slots)), MIN_TASK_SECONDS / run_seconds)
    return int(max(1, min(TASK_SECONDS / run_seconds, by_balance, MAX_CHUNK)))


def execute(executor: Executor, pending: Sequence[tuple[int, int]], size: int | None,
            on_batch: Callable[[str, list[dict]], None]) -> None:
    """Run the ``(run, seed)`` pairs ``pending`` on ``executor`` in chunks of ``size`` runs (None: from the measured
    run time), keeping ``2 x slots`` chunks submitted so no slot waits for the driver."""
    todo = deque(pending)
    warm: deque[float] = deque(maxlen=256)   # run times, without the first run of each chunk (imports, caches)

    def take(n: int) -> Chunk:
        pairs = [todo.popleft() for _ in range(min(n, len(todo)))]
        return [k for k, _ in pairs], [s for _, s in pairs]

    if size is None and executor.slots == 1:   # one slot: a first chunk large enough to batch well
        per = min(FIRST_CHUNK_ONE_SLOT, len(todo))
        first = [take(per)]
    elif size is None:
        per = FIRST_CHUNK if len(todo) >= 4 * FIRST_CHUNK * executor.slots else 1
        first = [take(per) for _ in range(executor.slots) if todo]
    else:
        first = [take(size) for _ in range(2 * executor.slots) if todo]
    if not first:
        return
    executor.submit(first)
    outstanding = len(first)
    while outstanding:
        batch = executor.next_batch()
        outstanding -= len(batch)
        for worker, rows in batch:
            on_batch(worker, rows)
            warm.extend(r["wall_time_s"] for r in (rows[1:] or rows))
        more: list[Chunk] = []
        while todo and outstanding + len(more) < 2 * executor.slots:
            n = size or chunk_size(statistics.median(warm), len(todo), executor.slots)
            more.append(take(n))
        if more:
            executor.submit(more)
            outstanding += len(more)


# ----------------------------------------------------------------------------------------------------------
# Local executors
# ----------------------------------------------------------------------------------------------------------
_JOB = None


def _init(job) -> None:
    global _JOB
    _JOB = job


def _local_chunk(runs, seeds) -> tuple[str, list[dict]]:

    if _JOB is None:
        raise RuntimeError("a local worker ran a chunk before its initializer set the job")
    return f"pid {os.getpid()}", run_chunk(_JOB, runs, seeds)


class _InProcess:
    """Chunks run one after the other in this process (``jobs=1``)."""

    slots = 1

    def __init__(self, job):
        self.job, self.queue, self.chunks = job, [], 0

    def submit(self, chunks):
        self.queue.extend(chunks)
        self.chunks += len(chunks)

    def next_batch(self):

        runs, seeds = self.queue.pop(0)
        return [(f"pid {os.getpid()}", run_chunk(self.job, runs, seeds))]

    def close(self):
        self.queue.clear()


class _Pool:
    """Chunks on a pool of processes ('forkserver' where available: CasADi and fork do not mix)."""

    def __init__(self, job, jobs: int):
        import multiprocessing as mp

        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        self.slots, self.chunks = jobs, 0
        self.running: set[Future] = set()
        self.pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context(method), initializer=_init,
                                        initargs=(job,))

    def submit(self, chunks):
        self.running.update(self.pool.submit(_local_chunk, runs, seeds) for runs, seeds in chunks)
        self.chunks += len(chunks)

    def next_batch(self):
        done, self.running = wait(self.running, return_when=FIRST_COMPLETED)
        return [f.result() for f in done]

    def close(self):
        for f in self.running:
            f.cancel()
        self.pool.shutdown(wait=True, cancel_futures=True)


def local_executor(job, jobs: int, runs: int) -> Executor:
    """``jobs`` processes (1: this process), never more than there are runs."""
    jobs = max(1, min(int(jobs), max(runs, 1)))
    return _InProcess(job) if jobs == 1 else _Pool(job, jobs)


# ----------------------------------------------------------------------------------------------------------
# Progress
# ----------------------------------------------------------------------------------------------------------
class Progress:
    """A progress bar on stderr: runs done, satisfied, failed (not satisfied or error), rejected draws, and each
    worker's share of the runs done in this session (the four busiest by name)."""

    def __init__(self, total: int, rows: list[dict], enabled: bool | None):
        from tqdm import tqdm

        self.counts: Counter[str] = Counter()
        self.workers: Counter = Counter()
        for r in rows:
            self._count(r)
        self.bar = tqdm(total=total, initial=len(rows), file=sys.stderr, unit="run", desc="montecarlo",
                        disable=enabled is False or (enabled is None and not sys.stderr.isatty()))

    def _count(self, row: dict) -> None:
        kind = ("rejected" if row["status"] == "rejected" else "satisfied" if row.get("satisfied") else "failed")
        self.counts[kind] += 1

    def update(self, worker: str, rows: list[dict]) -> None:
        for r in rows:
            self._count(r)
        self.workers[worker] += len(rows)
        total = sum(self.workers.values())
        shares = " ".join(f"{w.removeprefix('tcp://')} {100 * n / total:.0f}%" for w, n in self.workers.most_common(4))
        more = f" +{len(self.workers) - 4} more" if len(self.workers) > 4 else ""
        self.bar.set_postfix_str(f"satisfied {self.counts['satisfied']}, failed {self.counts['failed']}, "
                                 f"rejected {self.counts['rejected']} | {shares}{more}", refresh=False)
        self.bar.update(len(rows))

    def close(self) -> None:
        self.bar.close()
