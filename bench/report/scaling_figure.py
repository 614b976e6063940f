"""The scaling sweep's figure: one log-log panel per metric against the train pixels.

Each plugin has one colour; its views series is a solid line with circles, its resolution
series a dashed line with squares; the legend gives each line's fitted exponent k
(`scaling.fit_exponent`). A dotted grey line of slope 1 through the panel's median point is
the "linear in the pixels" reference. The last panel is the memory ratio (build memory over
input plus output bytes), not fitted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.report.figures import pyplot, save_figure

# (metric key, axis label, factor from the record's unit to the axis unit)
PANELS: tuple[tuple[str, str, float], ...] = (
    ("build_s", "build time, s", 1.0),
    ("cpu_s", "build CPU time, s", 1.0),
    ("build_memory_bytes", "build memory over the captures, MB", 1e-6),
    ("size_bytes", "size on disk, MB", 1e-6),
    ("query_rate", "query rate, M points/s", 1e-6),
    ("memory_ratio", "build memory / (input + output bytes)", 1.0),
)
STYLE = {"views": ("-", "o"), "resolution": ("--", "s")}


def _points(
    records: Sequence[Mapping[str, Any]], plugin: str, factor: str, key: str, scale: float
) -> list[tuple[float, float]]:
    """(train pixels, metric * scale) of one series' ok runs, by pixels; positive values only."""
    pts = []
    for r in records:
        x, y = r.get("train_pixels"), r.get(key)
        if r.get("plugin") != plugin or factor not in (r.get("series") or []) or r.get("status") != "ok":
            continue
        if isinstance(x, int | float) and isinstance(y, int | float) and x > 0 and y > 0 and math.isfinite(y):
            pts.append((float(x), float(y) * scale))
    return sorted(pts)


def figure_scaling(
    records: Sequence[Mapping[str, Any]], fits: Sequence[Mapping[str, Any]], path: Path
) -> Path | None:
    """Draw the four panels to `path` (PNG, atomically); None when no run has a value to draw."""
    plugins = sorted({str(r.get("plugin")) for r in records if r.get("status") == "ok"})
    if not plugins:
        return None
    fit = {(f["plugin"], f["factor"]): f for f in fits}
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(17, 9))
    colours = plt.get_cmap("tab10")
    drawn = False
    for ax, (key, label, scale) in zip(axes.ravel(), PANELS, strict=True):
        ys: list[float] = []
        xs: list[float] = []
        for i, plugin in enumerate(plugins):
            for factor, (line, marker) in STYLE.items():
                pts = _points(records, plugin, factor, key, scale)
                if not pts:
                    continue
                k = (fit.get((plugin, factor)) or {}).get(key)  # None for the ratio: not fitted
                text = f"{plugin} {factor}" + (f" k={k:.2f}" if isinstance(k, float) else "")
                ax.plot(*zip(*pts, strict=True), line, marker=marker, color=colours(i % 10), label=text)
                xs += [p[0] for p in pts]
                ys += [p[1] for p in pts]
                drawn = True
        _style(ax, label, xs, ys, reference=key != "memory_ratio")
    if not drawn:
        plt.close(fig)
        return None
    fig.suptitle("cost against train pixels (log-log); k: fitted exponent, dotted: slope 1")
    fig.tight_layout()
    return save_figure(fig, path)


def _style(ax: Any, label: str, xs: list[float], ys: list[float], *, reference: bool) -> None:
    """Log axes, labels, a slope-1 reference through the median point (when `reference`), a
    small legend."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("train pixels (views x width x height)")
    ax.set_ylabel(label)
    ax.grid(True, which="both", alpha=0.25)
    if xs and reference:
        lo, hi = min(xs), max(xs)
        mx = sorted(xs)[len(xs) // 2]
        my = sorted(ys)[len(ys) // 2]
        ax.plot([lo, hi], [my * lo / mx, my * hi / mx], ":", color="grey", linewidth=1)
    if xs:
        ax.legend(fontsize=6, ncol=2)
