"""The report of a noise sweep (`noise_sweep`): each map's quality against the noise level.

`noise.csv` / `noise.md` hold one record per (plugin, level): its status, PSNR (dB, mean over
the held-out views), F-score and Chamfer-L1 (against the seen ground-truth surface), distance
MAE (mm, maps with a `distance`), and the change of PSNR and F-score from the plugin's first
level (the noise-free one when the levels start with none), so the maps that degrade
gracefully stand out. `noise.png` draws the same: one panel per quality, the levels along x in
the order given, one line per plugin; a failed run leaves a gap, a collapsed one is a cross.
`report.md` links it all with the sweep's Tables 1 and 2 (`sweep_report`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.report.figures import pyplot, save_figure
from repbench.bench.report.sweep_report import table1, table1_markdown, to_csv, write_tables
from repbench.bench.report.tables import markdown_table
from repbench.bench.sweep_folder import SweepFolder, format_value, run_status
from repbench.core.atomic import write_text
from repbench.core.metrics import format_metric

# (row key, axis label, factor from the row's unit to the axis unit, digits in the tables)
NOISE_PANELS: tuple[tuple[str, str, float, int], ...] = (
    ("psnr", "PSNR, dB (higher is better)", 1.0, 2),
    ("fscore", "F-score (higher is better)", 1.0, 3),
    ("distance_mae", "distance MAE, mm (lower is better)", 1e3, 2),
)
EXTRA = (("chamfer_l1", 1e3, 2),)  # in the table only: mm


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def noise_records(rows: Sequence[Mapping[str, Any]], info: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One record per run, by plugin (as first given) then level (as given): plugin, noise,
    status, the panels' and EXTRA's values in the axis units (PSNR dB, F-score, mm), and
    psnr_change / fscore_change from the plugin's first level that has an ok run."""
    factors = info.get("factors") or {}
    levels = [format_value(v) for v in factors.get("noise", [])]
    plugins = [format_value(v) for v in factors.get("plugin", [])]
    baselines = info.get("baselines") or {}

    def order(row: Mapping[str, Any]) -> tuple[int, int]:
        f = row.get("factors") or {}
        p, lv = str(f.get("plugin")), str(f.get("noise"))
        return (
            plugins.index(p) if p in plugins else len(plugins),
            levels.index(lv) if lv in levels else len(levels),
        )

    out: list[dict[str, Any]] = []
    for row in sorted(rows, key=order):
        f = row.get("factors") or {}
        rec: dict[str, Any] = {
            "plugin": f.get("plugin"),
            "noise": f.get("noise"),
            "status": run_status(row, baselines),
        }
        ok = rec["status"] == "ok"
        for key, _, scale, _ in NOISE_PANELS:
            v = _num(row.get(key))
            rec[key] = v * scale if v is not None else None
        for key, scale, _ in EXTRA:
            v = _num(row.get(key))
            rec[key] = v * scale if v is not None else None
        first = next((r for r in out if r["plugin"] == rec["plugin"] and r["status"] == "ok"), None)
        for key in ("psnr", "fscore"):
            have = ok and first is not None and rec[key] is not None and first[key] is not None
            rec[f"{key}_change"] = rec[key] - first[key] if have and first is not None else None
        rec["error"] = row.get("error")
        out.append(rec)
    return out


def noise_markdown(records: Sequence[Mapping[str, Any]]) -> str:
    """The quality-against-noise table (`noise_records`) as Markdown."""
    if not records:
        return "(no finished runs)\n"
    header = [
        "plugin",
        "noise",
        "status",
        "PSNR dB",
        "PSNR change dB",
        "F-score",
        "F-score change",
        "Chamfer mm",
        "distance MAE mm",
    ]
    body = [
        [
            str(r["plugin"]),
            str(r["noise"]),
            str(r["status"]),
            format_metric(r["psnr"], 2),
            format_metric(r["psnr_change"], 2),
            format_metric(r["fscore"], 3),
            format_metric(r["fscore_change"], 3),
            format_metric(r["chamfer_l1"], 2),
            format_metric(r["distance_mae"], 2),
        ]
        for r in records
    ]
    return markdown_table(header, body) + "\n"


