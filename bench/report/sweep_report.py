"""Tables and figures of a sweep folder (see `sweep` for the layout).

Table 1 has one row per run: its factors, final loss, PSNR, SSIM, LPIPS, build time, size,
Chamfer-L1, F-score, IoU, query rate and status (ok, collapsed, diverged or failed), with the
paper's PSNR beside ours where the paper ran the same seed, lr and L. Table 2 has one row per
combination of the non-seed factors: counts of each status and the mean, sample standard
deviation and n of each metric over the ok runs only (a collapsed run's PSNR says nothing about
the setting's quality, so it is counted, not averaged). The training-health columns (final
loss, collapsed and diverged counts, the heatmap's "k/n coll.") appear only for a plugin that
reports a training health in its build_info (`has_health`), or when a run collapsed anyway.
Both are written as CSV and Markdown and rewritten after every run. Figures use matplotlib's
Agg backend: a heatmap of mean PSNR (F-score for a map that renders nothing) over two factors
(the paper's beside ours for its grid) and the rate-distortion figure of several plugins' sweeps.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.report.figures import (
    QUALITY_PANELS,
    pyplot,
    save_figure,
    size_and_quality,
    style_size_axes,
)
from repbench.bench.report.paper import PAPER_GRID, PAPER_PLUGIN, paper_psnr, paper_status
from repbench.bench.report.tables import markdown_table
from repbench.bench.results import records_csv
from repbench.bench.sweep_folder import SEED_FACTOR, SweepFolder, format_value, run_status
from repbench.core.atomic import write_text
from repbench.core.metrics import format_metric

# (column, digits) of the metrics in Table 1; build_info's final_loss first
METRICS = (
    ("final_loss", 5),
    ("psnr", 4),
    ("ssim", 4),
    ("lpips", 4),
    ("build_s", 2),
    ("size_bytes", 0),
    ("chamfer_l1", 5),
    ("fscore", 4),
    ("iou", 4),
    ("query_rate", 0),
)
# the metrics Table 2 averages
MEAN_METRICS = (
    "psnr",
    "ssim",
    "lpips",
    "final_loss",
    "build_s",
    "size_bytes",
    "chamfer_l1",
    "fscore",
    "iou",
    "query_rate",
)
# the columns of rate_distortion.csv/.md besides plugin, param, value and status
RATE_DISTORTION_METRICS = ("size_bytes", "psnr", "chamfer_l1", "fscore", "iou", "query_rate", "build_s")
# training-health columns: only for plugins that report a training health (see `has_health`)
HEALTH_METRICS = ("final_loss",)
HEALTH_STATUSES = ("collapsed", "diverged")


def has_health(rows: Sequence[Mapping[str, Any]]) -> bool:
    """Whether the sweep's plugin reports a training health: a `build_info` with a final loss or
    its own status verdict (tiny_nerf does; a classical map has nothing to converge), or a run
    judged collapsed or diverged all the same (then the columns say so rather than hide it).

    Args:
        rows: harness rows of the sweep (with `build_info` where the plugin gives one).
    """
    for row in rows:
        info = row.get("build_info")
        if isinstance(info, Mapping) and ("final_loss" in info or "status" in info):
            return True
        if row.get("sweep_status") in HEALTH_STATUSES or row.get("status") in HEALTH_STATUSES:
            return True
    return False


def _num(value: Any) -> float | None:
    """A finite-or-inf float, or None for missing/NaN/non-numbers."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return None if math.isnan(v) else v


def metric_value(row: Mapping[str, Any], key: str) -> float | None:
    """A metric of a row; `final_loss` comes from the plugin's `build_info`."""
    if key == "final_loss":
        info = row.get("build_info") or {}
        return _num(info.get("final_loss")) if isinstance(info, Mapping) else None
    return _num(row.get(key))


