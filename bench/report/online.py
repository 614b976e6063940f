"""The online part of a run's report: the latency table, the batch comparison and the curves.

Reads what `bench.online_run` left: each row's "online" entry (per clock: frames kept,
per-frame latency and memory aggregates; the batch comparison) and the per-frame series in
`online/<plugin>.json`. Draws quality against frames and against the mapper's seconds, and
resident memory and map size against frames.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.harness.streaming import CLOCKS
from repbench.bench.report.figures import pyplot, save_figure
from repbench.bench.report.tables import markdown_table

#: the anytime curves' panels: (checkpoint key, axis label, factor to the axis unit)
CURVES: tuple[tuple[str, str, float], ...] = (
    ("psnr", "held-out PSNR, dB", 1.0),
    ("fscore_seen", "F-score against the surface seen so far", 1.0),
    ("fscore", "F-score against the whole path's surface", 1.0),
    ("distance_mae", "distance MAE, mm", 1e3),
)


def online_rows(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The rows that were measured online (they carry an "online" entry)."""
    return [r for r in rows if isinstance(r.get("online"), dict)]


def _ms(value: Any) -> str:
    return f"{1e3 * value:.1f}" if isinstance(value, int | float) and math.isfinite(value) else "-"


def _num(value: Any, digits: int, scale: float = 1.0) -> str:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return f"{value * scale:.{digits}f}" if ok else "-"


def latency_table(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Per plugin and clock: frames kept, latency median/p95/max (wall ms), CPU median (ms),
    the slope of latency against frames integrated (ms per 100 frames), memory growth (MB),
    the median wall ms of the first query at a checkpoint (the work a map deferred), size."""
    header = [
        "plugin",
        "clock",
        "frames kept",
        "latency median ms",
        "p95 ms",
        "max ms",
        "CPU median ms",
        "slope ms/100 frames",
        "RSS growth MB",
        "first query after frames ms",
        "final size MB",
    ]
    body = []
    for row in online_rows(rows):
        for clock in CLOCKS:
            s = row["online"].get(clock)
            if not isinstance(s, dict):
                continue
            kept = f"{s.get('frames_kept')}/{s.get('frames_total')}"
            if clock == "realtime" and isinstance(s.get("fps"), int | float):
                kept += f" at {s['fps']:.3g} Hz"
            body.append(
                [
                    str(row.get("name")),
                    clock,
                    kept,
                    _ms(s.get("latency_median_s")),
                    _ms(s.get("latency_p95_s")),
                    _ms(s.get("latency_max_s")),
                    _ms(s.get("cpu_median_s")),
                    _num(s.get("latency_slope_s_per_frame"), 2, 1e5),
                    _num(s.get("rss_growth_bytes"), 1, 1e-6),
                    _ms(s.get("ready_median_s")),
                    _num(s.get("final_size_bytes"), 2, 1e-6),
                ]
            )
    return header, body


def batch_table(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Per plugin: the final online map against its batch map (PSNR dB, F-score, distance MAE mm)."""
    header = [
        "plugin",
        "PSNR online",
        "PSNR batch",
        "F-score online",
        "F-score batch",
        "dist. MAE mm online",
        "batch",
    ]
    body = []
    for row in online_rows(rows):
        got, batch = row["online"].get("final"), row["online"].get("batch")
        if not isinstance(got, dict) or not isinstance(batch, dict):
            continue
        body.append(
            [
                str(row.get("name")),
                _num(got.get("psnr"), 2),
                _num(batch.get("psnr"), 2),
                _num(got.get("fscore"), 3),
                _num(batch.get("fscore"), 3),
                _num(got.get("distance_mae"), 1, 1e3),
                _num(batch.get("distance_mae"), 1, 1e3),
            ]
        )
    return header, body


def read_series(run_dir: Path, row: Mapping[str, Any]) -> dict[str, Any] | None:
    """The per-frame series of an online row (`online/<plugin>.json`), None when unreadable."""
    name = row["online"].get("series_file")
    if not isinstance(name, str):
        return None
    path = (run_dir / name).resolve()
    if run_dir.resolve() not in path.parents or not path.is_file():
        return None  # a series file outside the run folder is not read
    if path.stat().st_size > 256 * 2**20:
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def figure_curves(run_dir: Path, rows: Sequence[Mapping[str, Any]], path: Path) -> Path | None:
    """Anytime quality against frames integrated and against mapper seconds, and resident
    memory and map size against frames; one line per plugin (the last clock each streamed)."""
    series = []
    for row in online_rows(rows):
        doc = read_series(run_dir, row)
        if doc:
            clock = next((c for c in reversed(CLOCKS) if isinstance(doc.get(c), dict)), None)
            if clock is not None:
                series.append((str(row.get("name")), clock, doc[clock]))
    if not series:
        return None
    plt = pyplot()
    panels = [c for c in CURVES if any(c[0] in cp for _, _, s in series for cp in s.get("checkpoints", []))]
    ncols = len(panels) + 2
    fig, axes = plt.subplots(2, ncols, figsize=(3.2 * ncols, 5.6), squeeze=False)
    for name, clock, s in series:
        cps = s.get("checkpoints", [])
        for j, (key, label, scale) in enumerate(panels):
            pts = [
                (c["frames"], c["mapper_s"], c[key] * scale)
                for c in cps
                if isinstance(c.get(key), int | float)
            ]
            if pts:
                axes[0][j].plot(
                    [p[0] for p in pts], [p[2] for p in pts], marker=".", label=f"{name} ({clock})"
                )
                axes[1][j].plot([p[1] for p in pts], [p[2] for p in pts], marker=".", label=name)
            axes[0][j].set_title(label, fontsize=8)
            axes[0][j].set_xlabel("frames integrated")
            axes[1][j].set_xlabel("mapper clock, s")
        frames = s.get("frames", [])
        k = list(range(1, len(frames) + 1))
        axes[0][-2].plot(k, [f["rss_bytes"] / 1e6 for f in frames], label=name)
        sized = [
            (i, f["size_bytes"]) for i, f in zip(k, frames, strict=True) if f.get("size_bytes") is not None
        ]
        axes[0][-1].plot([i for i, _ in sized], [b / 1e6 for _, b in sized], label=name)
        axes[1][-2].plot(k, [1e3 * f["latency_s"] for f in frames], label=name)
        axes[1][-1].axis("off")
    axes[0][-2].set_title("resident memory, MB", fontsize=8)
    axes[0][-1].set_title("map size, MB", fontsize=8)
    axes[1][-2].set_title("per-frame latency, ms", fontsize=8)
    for ax in (axes[0][-2], axes[0][-1], axes[1][-2]):
        ax.set_xlabel("frames integrated")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


#: the paragraph under the report's "Online mapping" heading
INTRO = (
    "Each map was grown frame by frame along the capture's path. Latency is one `integrate` "
    "call (wall and CPU); the realtime clock drops a frame that arrives while the mapper is "
    "busy. Quality at checkpoints is off the mapper's clock."
)


def section_tables(rows: Sequence[Mapping[str, Any]]) -> list[tuple[list[str], list[list[str]]]]:
    """The online section's tables that have rows: the latency table, the batch comparison."""
    return [(header, body) for header, body in (latency_table(rows), batch_table(rows)) if body]


def markdown_section(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The report's "Online mapping" section in Markdown, or [] for a batch run (the anytime
    figure is among the report's figures)."""
    if not online_rows(rows):
        return []
    lines = ["## Online mapping", "", INTRO, ""]
    for header, body in section_tables(rows):
        lines += [markdown_table(header, body), ""]
    return lines
