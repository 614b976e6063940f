"""matplotlib, headless: the one place that picks the backend and writes figures atomically, and
the axes and units that the run and sweep reports' size-against-quality figures share."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from repbench.bench.report.paper import MB  # decimal MB, as the paper and the tables count
from repbench.core.atomic import atomic_path


def pyplot() -> Any:
    """`matplotlib.pyplot` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")  # headless; must precede pyplot
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Write `fig` as a PNG to `path` atomically and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    pyplot().close(fig)
    return path


# the panels of a size-against-quality figure (the run's Pareto figure and the sweep's
# rate-distortion figure draw the same ones, in the same units):
# (row key, axis label, factor from the row's unit to the axis unit, higher is better)
QUALITY_PANELS: tuple[tuple[str, str, float, bool], ...] = (
    ("psnr", "PSNR, dB (higher is better)", 1.0, True),
    ("chamfer_l1", "Chamfer-L1, mm (lower is better)", 1e3, False),
    ("distance_mae", "distance MAE, mm (lower is better)", 1e3, False),
)
SIZE_LABEL = "size on disk, MB (log)"


def size_and_quality(row: Mapping[str, Any], key: str, scale: float) -> tuple[float, float] | None:
    """(size in MB, quality `row[key] * scale`) of a row; None when either is missing or not
    finite, or the size is not positive (a log axis cannot show it)."""
    size, value = row.get("size_bytes"), row.get(key)
    if isinstance(size, bool) or not isinstance(size, int | float) or not (math.isfinite(size) and size > 0):
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(size) / MB, float(value) * scale


def decimal_log_formatter() -> Any:
    """A log axis' tick labels as plain decimals ("0.3", "2", "40"), on the ticks matplotlib's
    `LogFormatter` would label.

    On an axis spanning less than a decade matplotlib labels the minor ticks as well, in
    scientific notation ("3x10^-1") by default: those labels are wide enough to overprint their
    neighbours on a narrow panel. The choice of ticks stays matplotlib's; only the text is
    shorter.
    """
    from matplotlib.ticker import LogFormatter

    class DecimalLogFormatter(LogFormatter):
        def __call__(self, x: float, pos: int | None = None) -> str:
            # the parent returns "" for the ticks it leaves unlabelled
            return f"{x:g}" if super().__call__(x, pos) else ""

    return DecimalLogFormatter(labelOnlyBase=False)


def style_size_axes(ax: Any, label: str) -> None:
    """A size-against-quality panel's axes: log size in MB across (decimal tick labels, see
    `decimal_log_formatter`), `label` up, a light grid."""
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(decimal_log_formatter())
    ax.xaxis.set_minor_formatter(decimal_log_formatter())
    ax.set_xlabel(SIZE_LABEL)
    ax.set_ylabel(label)
    ax.grid(True, alpha=0.3)
