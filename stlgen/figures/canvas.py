"""Drawing helpers shared by :mod:`stlgen.figures.paper`: figures of fixed size, colours per agent, labels placed so
that they do not collide, zoomed insets, and atomic, deterministic files (PNG and PDF).

matplotlib's object API only (``Figure`` + the Agg canvas, never ``pyplot``): nothing global changes, and the
output does not depend on what ran before. Margins are fixed (a layout engine would measure every text, and the
margins would then depend on the data).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from stlgen.files.atomic import atomic_write

DPI = 150
#: every figure is written in these formats: a raster one for the web and a vector one for papers
FORMATS = ("png", "pdf")
#: agents beyond this many get a colour bar instead of one legend entry each
LEGEND_LIMIT = 12


def new_figure(size, **adjust):
    """A figure of fixed size with fixed margins."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**{"left": 0.11, "right": 0.97, "bottom": 0.1, "top": 0.92, **adjust})
    return fig


def save(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix) atomically (:func:`stlgen.files.atomic.atomic_write`: the
    normal file mode, a full disk an OutputError naming the path), without timestamps or version strings."""
    fmt = path.suffix.lstrip(".").lower()
    metadata = {"CreationDate": None, "ModDate": None, "Producer": None} if fmt == "pdf" else {"Software": None}
    if fmt == "svg":
        metadata = {"Date": None, "Creator": None}
    atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, dpi=DPI, metadata=metadata))
    return path


def save_all(fig, out: Path, stem: str) -> list[Path]:
    """``stem.png`` and ``stem.pdf`` in ``out``."""
    return [save(fig, out / f"{stem}.{fmt}") for fmt in FORMATS]


def tell(progress: Callable[[str], None] | None, name: str) -> None:
    if progress is not None:
        progress(name)


def agent_colours(ids: Sequence[str]) -> dict[str, tuple]:
    """One distinct colour per agent, from a colour map sized to N: tab10 up to 10 agents, tab20 up to 20, then
    evenly spaced samples of turbo (so no two agents share a colour, as x_1 and x_9 did with a fixed cycle)."""
    from matplotlib import colormaps

    n = len(ids)
    if n <= 10:
        cols = [colormaps["tab10"](k) for k in range(n)]
    elif n <= 20:
        cols = [colormaps["tab20"](k) for k in range(n)]
    else:
        cols = [colormaps["turbo"](0.04 + 0.92 * k / (n - 1)) for k in range(n)]
    return {a: tuple(float(v) for v in c) for a, c in zip(ids, cols, strict=True)}


def colour_bar(fig, ax, ids: Sequence[str], colours: dict[str, tuple], label: str = "agent") -> None:
    """A discrete colour bar naming the first and last agent, for plots with too many agents for a legend."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap

    cmap = ListedColormap([colours[a] for a in ids])
    norm = BoundaryNorm(np.arange(len(ids) + 1) - 0.5, len(ids))
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.04, pad=0.02)
    ticks = sorted({0, len(ids) - 1, *range(0, len(ids), max(1, len(ids) // 8))})
    bar.set_ticks(ticks, labels=[str(ids[k]) for k in ticks])
    bar.set_label(label, fontsize=8)
    bar.ax.tick_params(labelsize=7)


def plain_log_ticks(ax, axis="y") -> None:
    """Log-axis tick labels as plain text (1e-2, 0.1, 1, 10): the default labels are mathtext, costly to lay out."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def fmt(v, _pos):
        if v == 0:
            return "0"
        e = math.log10(abs(v))
        if abs(e - round(e)) > 1e-9:
            return ""
        return f"{v:g}"

    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_formatter(FuncFormatter(fmt))
    target.set_minor_formatter(NullFormatter())


def mark_stop(ax, stop_time: float | None) -> None:
    if stop_time is not None:
        ax.axvline(stop_time, color="red", lw=1.0, ls=":", label=f"run stopped, t = {stop_time:.3g}")


def shade_window(ax, window, label: str | None = "task window") -> None:
    lo, hi = window
    if hi > lo:
        ax.axvspan(lo, hi, color="0.85", alpha=0.6, lw=0, label=label and f"{label} [{lo:g}, {hi:g}]", zorder=0)
    else:
        ax.axvline(lo, color="0.6", lw=6, alpha=0.5, label=label and f"{label} t = {lo:g}", zorder=0)


def padded(lo: float, hi: float, below: float = 0.06, above: float = 0.06) -> tuple[float, float]:
    """(lo, hi) widened by the given fractions of its span (a flat range gets a span of 1)."""
    span = hi - lo if hi > lo else 1.0
    return lo - below * span, hi + above * span


def place_labels(ax, items: Sequence[tuple[str, tuple[float, float], object]], fontsize: float = 7) -> None:
    """Annotate each ``(text, anchor in data coordinates, colour)`` at the first of a ring of offsets around its
    anchor where the label's box overlaps no label placed before and stays inside the axes (greedy; a label that
    fits nowhere takes its first offset). Call after the limits and the aspect are set."""
    ax.apply_aspect()
    frame = ax.get_window_extent()
    px_per_pt = DPI / 72.0
    placed: list[tuple[float, float, float, float]] = []
    for text, anchor, colour in items:
        x, y = ax.transData.transform(anchor)
        w, h, pad = 0.6 * fontsize * len(text) * px_per_pt, 1.25 * fontsize * px_per_pt, 0.5 * fontsize * px_per_pt
        offsets = [(pad, pad), (pad, -h - pad), (-w - pad, pad), (-w - pad, -h - pad), (-w / 2, 2 * pad),
                   (-w / 2, -h - 2 * pad), (pad, h + 2 * pad), (pad, -2 * h - 2 * pad), (-w - pad, h + 2 * pad),
                   (-w - pad, -2 * h - 2 * pad), (2 * pad + w / 2, -h / 2), (-1.5 * w - 2 * pad, -h / 2)]

        boxes = [(x + dx, y + dy, x + dx + w, y + dy + h) for dx, dy in offsets]
        k = next((k for k, b in enumerate(boxes) if _free(b, frame, placed)), 0)
        chosen = offsets[k]
        placed.append(boxes[k])
        ax.annotate(text, anchor, xytext=(chosen[0] / px_per_pt, chosen[1] / px_per_pt), textcoords="offset points",
                    fontsize=fontsize, color=colour, zorder=7)


def _free(box, frame, placed) -> bool:
    """``box`` (x0, y0, x1, y1 in pixels) lies inside ``frame`` and overlaps none of ``placed``."""
    inside = frame.x0 <= box[0] and box[2] <= frame.x1 and frame.y0 <= box[1] and box[3] <= frame.y1
    return inside and not any(box[0] < p[2] and p[0] < box[2] and box[1] < p[3] and p[1] < box[3] for p in placed)


def zoom_inset(ax, bounds, xlim, ylim, draw: Callable) -> object:
    """An inset (``bounds`` = x0, y0, width, height in axes fractions) that ``draw(inset)`` fills, limited to
    ``xlim`` x ``ylim``, with the zoomed region marked on ``ax``."""
    inset = ax.inset_axes(bounds)
    draw(inset)
    inset.set_xlim(*xlim)
    inset.set_ylim(*ylim)
    inset.tick_params(labelsize=6)
    inset.grid(True, alpha=0.3)
    ax.indicate_inset_zoom(inset, edgecolor="0.45", alpha=0.8)
    return inset
