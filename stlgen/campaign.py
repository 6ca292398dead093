"""How a Monte Carlo campaign is cut into chunks of runs and run on an executor, with a progress bar.

:func:`execute` sends a first wave of one-run chunks (one per slot: each worker builds its module once and
measures a run), then cuts all remaining runs into chunks sized from the measured run time (:func:`chunk_size`:
about :data:`TASK_SECONDS` of work per chunk, and at least four chunks per slot so the end of the campaign stays
balanced). Results come back in batches of finished chunks and are handed to the caller as they arrive. An
executor is local (this process, or a pool of processes) or a dask.distributed cluster (:mod:`stlgen.cluster`);
both run :func:`stlgen.montecarlo.run_chunk`.
"""
from __future__ import annotations

import math
import os
import sys
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Protocol, Sequence

__all__ = ["Executor", "Progress", "chunk_size", "execute", "local_executor"]

TASK_SECONDS = 2.0   # work per chunk: long against the per-task cost of a scheduler, short against a lost worker
MAX_CHUNK = 10_000

Chunk = tuple[list[int], list[int]]  # run numbers, their seeds


class Executor(Protocol):
    slots: int     # chunks that run at once
    chunks: int    # chunks submitted so far

    def submit(self, chunks: Sequence[Chunk]) -> None: ...

    def next_batch(self) -> list[tuple[str, list[dict]]]:
        """Block until at least one chunk is done; return (worker name, rows) of every finished chunk."""

    def close(self) -> None: ...


def chunk_size(run_seconds: float, remaining: int, slots: int) -> int:
    """Runs per chunk: about TASK_SECONDS of work, but at least four chunks per slot for what remains."""
    by_time = TASK_SECONDS / max(run_seconds, 1e-6)
    by_balance = math.ceil(remaining / (4 * max(slots, 1)))
    return int(max(1, min(by_time, by_balance, MAX_CHUNK)))


def _chunks(pending: Sequence[tuple[int, int]], size: int) -> list[Chunk]:
    return [([k for k, _ in pending[i:i + size]], [s for _, s in pending[i:i + size]])
            for i in range(0, len(pending), size)]


def execute(executor: Executor, pending: Sequence[tuple[int, int]], size: int | None,
            on_batch: Callable[[str, list[dict]], None]) -> None:
    """Run the ``(run, seed)`` pairs ``pending`` on ``executor`` in chunks of ``size`` runs (None: measured)."""
    pending = list(pending)
    if not pending:
        return
    if size is None:
        first, rest = _chunks(pending[:executor.slots], 1), pending[executor.slots:]
    else:
        first, rest = _chunks(pending, size), []
    executor.submit(first)
    outstanding = len(first)
    while outstanding:
        batch = executor.next_batch()
        outstanding -= len(batch)
        for worker, rows in batch:
            on_batch(worker, rows)
        if rest:
            times = sorted(r["wall_time_s"] for _, rows in batch for r in rows)
            n = chunk_size(times[len(times) // 2], len(rest), executor.slots)
            chunks = _chunks(rest, n)
            executor.submit(chunks)
            outstanding += len(chunks)
            rest = []


# ----------------------------------------------------------------------------------------------------------
# Local executors
# ----------------------------------------------------------------------------------------------------------
_JOB = None


def _init(job) -> None:
    global _JOB
    _JOB = job


def _local_chunk(runs, seeds) -> tuple[str, list[dict]]:
    from .montecarlo import run_chunk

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
        from .montecarlo import run_chunk

        runs, seeds = self.queue.pop(0)
        return [(f"pid {os.getpid()}", run_chunk(self.job, runs, seeds))]

    def close(self):
        self.queue.clear()


class _Pool:
    """Chunks on a pool of processes ('forkserver' where available: CasADi and fork do not mix)."""

    def __init__(self, job, jobs: int):
        import multiprocessing as mp

        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        self.slots, self.chunks, self.running = jobs, 0, set()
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

        self.counts = Counter()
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