def figure_noise(records: Sequence[Mapping[str, Any]], levels: Sequence[str], path: Path) -> Path | None:
    """Quality against noise level: a panel per `NOISE_PANELS` entry, a line per plugin.

    Args:
        records: `noise_records` output. levels: the x axis, in order. path: the PNG.

    Returns:
        `path`, or None when no run measured any panel's quality.
    """
    if not any(r.get(key) is not None for r in records for key, *_ in NOISE_PANELS):
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(NOISE_PANELS), figsize=(5.2 * len(NOISE_PANELS), 4.0), squeeze=False)
    plugins = list(dict.fromkeys(str(r["plugin"]) for r in records))
    for ax, (key, label, _, _) in zip(axes[0], NOISE_PANELS, strict=True):
        drawn = False
        for plugin in plugins:
            drawn |= _draw_plugin(ax, plugin, [r for r in records if str(r["plugin"]) == plugin], key, levels)
        ax.set_xticks(range(len(levels)), list(levels), rotation=20, ha="right")
        ax.set_xlabel("noise level (train views)")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no plugin measured this", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle("Quality against sensor noise (held-out views and ground truth exact)")
    fig.tight_layout()
    return save_figure(fig, path)


def _draw_plugin(
    ax: Any, plugin: str, recs: Sequence[Mapping[str, Any]], key: str, levels: Sequence[str]
) -> bool:
    """One plugin's line on a panel (NaN gaps where a level has no ok run); crosses for
    collapsed or diverged runs. Returns whether anything was drawn."""
    ys = [math.nan] * len(levels)
    bad: list[tuple[int, float]] = []
    for r in recs:
        lv, v = str(r["noise"]), r.get(key)
        if lv not in levels or v is None or r["status"] == "failed":
            continue
        if r["status"] == "ok":
            ys[levels.index(lv)] = float(v)
        else:
            bad.append((levels.index(lv), float(v)))
    if all(math.isnan(y) for y in ys) and not bad:
        return False
    line = ax.plot(range(len(levels)), ys, "o-", label=plugin)[0]
    if bad:
        ax.plot([b[0] for b in bad], [b[1] for b in bad], "x", color=line.get_color())
    return True


def write_noise_report(root: str | Path) -> dict[str, Path]:
    """Tables 1 and 2, noise.csv/.md, noise.png and report.md of a noise-sweep folder."""
    folder = SweepFolder(root)
    info = folder.read_info()
    paths = write_tables(folder.root, info)
    rows = folder.read_rows()
    records = noise_records(rows, info)
    levels = [format_value(v) for v in (info.get("factors") or {}).get("noise", [])]
    paths["noise_csv"] = write_text(folder.root / "noise.csv", to_csv(records))
    paths["noise_md"] = write_text(folder.root / "noise.md", noise_markdown(records))
    fig = figure_noise(records, levels, folder.root / "noise.png") if records else None
    if fig is not None:
        paths["figure"] = fig
    paths["report"] = write_text(folder.root / "report.md", _report_md(folder, info, rows, records, fig))
    return paths


def _report_md(
    folder: SweepFolder,
    info: Mapping[str, Any],
    rows: Sequence[Mapping[str, Any]],
    records: Sequence[Mapping[str, Any]],
    fig: Path | None,
) -> str:
    levels = info.get("levels") or {}
    lines = [
        "# Noise sweep",
        "",
        f"Base capture: {info.get('base_captures')}; profile {info.get('profile')}; key {info.get('key')}.",
        "Each level renders the base capture again with that sensor model on its train views; the",
        "held-out views, masks and ground truth are exact and the same in every level.",
        "",
        "## Levels",
        "",
        _levels_markdown(levels, info.get("level_captures") or {}),
        "## Quality against noise",
        "",
        noise_markdown(records),
    ]
    if fig is not None:
        lines += [f"![quality against noise]({fig.name})", ""]
    lines += ["## Table 1: every run", "", table1_markdown(table1(rows, info))]
    return "\n".join(lines)


def _levels_markdown(levels: Mapping[str, Any], captures: Mapping[str, Any]) -> str:
    """Each level's main parameters, in metres (the capture's camera distance for relative ones)."""
    if not levels:
        return "(none)\n"
    keys = (
        "axial_quad",
        "axial_base",
        "lateral_px",
        "edge_dropout",
        "quant_disparity",
        "rgb_read",
        "pose_rot_deg",
        "pose_trans",
    )
    header = ["level", "units", *keys, "capture"]
    body = []
    for name, rec in levels.items():
        if rec is None:
            body.append([name, "-", *["0" for _ in keys], str(captures.get(name, "-"))])
            continue
        metres = rec.get("in_metres") or {}
        body.append(
            [
                name,
                str(rec.get("units")),
                *[f"{metres.get(k, rec.get(k, 0)):.4g}" for k in keys],
                str(captures.get(name, "-")),
            ]
        )
    return markdown_table(header, body) + "\n"