def uses_paper(info: Mapping[str, Any]) -> bool:
    """Whether the sweep can be set beside the paper's Table 1 (tiny_nerf over seed, lr, L)."""
    return info.get("plugin") == PAPER_PLUGIN and all(k in (info.get("factors") or {}) for k in PAPER_GRID)


def factor_names(info: Mapping[str, Any]) -> list[str]:
    return list((info.get("factors") or {}).keys())


def _sort_key(info: Mapping[str, Any], factors: Mapping[str, Any], names: Sequence[str]) -> tuple[Any, ...]:
    """Order rows by each factor's position in the grid (as given), unknown values last."""
    levels = info.get("factors") or {}
    key = []
    for n in names:
        values = [format_value(v) for v in levels.get(n, [])]
        text = format_value(factors.get(n))
        key.append((values.index(text) if text in values else len(values), text))
    return tuple(key)


# ----------------------------------------------------------------------------- tables
def table1(rows: Sequence[Mapping[str, Any]], info: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One record per run: run_id, factors, metrics, status, paper columns, error.

    `final_loss` is a column only when the plugin reports a training health (`has_health`).
    """
    names = factor_names(info)
    baselines = info.get("baselines") or {}
    paper = uses_paper(info)
    health = has_health(rows) or any(run_status(r, baselines) in HEALTH_STATUSES for r in rows)
    out = []
    for row in sorted(rows, key=lambda r: _sort_key(info, r.get("factors") or {}, names)):
        factors = row.get("factors") or {}
        rec: dict[str, Any] = {"run_id": row.get("run_id")}
        rec.update({n: factors.get(n) for n in names})
        rec.update({k: metric_value(row, k) for k, _ in METRICS if health or k not in HEALTH_METRICS})
        if rec["size_bytes"] is not None:
            rec["size_bytes"] = int(rec["size_bytes"])
        rec["status"] = run_status(row, baselines)
        if paper:
            value = paper_psnr(str(info.get("plugin")), factors)
            rec["paper_psnr"] = value
            rec["paper_status"] = paper_status(value)
        rec["error"] = row.get("error")
        out.append(rec)
    return out


def table2(records: Sequence[Mapping[str, Any]], info: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per combination of the non-seed factors: status counts, then mean/std/n over ok runs.

    Args:
        records: `table1` output.
        info: the sweep's sweep.json.
    """
    names = [n for n in factor_names(info) if n != SEED_FACTOR]
    groups: dict[tuple[str, ...], list[Mapping[str, Any]]] = {}
    for rec in records:
        groups.setdefault(tuple(format_value(rec.get(n)) for n in names), []).append(rec)
    paper = uses_paper(info)
    # health columns only where table1 kept them (a plugin that reports a training health)
    health = any("final_loss" in r for r in records)
    statuses = ("ok", "collapsed", "diverged", "failed") if health else ("ok", "failed")
    out = []
    for recs in groups.values():
        first = recs[0]
        g: dict[str, Any] = {n: first.get(n) for n in names}
        g["runs"] = len(recs)
        for status in statuses:
            g[status] = sum(r["status"] == status for r in recs)
        ok = [r for r in recs if r["status"] == "ok"]
        for key in MEAN_METRICS:
            if key in HEALTH_METRICS and not health:
                continue
            vals = [v for v in (_num(r.get(key)) for r in ok) if v is not None and math.isfinite(v)]
            g[f"{key}_mean"] = statistics.fmean(vals) if vals else None
            g[f"{key}_std"] = statistics.stdev(vals) if len(vals) >= 2 else None
            g[f"{key}_n"] = len(vals)
        if paper:
            pv = [r["paper_psnr"] for r in recs if r.get("paper_psnr") is not None]
            pok = [v for v in pv if paper_status(v) == "ok"]
            g["paper_psnr_mean"] = statistics.fmean(pok) if pok else None
            g["paper_psnr_n"] = len(pok)
            g["paper_failed"] = len(pv) - len(pok)  # collapsed or poor, as the paper counts
        out.append(g)
    return out


TABLE2_SHOWN = ("psnr", "ssim", "lpips", "final_loss", "build_s", "chamfer_l1", "fscore", "iou", "query_rate")


def _cell(key: str, value: Any) -> str:
    if value is None:
        return "-"
    if key == "size_bytes" or key.startswith("size_bytes"):
        return format_metric(value, 0) if isinstance(value, int) else f"{value:.0f}"
    digits = dict(METRICS).get(key.split("_mean")[0].split("_std")[0], 4)
    if isinstance(value, float):
        return format_metric(value, digits)
    if isinstance(value, bool | int | str):
        return format_value(value) if not isinstance(value, str) else value
    return str(value)


def _factor_cell(value: Any) -> str:
    return "-" if value is None else format_value(value)


def to_csv(records: Sequence[Mapping[str, Any]]) -> str:
    """CSV of records (the first record's keys as columns; missing empty, inf as "inf")."""
    return records_csv(records, list(records[0]), format_value) if records else ""


def table1_markdown(records: Sequence[Mapping[str, Any]]) -> str:
    if not records:
        return "(no finished runs)\n"
    cols = [c for c in records[0] if c != "run_id"]
    metric_cols = {k for k, _ in METRICS} | {"paper_psnr"}
    body = []
    for rec in records:
        # factor values as given (5e-05, not a rounded metric)
        cells = [_cell(c, rec.get(c)) if c in metric_cols else _factor_cell(rec.get(c)) for c in cols]
        if rec.get("error"):
            cells[cols.index("error")] = str(rec["error"])[:80]
        body.append(cells)
    return markdown_table(cols, body) + "\n"


def table2_markdown(groups: Sequence[Mapping[str, Any]], names: Sequence[str]) -> str:
    """Table 2 with "mean ± std (n)" cells."""
    if not groups:
        return "(no finished runs)\n"
    counts = [k for k in ("runs", "ok", "collapsed", "diverged", "failed") if k in groups[0]]
    shown = [k for k in TABLE2_SHOWN if f"{k}_mean" in groups[0]]
    header = [*names, *counts, *shown]
    paper = "paper_psnr_mean" in groups[0]
    if paper:
        header += ["paper psnr", "paper failed"]
    body = []
    for g in groups:
        cells = [_factor_cell(g.get(n)) for n in names]
        cells += [str(g[k]) for k in counts]
        for key in shown:
            mean, std, n = g.get(f"{key}_mean"), g.get(f"{key}_std"), g.get(f"{key}_n", 0)
            text = _cell(key, mean)
            if mean is not None:
                text += f" ± {_cell(key, std)} (n={n})" if std is not None else f" (n={n})"
            cells.append(text)
        if paper:
            pm = g.get("paper_psnr_mean")
            cells.append(f"{_cell('psnr', pm)} (n={g['paper_psnr_n']})" if pm is not None else "-")
            cells.append(str(g.get("paper_failed")))
        body.append(cells)
    return markdown_table(header, body) + "\n"


def write_tables(root: str | Path, info: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """(Re)write table1/table2 as CSV and Markdown from the folder's rows."""
    folder = SweepFolder(root)
    info = info if info is not None else folder.read_info()
    records = table1(folder.read_rows(), info)
    groups = table2(records, info)
    names = [n for n in factor_names(info) if n != SEED_FACTOR]
    paths = {
        "table1_csv": folder.root / "table1.csv",
        "table1_md": folder.root / "table1.md",
        "table2_csv": folder.root / "table2.csv",
        "table2_md": folder.root / "table2.md",
    }
    write_text(paths["table1_csv"], to_csv(records))
    write_text(paths["table1_md"], table1_markdown(records))
    write_text(paths["table2_csv"], to_csv(groups))
    write_text(paths["table2_md"], table2_markdown(groups, names))
    return paths


# ----------------------------------------------------------------------------- figures


def heatmap_grid(
    records: Sequence[Mapping[str, Any]], info: Mapping[str, Any], value_key: str = "psnr"
) -> tuple[list[str], list[str], list[list[float | None]], list[list[str]]] | None:
    """Mean of `value_key` over ok runs per (first, second) non-seed factor value.

    Returns:
        (row labels, column labels, means (None where no ok run), cell notes), or None when
        the sweep has no non-seed factor. With one factor the grid has one row. A note is
        "k/n coll." (collapsed or diverged) for a plugin that reports a training health, else
        "k/n ok" (a classical map cannot collapse).
    """
    health = any("final_loss" in x for x in records)
    names = [n for n in factor_names(info) if n != SEED_FACTOR]
    if not names:
        return None
    levels = info.get("factors") or {}
    rname, cname = (names[0], names[1]) if len(names) >= 2 else (None, names[0])
    rows = [format_value(v) for v in levels.get(rname, [])] if rname else [""]
    cols = [format_value(v) for v in levels.get(cname, [])]
    means: list[list[float | None]] = []
    notes: list[list[str]] = []
    for r in rows:
        mrow, nrow = [], []
        for c in cols:
            cell = [
                x
                for x in records
                if (rname is None or format_value(x.get(rname)) == r) and format_value(x.get(cname)) == c
            ]
            vals = [
                v
                for v in (_num(x.get(value_key)) for x in cell if x["status"] == "ok")
                if v is not None and math.isfinite(v)
            ]
            mrow.append(statistics.fmean(vals) if vals else None)
            if not cell:
                nrow.append("not run")
            elif health:
                bad = sum(x["status"] in HEALTH_STATUSES for x in cell)
                nrow.append(f"{bad}/{len(cell)} coll.")
            else:
                nrow.append(f"{sum(x['status'] == 'ok' for x in cell)}/{len(cell)} ok")
        means.append(mrow)
        notes.append(nrow)
    return [f"{rname}={r}" if rname else "" for r in rows], [f"{cname}={c}" for c in cols], means, notes


def _paper_grid(info: Mapping[str, Any]) -> tuple[list[list[float | None]], list[list[str]]] | None:
    """The paper's mean PSNR over its non-collapsed seeds, on lr x L (its own grid)."""
    if not uses_paper(info):
        return None
    means, notes = [], []
    for lr in PAPER_GRID["lr"]:
        mrow, nrow = [], []
        for L in PAPER_GRID["num_freqs"]:
            vals = [
                paper_psnr(PAPER_PLUGIN, {"seed": s, "lr": lr, "num_freqs": L}) for s in PAPER_GRID["seed"]
            ]
            ok = [v for v in vals if v is not None and paper_status(v) == "ok"]
            mrow.append(statistics.fmean(ok) if ok else None)
            nrow.append(f"{len(vals) - len(ok)}/{len(vals)} failed")
        means.append(mrow)
        notes.append(nrow)
    return means, notes


# what the heatmap shows, the first that any run measured: (record key, label)
HEATMAP_VALUES = (("psnr", "PSNR dB"), ("fscore", "F-score"))


def figure_heatmap(records: Sequence[Mapping[str, Any]], info: Mapping[str, Any], path: Path) -> Path | None:
    """Heatmap of mean PSNR (ok runs) over the first two non-seed factors; the paper's beside it.

    A plugin that renders no views (no PSNR) is drawn by its F-score instead.
    """
    key, unit = HEATMAP_VALUES[0]
    for k, u in HEATMAP_VALUES:
        if any(_num(r.get(k)) is not None for r in records):
            key, unit = k, u
            break
    grid = heatmap_grid(records, info, key)
    if grid is None or not records:
        return None
    rlabels, clabels, means, notes = grid
    panels = [("ours", rlabels, clabels, means, notes)]
    names = [n for n in factor_names(info) if n != SEED_FACTOR]
    paper = _paper_grid(info)
    if paper is not None and key == "psnr" and names[:2] == ["lr", "num_freqs"]:
        plabels = [f"lr={format_value(v)}" for v in PAPER_GRID["lr"]]
        pcols = [f"num_freqs={v}" for v in PAPER_GRID["num_freqs"]]
        panels.append(("paper (Table 1)", plabels, pcols, paper[0], paper[1]))
    plt = pyplot()
    import numpy as np

    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(5.4 * len(panels), 0.7 * len(rlabels) + 2.4),
        squeeze=False,
        layout="constrained",
    )
    finite = [v for p in panels for row in p[3] for v in row if v is not None]
    vmin, vmax = (min(finite), max(finite)) if finite else (0.0, 1.0)
    if vmin == vmax:
        vmin, vmax = vmin - 1.0, vmax + 1.0
    image = None
    for ax, (title, rl, cl, m, nt) in zip(axes[0], panels, strict=True):
        arr = np.array([[np.nan if v is None else v for v in row] for row in m], float)
        cmap = plt.get_cmap("viridis").with_extremes(bad="#cccccc")  # grey: no ok run in the cell
        image = ax.imshow(np.ma.masked_invalid(arr), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
        ax.set_xticks(range(len(cl)), cl, rotation=30, ha="right")
        ax.set_yticks(range(len(rl)), rl)
        for i, row in enumerate(m):
            for j, v in enumerate(row):
                ax.text(
                    j,
                    i,
                    f"{format_metric(v, 2)}\n{nt[i][j]}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if v is not None and v < (vmin + vmax) / 2 else "black",
                )
        ax.set_title(f"{unit}, mean of ok runs: {title}", fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label=unit)
    return save_figure(fig, path)


def figure_rate_distortion(curves: Mapping[str, Sequence[Mapping[str, Any]]], path: Path) -> Path | None:
    """Size against quality for every plugin's sweep: PSNR (renderers) and Chamfer-L1 (geometry).

    The same panels and units as the run report's size-against-quality figure
    (`figures.QUALITY_PANELS`: size in MB on a log axis, PSNR in dB, Chamfer-L1 in mm).

    Args:
        curves: {plugin: table1 records}; ok runs are drawn as lines (sorted by size),
            collapsed or diverged runs as crosses.
        path: the PNG to write.
    """
    if not any(
        size_and_quality(r, key, scale) is not None
        for recs in curves.values()
        for r in recs
        for key, _, scale, _ in QUALITY_PANELS
    ):
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(QUALITY_PANELS), figsize=(5.5 * len(QUALITY_PANELS), 4.2))
    for ax, (key, label, scale, _) in zip(axes, QUALITY_PANELS, strict=True):
        drawn = False
        for plugin, recs in curves.items():
            drawn |= _draw_curve(ax, plugin, recs, key, scale)
        style_size_axes(ax, label)
        if drawn:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no plugin measured this", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle("Rate-distortion: size against quality")
    return save_figure(fig, path)


def _draw_curve(ax: Any, plugin: str, recs: Sequence[Mapping[str, Any]], key: str, scale: float) -> bool:
    """One plugin's runs on a panel: ok runs as a line by size, the others (collapsed,
    diverged) as crosses; failed runs are left out. Returns whether anything was drawn."""
    pts = [
        (*xy, r["status"])
        for r in recs
        if r["status"] != "failed" and (xy := size_and_quality(r, key, scale)) is not None
    ]
    ok = sorted((x, y) for x, y, s in pts if s == "ok")
    bad = [(x, y) for x, y, s in pts if s != "ok"]
    color = None
    if ok:
        color = ax.plot([p[0] for p in ok], [p[1] for p in ok], "o-", label=plugin)[0].get_color()
    if bad:
        label = f"{plugin} (collapsed)" if not ok else None
        ax.plot([p[0] for p in bad], [p[1] for p in bad], "x", color=color, label=label)
    return bool(pts)


# ----------------------------------------------------------------------------- report
def write_sweep_report(root: str | Path) -> dict[str, Path]:
    """Tables, the heatmap and report.md of one sweep folder; returns the paths written."""
    folder = SweepFolder(root)
    info = folder.read_info()
    paths = write_tables(folder.root, info)
    records = table1(folder.read_rows(), info)
    heat = figure_heatmap(records, info, folder.root / "heatmap.png") if records else None
    if heat is not None:
        paths["heatmap"] = heat
    paths["report"] = write_text(folder.root / "report.md", _report_md(folder, info, records, heat))
    return paths


def _report_md(
    folder: SweepFolder, info: Mapping[str, Any], records: Sequence[Mapping[str, Any]], heat: Path | None
) -> str:
    health = any("final_loss" in r for r in records)
    statuses = ("ok", "collapsed", "diverged", "failed") if health else ("ok", "failed")
    counts = {s: sum(r["status"] == s for r in records) for s in statuses}
    grid = ", ".join(
        f"{k} ∈ {{{', '.join(format_value(v) for v in vs)}}}" for k, vs in (info.get("factors") or {}).items()
    )
    lines = [
        f"# Sweep of {info.get('plugin')}",
        "",
        f"Grid: {grid}; profile {info.get('profile')}; key {info.get('key')}.",
        f"Finished runs: {len(records)} ({', '.join(f'{v} {k}' for k, v in counts.items())}).",
    ]
    if health:
        lines.append(
            f"Constant-prediction baselines (PSNR dB): {_baseline_text(info.get('baselines') or {})}; "
            "a run within 0.05 dB of one is collapsed."
        )
    lines += [
        "",
        "## Table 1: every run",
        "",
        table1_markdown(records),
        "## Table 2: per setting (mean ± std (n) over ok runs)",
        "",
        (folder.root / "table2.md").read_text(),
    ]
    if uses_paper(info):
        lines += [
            "The paper's numbers are its Table 1: 22 runs collapsed to 2.6257 dB and two more "
            "ended far below the rest (10.36, 13.07 dB): 24 of 36 failed. Its mean is over the other 12.",
            "",
        ]
    if heat is not None:
        lines += ["## Heatmap", "", f"![heatmap]({heat.name})", ""]
    return "\n".join(lines)


def _baseline_text(baselines: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} {format_metric(v, 4)}" for k, v in baselines.items()) or "-"


def write_rate_distortion(root: str | Path, folders: Mapping[str, Path]) -> dict[str, Path]:
    """rate_distortion.csv/.md/.png under `root` from each plugin's sweep folder."""
    root = Path(root)
    curves: dict[str, list[dict[str, Any]]] = {}
    flat: list[dict[str, Any]] = []
    for plugin, sub in folders.items():
        f = SweepFolder(sub)
        info = f.read_info()
        recs = table1(f.read_rows(), info)
        curves[plugin] = recs
        factor = factor_names(info)[0] if factor_names(info) else ""
        for r in recs:
            flat.append(
                {"plugin": plugin, "param": factor, "value": r.get(factor)}
                | {k: r.get(k) for k in RATE_DISTORTION_METRICS}
                | {"status": r["status"]}
            )
    paths = {"csv": write_text(root / "rate_distortion.csv", to_csv(flat))}
    header = ["plugin", "param", "value", *RATE_DISTORTION_METRICS, "status"]
    body = [[_factor_cell(r.get(h)) if h == "value" else _cell(h, r.get(h)) for h in header] for r in flat]
    md = "# Rate-distortion\n\n" + (markdown_table(header, body) + "\n" if flat else "(no finished runs)\n")
    fig = figure_rate_distortion(curves, root / "rate_distortion.png")
    if fig is not None:
        paths["figure"] = fig
        md += f"\n![rate-distortion]({fig.name})\n"
    paths["report"] = write_text(root / "rate_distortion.md", md)
    return paths
