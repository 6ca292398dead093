"""Monte Carlo results: ``runs.csv`` (appended as batches of runs arrive, rewritten sorted and atomically at the
end, read back by ``--resume``), ``summary.json`` and ``histogram.png``.

A row written to the CSV and read back is the same dict (floats as ``repr``, booleans as True/False, missing values
as empty cells), so a resumed campaign's summary equals that of one that ran uninterrupted.
"""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from stlgen.files.atomic import atomic_write, oserror
from stlgen.files.safe_open import read_regular
from stlgen.names import key_part

#: the largest runs.csv --resume reads (a row is a few hundred bytes; MAX_RUNS rows fit)
MAX_CSV_BYTES = 2 * 2**30

__all__ = ["RunsTable", "csv_columns", "histogram", "read_rows", "summarise"]


def csv_columns(tasks) -> list[str]:
    return (["run", "seed", "status", "satisfied"] + [f"min_robustness_{key_part(a)}" for a in tasks]
            + [f"satisfied_{key_part(a)}" for a in tasks]
            + ["observer_max_ratio", "wall_time_s", "sim_time_s", "steps_done", "assumption", "rebuilt", "violation"])


_INT = {"run", "seed", "steps_done", "assumption"}
_TEXT = {"status", "violation"}


def _parse(column: str, text: str):
    """The value :meth:`RunsTable._line` wrote (floats as repr, None as an empty cell) for every column."""
    if text == "":
        return None
    if column in _INT:
        return int(text)
    if column in _TEXT:
        return text
    if text in ("True", "False"):
        return text == "True"
    return float(text)


def read_rows(path: Path, columns: list[str]) -> list[dict]:
    """The complete rows of a ``runs.csv`` with these columns (a line cut short by an interruption is dropped);
    :class:`ValueError` if its header differs."""
    text = read_regular(path, MAX_CSV_BYTES, str(path), nofollow=True).decode("utf-8")
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()                                        # the last write was interrupted
    reader = csv.reader(lines)
    header = next(reader, None)
    if header != columns:
        raise ValueError(f"its columns {header} are not this campaign's {columns}")
    rows = []
    for cells in reader:
        if len(cells) == len(columns):
            values = ((c, _parse(c, t)) for c, t in zip(columns, cells, strict=True))
            rows.append({c: v for c, v in values if v is not None})
    return rows


class RunsTable:
    """``runs.csv`` while a campaign runs: rows appended (and flushed) per batch; :meth:`finish` rewrites it sorted
    by run, atomically (from the lines already formatted: each row is formatted once)."""

    def __init__(self, path: Path, columns: list[str], rows: list[dict]):
        self.path, self.columns = path, columns
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf, lineterminator="\n")
        self._lines = [(r["run"], self._line(r)) for r in rows]
        self._write_sorted()
        try:
            self._fh = open(path, "a", newline="", encoding="utf-8")
        except OSError as err:
            raise oserror(err, "write", path) from None

    def _line(self, row: dict) -> str:
        get, buf = row.get, self._buf
        buf.seek(0)
        buf.truncate()
        self._writer.writerow(["" if (v := get(c)) is None else repr(v) if type(v) is float else v
                               for c in self.columns])
        return buf.getvalue()

    def append(self, rows: list[dict]) -> None:
        lines = [(r["run"], self._line(r)) for r in rows]
        self._lines += lines
        try:
            self._fh.write("".join(line for _, line in lines))
            self._fh.flush()
        except OSError as err:
            raise oserror(err, "write", self.path) from None

    def finish(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass  # the rows are rewritten whole below; a failure there names the path
        self._write_sorted()

    def _write_sorted(self) -> None:
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow(self.columns)
        header = self._buf.getvalue()
        body = "".join(line for _, line in sorted(self._lines, key=lambda item: item[0]))
        atomic_write(self.path, (header + body).encode())


def _rate(count: int, total: int):
    return count / total if total else None


def summarise(rows, tasks, *, runs, base_seed, vary_initial, meta) -> dict:
    simulated = [r for r in rows if r["status"] != "rejected"]
    rejected = [r for r in rows if r["status"] == "rejected"]
    errors = [r for r in rows if r["status"] == "error"]
    satisfied = sum(1 for r in simulated if r.get("satisfied"))
    per_task, robustness = {}, {}
    for a in tasks:
        per_task[a] = _rate(sum(1 for r in simulated if r.get(f"satisfied_{key_part(a)}")), len(simulated))
        col = f"min_robustness_{key_part(a)}"
        vals = [r[col] for r in simulated if r.get(col) is not None]
        robustness[a] = ({"min": float(np.min(vals)), "mean": float(np.mean(vals)), "max": float(np.max(vals))}
                         if vals else None)
    failing = [{"run": r["run"], "seed": r["seed"], "status": r["status"], "reason": r.get("violation")}
               for r in sorted(simulated, key=lambda r: r["run"]) if not r.get("satisfied")]
    ratios = [r["observer_max_ratio"] for r in simulated if r.get("observer_max_ratio") is not None]
    return {
        **meta,
        "runs": runs,
        "completed": len(rows),
        "simulated": len(simulated),
        "rejected": len(rejected),
        "errors": len(errors),
        "satisfied": satisfied,
        "satisfaction_rate": _rate(satisfied, len(simulated)),
        "task_satisfaction_rate": per_task,
        "min_robustness": robustness,
        "observer_max_ratio": max(ratios) if ratios else None,
        "failing_runs": failing,
        "rejected_runs": [{"run": r["run"], "seed": r["seed"], "assumption": r.get("assumption"),
                           "reason": r.get("violation")} for r in sorted(rejected, key=lambda r: r["run"])],
        "base_seed": base_seed,
        "vary_initial": vary_initial,
        # a rejected draw is a run that did not satisfy its tasks (it broke an assumption and never ran)
        "all_satisfied": len(rows) == runs and not rejected and bool(simulated) and satisfied == len(simulated),
    }


def histogram(path: Path, rows, tasks) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    cols = min(3, max(len(tasks), 1))
    nrows = max(1, math.ceil(len(tasks) / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * nrows), dpi=120)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14 / nrows, top=1 - 0.16 / nrows, hspace=0.7, wspace=0.3)
    for n, a in enumerate(tasks):
        ax = fig.add_subplot(nrows, cols, n + 1)
        col = f"min_robustness_{key_part(a)}"
        vals = np.array([r[col] for r in rows if r.get(col) is not None],
                        dtype=float)
        if vals.size:
            ax.hist(vals, bins=min(30, max(5, int(math.sqrt(vals.size)) + 1)), color="tab:blue", alpha=0.8,
                    edgecolor="white", lw=0.5)
            lo, hi = float(vals.min()), float(vals.max())
            if lo <= 0.0 or lo < 0.1 * (hi - lo):  # the zero line only where it does not squash the bars
                ax.axvline(0.0, color="red", lw=1.0, label="0")
            ax.set_title(f"task of agent {a}: {int(np.sum(vals > 0))}/{vals.size} runs > 0\n"
                         f"min {lo:.4g}, max {hi:.4g}", fontsize=9)
        else:
            ax.text(0.5, 0.5, "no completed run", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(f"task of agent {a}", fontsize=9)
        ax.set_xlabel("robustness (min over the task window)", fontsize=8)
        ax.set_ylabel("runs", fontsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.tick_params(labelsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    atomic_write(path, buf.getvalue())
    return path
