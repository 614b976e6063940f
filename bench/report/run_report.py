"""The report of a run: `report.md` and a self-contained `report.html`.

Both hold the results table, the paper's table of sizes and build times beside ours (with the
ratios the paper drew, recomputed from our numbers), and four figures drawn with matplotlib's
Agg backend: size bars, build-time bars (log scale), size against quality (Pareto front) and
held-out views rendered by every representation beside the ground truth. The Markdown links
the PNGs under `figures/`; the HTML embeds them as base64, so it can be mailed on its own.
Everything is read from the run folder: a report can be written again without rebuilding.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.report import online
from repbench.bench.report.figures import (
    QUALITY_PANELS,
    pyplot,
    save_figure,
    size_and_quality,
    style_size_axes,
)
from repbench.bench.report.paper import (
    CLAIMS,
    MB,
    PAPER_NERF_TABLE_TIME_S,
    PAPER_ROWS,
    image_size_text,
    paper_caveats,
)
from repbench.bench.report.tables import PAGE_CSS, Cell, Link, html_table, markdown_table
from repbench.bench.results import (
    STATUS_NOT_APPLICABLE,
    STATUS_OK,
    ResultRow,
    RunFolder,
    is_failure,
    not_applicable_text,
)
from repbench.core.atomic import write_text
from repbench.core.errors import InputError
from repbench.core.metrics import format_metric
from repbench.datasets.formats import MAX_IMAGE_SIDE

# (header, cell function) columns; a cell function gets the row and returns text or a Link
Column = tuple[str, Callable[[Mapping[str, Any]], Cell]]


def _num(row: Mapping[str, Any], key: str) -> float | None:
    """A numeric field of a row as float, None when missing or not a number."""
    v = row.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v)


def _metric(key: str, digits: int, scale: float = 1.0) -> Callable[[Mapping[str, Any]], Cell]:
    def cell(row: Mapping[str, Any]) -> Cell:
        v = _num(row, key)
        return format_metric(v / scale if v is not None else row.get(key), digits)

    return cell


def _status(row: Mapping[str, Any]) -> Cell:
    """ok, "not applicable: <reason>" (the plugin's own words) or FAILED."""
    if row.get("status") == STATUS_NOT_APPLICABLE:
        return not_applicable_text(row)
    return str(row.get("status")) if row.get("status") == STATUS_OK else "FAILED"


def _status_short(row: Mapping[str, Any]) -> Cell:
    """The terminal table's status: the reason of a not-applicable row is listed below it."""
    return "not applicable" if row.get("status") == STATUS_NOT_APPLICABLE else _status(row)


def _psnr_headline(row: Mapping[str, Any]) -> Cell:
    """Mean of the per-view PSNR "± std" (the spread over test views), "(collapsed)" flagged.

    The row is in today's fields: an older run's rows were upgraded when read
    (`results.upgrade_row`)."""
    mean, std = _num(row, "psnr"), _num(row, "psnr_std")
    text = format_metric(mean, 2)
    if std is not None and text != "-":
        text += f" ± {format_metric(std, 2)}"
    return f"{text} (collapsed)" if row.get("collapsed") else text


def _psnr_extrap(row: Mapping[str, Any]) -> Cell:
    """Mean of the per-view PSNR on the extrapolation views "± std", as `_psnr_headline`."""
    text = format_metric(_num(row, "psnr_extrap"), 2)
    std = _num(row, "psnr_std_extrap")
    return f"{text} ± {format_metric(std, 2)}" if std is not None and text != "-" else text


def _psnr_pooled(row: Mapping[str, Any]) -> Cell:
    return format_metric(_num(row, "psnr_pooled"), 2)


def _over_baseline(row: Mapping[str, Any]) -> Cell:
    """peak_rss_bytes - baseline_rss_bytes in MB: what the build itself added."""
    peak, base = _num(row, "peak_rss_bytes"), _num(row, "baseline_rss_bytes")
    if peak is None or base is None:
        return "-"
    return format_metric((peak - base) / MB, 0)


def map_link(row: Mapping[str, Any]) -> Cell:
    """The saved map as a link relative to the run folder; plain text when it lies outside."""
    name = row.get("map_file")
    if not isinstance(name, str) or not name:
        return "-"
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts:
        return name  # not inside the run folder: a link would break when the folder moves
    return Link(rel.name, rel.as_posix())


NAME_COLUMNS: tuple[Column, ...] = (("plugin", lambda r: str(r.get("name"))), ("status", _status))
COST_COLUMNS: tuple[Column, ...] = (
    ("size", lambda r: size_text(r.get("size_bytes"))),
    ("build s", _metric("build_s", 2)),
    ("CPU s", _metric("cpu_s", 2)),
    ("eval s", _metric("eval_s", 2)),
    ("peak RSS MB", _metric("peak_rss_bytes", 0, MB)),
    ("over baseline MB", _over_baseline),
    ("query Mpt/s", _metric("query_rate", 3, MB)),
)
IMAGE_COLUMNS: tuple[Column, ...] = (
    ("PSNR dB (mean ± std)", _psnr_headline),
    ("PSNR pooled dB", _psnr_pooled),
    ("PSNR obj dB", _metric("psnr_object", 2)),
    ("PSNR obj pooled dB", _metric("psnr_object_pooled", 2)),
    ("SSIM", _metric("ssim", 4)),
    ("LPIPS", _metric("lpips", 4)),
)
# the views off the camera path, beside the test views (only where a capture has them)
EXTRAPOLATION_COLUMNS: tuple[Column, ...] = (
    ("PSNR extrap dB (mean ± std)", _psnr_extrap),
    ("PSNR extrap pooled dB", _metric("psnr_pooled_extrap", 2)),
    ("PSNR extrap obj dB", _metric("psnr_object_extrap", 2)),
    ("SSIM extrap", _metric("ssim_extrap", 4)),
    ("LPIPS extrap", _metric("lpips_extrap", 4)),
)
DEPTH_COLUMNS: tuple[Column, ...] = (
    ("depth abs rel", _metric("depth_abs_rel", 4)),
    ("depth RMSE mm", _metric("depth_rmse", 1, 1e-3)),
    ("depth δ<1.25", _metric("depth_delta_1_25", 3)),
    ("depth coverage", _metric("depth_coverage", 3)),
)
GEOMETRY_COLUMNS: tuple[Column, ...] = (
    ("surface", lambda r: str(r.get("geometry_reference") or "-")),
    ("Chamfer mm", _metric("chamfer_l1", 2, 1e-3)),
    ("F-score", _metric("fscore", 3)),
    ("precision", _metric("precision", 3)),
    ("recall", _metric("recall", 3)),
    ("Chamfer whole mm", _metric("chamfer_l1_whole", 2, 1e-3)),
    ("F-score whole", _metric("fscore_whole", 3)),
    ("precision whole", _metric("precision_whole", 3)),
    ("recall whole", _metric("recall_whole", 3)),
    ("IoU", _metric("iou", 3)),
)


def _signed(row: Mapping[str, Any]) -> Cell:
    """Whether a row's distance is signed; "-" for a map without distance."""
    if not isinstance(row.get("distance_signed"), bool):
        return "-"
    return "signed" if row["distance_signed"] else "unsigned"


DISTANCE_COLUMNS: tuple[Column, ...] = (
    ("distance", _signed),
    ("distance MAE mm", _metric("distance_mae", 2, 1e-3)),
    ("p95 mm", _metric("distance_p95", 2, 1e-3)),
    ("MAE < 10 cm mm", _metric("distance_mae_near", 2, 1e-3)),
    ("unsafe free < 5 cm", _metric("distance_unsafe_free", 4)),
    ("distance Mpt/s", _metric("distance_rate", 3, MB)),
)
# the terminal's one table: the headline of each group
TABLE_COLUMNS: tuple[Column, ...] = (
    NAME_COLUMNS[0],
    ("status", _status_short),
    *COST_COLUMNS,
    *IMAGE_COLUMNS[:3],
    IMAGE_COLUMNS[4],
    IMAGE_COLUMNS[5],
    GEOMETRY_COLUMNS[1],
    GEOMETRY_COLUMNS[2],
    GEOMETRY_COLUMNS[5],
    GEOMETRY_COLUMNS[6],
    GEOMETRY_COLUMNS[9],
    DISTANCE_COLUMNS[1],
)
GEOMETRY_NOTE = (
    "Chamfer-L1, F-score, precision and recall (surface: visible) compare with the ground-truth "
    "surface seen by at least one camera of the capture; the 'whole' columns compare with the "
    "whole simulator mesh, surfaces no camera saw included. IoU is on the ground-truth occupancy grid."
)
DEPTH_NOTE = (
    "The rendered depth of the held-out views against the capture's depth (the sensor's, or the "
    "simulator's), on the pixels both have: abs rel = mean |d - d*| / d*, RMSE, and the share "
    "with max(d / d*, d* / d) < 1.25; the mean over the views with depth. coverage: the share of "
    "the capture's depth pixels the map renders a depth on."
)
NO_GROUND_TRUTH = (
    "Not available: the capture carries no ground-truth geometry (a recorded sequence or image "
    "set, not a simulator's); the held-out depth above is what measures its geometry."
)
DISTANCE_NOTE = (
    "Distance to the nearest surface against the exact distance to the simulator's mesh, at "
    "points half uniform in the scene bounds and half within 10 cm of the seen surface; signed "
    "maps by |d|. MAE < 10 cm: points truly within 10 cm. unsafe free: of the points truly "
    "within 5 cm (a robot's radius), the fraction the map puts 5 cm or more away."
)
MEMORY_NOTE = (
    "build s (wall) and CPU s (all threads) time the build; eval s is the wall time of the "
    "measurements after it (the query, renders, surface points and distance). "
    "peak RSS is the build's own high-water mark; over baseline is that peak less the child's "
    "memory before the build (the captures and libraries it had loaded)."
)


# ----------------------------------------------------------------------------- tables
def size_text(n: Any) -> str:
    """Bytes as text in decimal units ("184 B", "12.3 kB", "4.50 MB"), "-" when missing."""
    if not isinstance(n, int | float) or isinstance(n, bool):
        return "-"
    if n < 1e3:
        return f"{int(n)} B"
    if n < 1e6:
        return f"{n / 1e3:.1f} kB"
    return f"{n / 1e6:.2f} MB"


def cells_of(rows: Sequence[ResultRow], columns: tuple[Column, ...]) -> tuple[list[str], list[list[Cell]]]:
    """Header and cells of `columns` over `rows`.

    A not-applicable row has no measurement: in a table without a status column its first
    cell after the plugin's name says "not applicable" (the Cost table gives the reason).
    """
    header = [h for h, _ in columns]
    body = [[fn(r) for _, fn in columns] for r in rows]
    if "status" not in header and len(header) > 1:
        for r, cells in zip(rows, body, strict=True):
            if r.get("status") == STATUS_NOT_APPLICABLE:
                cells[1] = "not applicable"
    return header, body


def _text(cell: Cell) -> str:
    return cell.text if isinstance(cell, Link) else cell


def has_extrapolation(rows: Sequence[ResultRow]) -> bool:
    """Whether any row was scored on extrapolation views (a capture with views off its path)."""
    return any(isinstance(r.get("extrap_views"), int) and r["extrap_views"] > 0 for r in rows)


def table_cells(rows: Sequence[ResultRow]) -> tuple[list[str], list[list[str]]]:
    """Header and text cells of the terminal's results table ("inf" for infinite, "-" for missing);
    PSNR and SSIM on the extrapolation views follow the test views' where a row has them."""
    columns = TABLE_COLUMNS
    if has_extrapolation(rows):
        at = len(NAME_COLUMNS) + len(COST_COLUMNS) + 4  # after the test views' PSNR and SSIM
        columns = (*columns[:at], EXTRAPOLATION_COLUMNS[0], EXTRAPOLATION_COLUMNS[3], *columns[at:])
    header, body = cells_of(rows, columns)
    return header, [[_text(c) for c in r] for r in body]


def format_table(rows: Sequence[ResultRow]) -> str:
    """The results table as fixed-width text for a terminal, failures listed below it."""
    header, body = table_cells(rows)
    widths = [max(len(x) for x in col) for col in zip(header, *body, strict=True)]
    lines = [
        "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)),
        "  ".join("-" * w for w in widths),
    ]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    failed = [r for r in rows if is_failure(r)]
    skipped = [r for r in rows if r.get("status") == STATUS_NOT_APPLICABLE]
    if failed or skipped:
        lines.append("")
        lines += [f"{r['name']} {not_applicable_text(r)}" for r in skipped]
        lines += [f"{r['name']} failed: {r.get('error')}" for r in failed]
    return "\n".join(lines)


def result_tables(
    rows: Sequence[ResultRow], ground_truth: bool = True
) -> list[tuple[str, tuple[list[str], list[list[Cell]]], str]]:
    """The report's tables: (title, (header, cells), note below it) for cost, images, depth,
    geometry; `ground_truth` False (a recorded capture): geometry and distance say "not available"."""
    cost = (*NAME_COLUMNS, *COST_COLUMNS, ("map", map_link))
    geometry_note, distance_note = (GEOMETRY_NOTE, DISTANCE_NOTE) if ground_truth else (NO_GROUND_TRUTH,) * 2
    tables = [
        ("Cost", cells_of(rows, cost), MEMORY_NOTE),
        ("Held-out views", cells_of(rows, (NAME_COLUMNS[0], *IMAGE_COLUMNS)), PSNR_NOTE),
        ("Held-out depth", cells_of(rows, (NAME_COLUMNS[0], *DEPTH_COLUMNS)), DEPTH_NOTE),
        ("Geometry", cells_of(rows, (NAME_COLUMNS[0], *GEOMETRY_COLUMNS)), geometry_note),
        ("Distance", cells_of(rows, (NAME_COLUMNS[0], *DISTANCE_COLUMNS)), distance_note),
    ]
    if has_extrapolation(rows):
        both = (NAME_COLUMNS[0], IMAGE_COLUMNS[0], IMAGE_COLUMNS[4], *EXTRAPOLATION_COLUMNS)
        tables.insert(2, ("Interpolation and extrapolation views", cells_of(rows, both), EXTRAPOLATION_NOTE))
    return tables


PSNR_NOTE = (
    "PSNR is the mean of the per-view PSNR over the held-out views, ± their standard deviation "
    "(as nerfstudio and NerfBaselines report); pooled is one PSNR of all views' pixels together. "
    "obj: the object's pixels only."
)
EXTRAPOLATION_NOTE = (
    "Interpolation: the test views, every k-th frame of the camera path (train frames on both "
    "sides). Extrapolation: views off the path (the camera turned about the vertical, what a "
    "robot sees when it turns), never trained on; the same metrics on them."
)
# per-view columns up to this many test views; more get min, median and max only
MAX_VIEW_COLUMNS = 16


def per_view_psnr(rows: Sequence[ResultRow], views: list[int]) -> tuple[list[str], list[list[Cell]]] | None:
    """Each plugin's PSNR on each held-out view (`psnr_views`), with min and max; None when no row has them.

    Args:
        rows: result rows; `psnr_views` is a list in the order of the capture's test views.
        views: the capture's test view indices (column labels), [] when unknown.
    """
    have = [r for r in rows if isinstance(r.get("psnr_views"), list) and r["psnr_views"]]
    if not have:
        return None
    n = max(len(r["psnr_views"]) for r in have)
    labels = [f"view {v}" for v in views] if len(views) == n else [f"#{i}" for i in range(n)]
    show = n <= MAX_VIEW_COLUMNS
    header = ["plugin", "min", "max", *(labels if show else [])]
    body: list[list[Cell]] = []
    for r in have:
        vals = [float(v) if isinstance(v, int | float) else math.nan for v in r["psnr_views"]]
        finite = [v for v in vals if not math.isnan(v)]
        cells: list[Cell] = [str(r["name"])]
        cells += [format_metric(min(finite), 2), format_metric(max(finite), 2)] if finite else ["-", "-"]
        if show:
            cells += [format_metric(v, 2) for v in vals] + ["-"] * (n - len(vals))
        body.append(cells)
    return header, body


def _ok(rows: Sequence[ResultRow]) -> dict[str, ResultRow]:
    return {r["name"]: r for r in rows if r.get("status") == STATUS_OK}


NOT_SELECTED = "not selected"
NOT_MEASURED = "not measured (a plugin is missing or failed)"


def selected_plugins(info: dict[str, Any], rows: Sequence[ResultRow]) -> set[str] | None:
    """The plugins the run set out to build: run_info's `plugins` and every plugin with a row.

    None when the run records no selection (an older run.json): then every plugin counts as selected.
    """
    listed = info.get("plugins")
    if not isinstance(listed, list):
        return None
    names = {str(p.get("name")) for p in listed if isinstance(p, dict)}
    return names | {str(r.get("name")) for r in rows}


def _absent(plugin: str, selected: set[str] | None) -> str:
    """Why a paper row has no number of ours: left out by the user, or missing/failed."""
    return NOT_SELECTED if selected is not None and plugin not in selected else NOT_MEASURED


def paper_comparison(
    rows: Sequence[ResultRow], selected: set[str] | None = None
) -> tuple[list[str], list[list[str]]]:
    """The paper's sizes and times beside ours, one line per paper row.

    Args:
        rows: result rows.
        selected: the plugins the run selected (`selected_plugins`); None: all.
    """
    ours = _ok(rows)
    header = [
        "paper row",
        "plugin",
        "paper MB",
        "ours MB",
        "ours / paper",
        "paper s",
        "ours s",
        "ours / paper",
    ]
    body = []
    for p in PAPER_ROWS:
        r = ours.get(p.plugin)
        if r is None:
            why = _absent(p.plugin, selected)
            body.append([p.label, p.plugin, f"{p.size_mb:g}", why, "-", f"{p.time_s:g}", why, "-"])
            continue
        size = r.get("size_bytes")
        t = r.get("build_s")
        size_mb = size / MB if isinstance(size, int | float) else None
        body.append(
            [
                p.label,
                p.plugin,
                f"{p.size_mb:g}",
                format_metric(size_mb, 3),
                _ratio_text(size_mb, p.size_mb),
                f"{p.time_s:g}",
                format_metric(t, 2),
                _ratio_text(t, p.time_s),
            ]
        )
    return header, body


def paper_claims(rows: Sequence[ResultRow], selected: set[str] | None = None) -> list[dict[str, Any]]:
    """The paper's two ratios and ours: [{"claim", "paper", "paper_alt", "ours", "missing", "text"}].

    "missing" is None when ours is measured, else why not (`NOT_SELECTED` naming the plugins
    left out with --plugin, or `NOT_MEASURED`).
    """
    ours = _ok(rows)
    paper = {p.plugin: p for p in PAPER_ROWS}
    out = []
    for key, text, num, den, what in CLAIMS:
        field = "size_bytes" if what == "size" else "build_s"
        pn, pd = paper[num], paper[den]
        p_val = (pn.size_mb / pd.size_mb) if what == "size" else (PAPER_NERF_TABLE_TIME_S / pd.time_s)
        alt = None if what == "size" else pn.time_s / pd.time_s
        a, b = ours.get(num, {}).get(field), ours.get(den, {}).get(field)
        o_val = a / b if isinstance(a, int | float) and isinstance(b, int | float) and b > 0 else None
        left_out = [n for n in (num, den) if _absent(n, selected) == NOT_SELECTED]
        missing = None
        if o_val is None:
            missing = f"{NOT_SELECTED} ({', '.join(left_out)})" if left_out else NOT_MEASURED
        out.append(
            {
                "claim": key,
                "paper": p_val,
                "paper_alt": alt,
                "ours": o_val,
                "missing": missing,
                "text": text.format(r=format_metric(o_val, 1) if o_val is not None else "?"),
            }
        )
    return out


def _ratio_text(ours: float | None, paper: float) -> str:
    if ours is None or paper <= 0:
        return "-"
    return f"{ours / paper:.3g}x"


def claims_lines(claims: list[dict[str, Any]]) -> list[str]:
    """One line per claim of `paper_claims`: the paper's ratio and ours, or why ours is missing."""
    lines = []
    for c in claims:
        alt = f" ({c['paper_alt']:.1f}x with the text's 1808.33 s)" if c["paper_alt"] else ""
        if c["ours"] is None:
            ours = c.get("missing") or NOT_MEASURED
        elif c["ours"] < 1:
            ours = f"{c['ours']:.2f}x, the opposite way round ({1 / c['ours']:.2f}x)"
        else:
            ours = f"{c['ours']:.2f}x"
        lines.append(f"{c['claim']}: paper {c['paper']:.2f}x{alt}; ours {ours}")
    return lines


def caveat_text(caveats: list[str]) -> str:
    """The label above the paper's table when the run is not the paper's protocol."""
    return (
        "Not comparable with the paper: this run differs from its protocol ("
        + "; ".join(caveats)
        + "). The paper's numbers are set beside ours for orientation only; the ratios below do "
        "not test its conclusion."
    )


def incomplete_text(info: dict[str, Any], rows: Sequence[ResultRow]) -> str | None:
    """The warning at the top of an interrupted run's report; None for a run that finished."""
    if info.get("interrupted") is not True:
        return None
    selected = selected_plugins(info, rows) or set()
    done = {str(r.get("name")) for r in rows}
    missing = sorted(selected - done)
    left = f"; no result for {', '.join(missing)}" if missing else ""
    return (
        f"Incomplete run: it was interrupted before it finished ({len(done)} of "
        f"{len(selected | done)} selected plugins have a result{left}). Run it again for the whole table."
    )


# ----------------------------------------------------------------------------- figures


def figure_bars(
    rows: Sequence[Mapping[str, Any]],
    path: Path,
    key: str,
    label: str,
    *,
    log: bool,
    paper: dict[str, float] | None = None,
    scale: float = 1.0,
) -> Path | None:
    """Bar chart of `key` per plugin, paper values as markers beside; None when nothing to draw."""
    data = [
        (r["name"], float(r[key]) / scale)
        for r in rows
        if r.get("status") == STATUS_OK and isinstance(r.get(key), int | float) and r[key] > 0
    ]
    if not data:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(data) + 2), 3.4))
    names = [n for n, _ in data]
    xs = range(len(data))
    ax.bar(xs, [v for _, v in data], color="#4c72b0", label="ours")
    if paper:
        px = [i for i, n in enumerate(names) if n in paper]
        if px:
            ax.scatter(
                px,
                [paper[names[i]] for i in px],
                marker="_",
                s=600,
                color="#c44e52",
                linewidths=2.5,
                label="paper",
                zorder=3,
            )
            ax.legend(fontsize=8)
    for i, (_, v) in enumerate(data):
        ax.annotate(f"{v:.3g}", (i, v), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(list(xs), names, rotation=20, ha="right")
    ax.set_ylabel(label)
    if log:
        ax.set_yscale("log")
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def pareto_front(points: list[tuple[float, float]], higher_better: bool = True) -> list[int]:
    """Indices of the (size, quality) points no other point beats on both (smaller size, better quality)."""
    front = []
    for i, (s, q) in enumerate(points):
        dominated = False
        for j, (s2, q2) in enumerate(points):
            better = q2 >= q if higher_better else q2 <= q
            strictly = (s2 < s) or (q2 > q if higher_better else q2 < q)
            if j != i and s2 <= s and better and strictly:
                dominated = True
                break
        if not dominated:
            front.append(i)
    return front


def _label_offset(
    x: float, y: float, xs: list[float], ys: list[float]
) -> tuple[tuple[float, float], str, str]:
    """Where a point's name goes so it stays inside its panel: (offset in points, ha, va).

    Points in the right half (of the log size axis) get their label on the left, points in
    the top half below them; so no label runs past the panel's right edge into the next panel
    or off its top.
    """
    lx = [math.log10(v) for v in xs]
    mid_x = (min(lx) + max(lx)) / 2
    mid_y = (min(ys) + max(ys)) / 2
    right = len(xs) > 1 and math.log10(x) > mid_x
    top = len(ys) > 1 and y > mid_y
    dx, ha = (-7.0, "right") if right else (7.0, "left")
    dy, va = (-7.0, "top") if top else (7.0, "bottom")
    return (dx, dy), ha, va


def figure_pareto(rows: Sequence[ResultRow], path: Path) -> Path | None:
    """Size against quality: PSNR (renderers), Chamfer-L1 (surfaces) and distance error (maps
    with `distance`), Pareto front marked."""
    used = []
    for key, label, scale, hb in QUALITY_PANELS:
        pts = [
            (r["name"], *xy)
            for r in rows
            if r.get("status") == STATUS_OK and (xy := size_and_quality(r, key, scale)) is not None
        ]
        if pts:
            used.append((key, label, hb, pts))
    if not used:
        return None
    plt = pyplot()
    # constrained layout keeps titles, tick labels and legends inside the figure
    fig, axes = plt.subplots(
        1, len(used), figsize=(6.0 * len(used), 4.2), squeeze=False, layout="constrained"
    )
    for ax, (_, label, hb, pts) in zip(axes[0], used, strict=True):
        front = pareto_front([(s, q) for _, s, q in pts], higher_better=hb)
        xs, ys = [s for _, s, _ in pts], [q for _, _, q in pts]
        for i, (name, s, q) in enumerate(pts):
            on = i in front
            ax.scatter([s], [q], s=60, color="#dd8452" if on else "#4c72b0", zorder=3)
            offset, ha, va = _label_offset(s, q, xs, ys)
            ax.annotate(name, (s, q), textcoords="offset points", xytext=offset, ha=ha, va=va, fontsize=8)
        fp = sorted((pts[i][1], pts[i][2]) for i in front)
        if len(fp) > 1:
            ax.plot([p[0] for p in fp], [p[1] for p in fp], "--", color="#dd8452", label="Pareto front")
            ax.legend(fontsize=8, loc="lower right" if hb else "upper right")
        style_size_axes(ax, label)
        # room around the points for their labels (the log axis pads in decades)
        ax.margins(x=0.2, y=0.18)
    return save_figure(fig, path)


# a saved render is a held-out view of the capture, at most the capture's largest side
MAX_RENDER_SIDE = MAX_IMAGE_SIDE


def _render_image(path: Path) -> Any:
    """The RGB pixels of a saved render, its size checked from the PNG header before decoding
    (a header claiming 60000x60000 would make Pillow allocate gigabytes, or raise its
    DecompressionBombError).

    Raises:
        InputError: not an image, or larger than any render repbench writes.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            w, h = im.size
            if max(w, h) > MAX_RENDER_SIDE:
                raise InputError(
                    f"{path}: a render of {w}x{h} pixels, over the {MAX_RENDER_SIDE} a capture holds"
                )
            return im.convert("RGB")
    except InputError:
        raise
    except Image.DecompressionBombError as exc:  # Image.open refuses the header itself
        raise InputError(
            f"{path}: a render larger than the {MAX_RENDER_SIDE}x{MAX_RENDER_SIDE} a capture holds ({exc})"
        ) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable render ({type(exc).__name__}: {exc})") from None


def figure_views(folder: RunFolder, rows: Sequence[ResultRow], views: list[int], path: Path) -> Path | None:
    """Grid: one row per held-out view, ground truth first, then every plugin that rendered it."""
    names = [r["name"] for r in rows if folder.render_path(r["name"], views[0]).is_file()] if views else []
    if not views or not folder.render_path("ground_truth", views[0]).is_file():
        return None
    cols = ["ground_truth", *names]
    plt = pyplot()
    fig, axes = plt.subplots(
        len(views), len(cols), figsize=(1.9 * len(cols), 1.9 * len(views) + 0.3), squeeze=False
    )
    for r, v in enumerate(views):
        for c, name in enumerate(cols):
            ax = axes[r][c]
            p = folder.render_path(name, v)
            if p.is_file():
                ax.imshow(_render_image(p), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(name.replace("_", " "), fontsize=9)
            if c == 0:
                ax.set_ylabel(f"view {v}", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def write_figures(folder: RunFolder, rows: Sequence[ResultRow]) -> dict[str, Path]:
    """Draw the report's figures into figures/; returns {key: path} of those with data."""
    info = folder.read_run_info()
    fdir = folder.figures_dir
    paper_mb = {p.plugin: p.size_mb for p in PAPER_ROWS}
    paper_s = {p.plugin: p.time_s for p in PAPER_ROWS}
    made = {
        "size": figure_bars(
            rows,
            fdir / "size.png",
            "size_bytes",
            "size on disk, MB (log)",
            log=True,
            paper=paper_mb,
            scale=MB,
        ),
        "build_time": figure_bars(
            rows, fdir / "build_time.png", "build_s", "build wall time, s (log)", log=True, paper=paper_s
        ),
        "pareto": figure_pareto(rows, fdir / "pareto.png"),
        "views": figure_views(folder, rows, list(info.get("render_views", [])), fdir / "views.png"),
        "online": online.figure_curves(folder.root, rows, fdir / "online.png"),
    }
    return {k: v for k, v in made.items() if v is not None}


FIGURE_TITLES = {
    "size": "Size on disk, log scale (bars: ours; red marks: the paper)",
    "build_time": "Build time, log scale (bars: ours; red marks: the paper)",
    "pareto": "Size against quality",
    "views": "Held-out views: ground truth, then every representation",
    "online": "Online mapping: quality at checkpoints (against frames and mapper seconds), memory, size, latency",
}


# ----------------------------------------------------------------------------- documents
def _workers_text(workers: Any) -> str:
    """How many plugins built at once (run.json "workers"; older runs: one)."""
    if not isinstance(workers, int) or workers <= 1:
        return "1 (each plugin measured alone)"
    return f"{workers} (each in its own process; its timings shared the machine with another build)"


def _context(folder: RunFolder) -> dict[str, Any]:
    info = folder.read_run_info()
    env = folder.read_environment()
    rows = folder.read_rows()
    caps = info.get("captures", {})
    meta = caps.get("metadata", {}) or {}
    baselines = info.get("baselines", {}) or {}
    notes = sorted({note for r in rows if (note := r.get("lpips_note"))})
    rss = sorted({str(r["rss_method"]) for r in rows if r.get("rss_method")})
    git = env.get("git", {}) or {}
    facts = [
        (
            "captures",
            f"{caps.get('path', '?')} ({meta.get('object', 'object ?')}, {caps.get('views', '?')} views "
            f"of {image_size_text(caps.get('image_size'))}, {len(caps.get('test', []))} held out)",
        ),
        ("profile", str(info.get("profile", "?"))),
        ("plugins at once", _workers_text(info.get("workers"))),
        (
            "machine",
            f"{env.get('cpu', '?')}, {env.get('usable_cpus', '?')} CPUs, "
            f"GPU: {', '.join(g['name'] for g in env.get('gpus', [])) or 'none'}",
        ),
        ("commit", f"{git.get('commit') or 'unknown'}{' (dirty)' if git.get('dirty') else ''}"),
        (
            "constant baselines",
            ", ".join(f"{k} colour {format_metric(v, 2)} dB" for k, v in baselines.items()) or "-",
        ),
    ]
    ground_truth = caps.get("ground_truth") is not False  # older run.json files: True
    if not ground_truth:
        facts.append(("geometry", "not available: the capture carries no ground truth"))
    if rss:
        facts.append(("memory", "; ".join(rss)))
    if notes:
        facts.append(("LPIPS", "; ".join(notes)))
    selected = selected_plugins(info, rows)
    return {
        "info": info,
        "env": env,
        "rows": rows,
        "facts": facts,
        "ground_truth": ground_truth,
        "selected": selected,
        "caveats": paper_caveats(info),
        "incomplete": incomplete_text(info, rows),
        "per_view": per_view_psnr(rows, [int(v) for v in caps.get("test", []) if isinstance(v, int)]),
    }


def suite_link(info: Mapping[str, Any]) -> tuple[str, str] | None:
    """(words, relative link) of the suite page of a run that is one case and seed of a suite
    (run.json's "suite": {"case", "seed", "report"}); None for a run of its own."""
    suite = info.get("suite")
    if not isinstance(suite, Mapping) or not isinstance(suite.get("report"), str):
        return None
    return f"case {suite.get('case')}, seed {suite.get('seed')} of a suite", str(suite["report"])


def paper_left_out(selected: set[str] | None) -> str | None:
    """Why the report has no paper section, or None when it has one.

    A run that selected none of the paper's plugins (one third-party map, say) would show the
    paper's table with every cell of ours "not selected" and no ratio: nothing to compare, so
    the section is left out and this one line says why. None `selected` (an older run.json
    without a selection) keeps the section.
    """
    paper_plugins = sorted({p.plugin for p in PAPER_ROWS})
    if selected is None or selected & set(paper_plugins):
        return None
    return (
        f"The paper's table is left out: this run selected none of its plugins ({', '.join(paper_plugins)})."
    )


def _paper_markdown(rows: Sequence[ResultRow], ctx: dict[str, Any]) -> list[str]:
    """report.md lines of the paper section: its table and ratios, or one line why it is left out."""
    why = paper_left_out(ctx["selected"])
    if why is not None:
        return [why, ""]
    out = [f"## {_paper_heading(ctx['caveats'])}", ""]
    if ctx["caveats"]:
        out += [f"**{caveat_text(ctx['caveats'])}**", ""]
    out += [markdown_table(*paper_comparison(rows, ctx["selected"])), ""]
    out += [_claims_intro(ctx["caveats"]), ""]
    return out + [f"- {line}" for line in claims_lines(paper_claims(rows, ctx["selected"]))] + [""]


def _paper_html(rows: Sequence[ResultRow], ctx: dict[str, Any]) -> list[str]:
    """report.html parts of the paper section (see `_paper_markdown`)."""
    esc = html.escape
    why = paper_left_out(ctx["selected"])
    if why is not None:
        return [f'<p id="paper-left-out">{esc(why)}</p>']
    parts = [f"<h2>{esc(_paper_heading(ctx['caveats']))}</h2>"]
    if ctx["caveats"]:
        parts.append(f'<p class="caveat" id="caveat">{esc(caveat_text(ctx["caveats"]))}</p>')
    parts += [
        html_table(*paper_comparison(rows, ctx["selected"])),
        f"<p>{esc(_claims_intro(ctx['caveats']))}</p><ul>",
    ]
    parts += [f"<li>{esc(line)}</li>" for line in claims_lines(paper_claims(rows, ctx["selected"]))]
    return [*parts, "</ul>"]


def _paper_heading(caveats: list[str]) -> str:
    return "The paper's table beside ours" + (" (not comparable)" if caveats else "")


def _claims_intro(caveats: list[str]) -> str:
    tail = " (not comparable with the paper: see above)" if caveats else ""
    return f"The paper's conclusion, recomputed from our numbers{tail}:"


def render_markdown(
    folder: RunFolder, figures: dict[str, Path], view: tuple[Path | None, str | None] = (None, None)
) -> str:
    """report.md text; figures, saved maps and the 3D page (`view`, from `write_view_page`) are
    linked relative to the run folder."""
    ctx = _context(folder)
    rows = ctx["rows"]
    out = ["# repbench run report", ""]
    if ctx["incomplete"]:
        out += [f"> **{ctx['incomplete']}**", ""]
    out += [f"- **{k}**: {v}" for k, v in ctx["facts"]]
    suite = suite_link(ctx["info"])
    if suite is not None:
        out += [f"- **suite**: {suite[0]}: [{suite[1]}]({suite[1]})"]
    out += ["", "## Results", ""]
    if view[0] is not None:
        out += [f"3D view of every saved map (offline, viser): [{view[0].name}]({view[0].name})", ""]
    elif view[1]:
        out += [f"No 3D view: {view[1]}", ""]
    for title, table, note in result_tables(rows, ctx["ground_truth"]):
        out += [f"### {title}", "", markdown_table(*table), "", note, ""]
    if ctx["per_view"] is not None:
        out += ["### PSNR per held-out view (dB)", "", markdown_table(*ctx["per_view"]), ""]
    out += online.markdown_section(rows)
    skipped = [r for r in rows if r.get("status") == STATUS_NOT_APPLICABLE]
    if skipped:
        out += ["Not applicable (not built):", ""]
        out += [f"- `{r['name']}`: {not_applicable_text(r)}" for r in skipped] + [""]
    failed = [r for r in rows if is_failure(r)]
    if failed:
        out += ["Failed:", ""] + [f"- `{r['name']}`: {r.get('error')}" for r in failed] + [""]
    collapsed = [r["name"] for r in rows if r.get("collapsed")]
    if collapsed:
        out += [f"Collapsed (PSNR within 0.05 dB of a constant prediction): {', '.join(collapsed)}", ""]
    out += _paper_markdown(rows, ctx)
    out += ["## Figures", ""]
    for key, p in figures.items():
        out += [f"### {FIGURE_TITLES[key]}", "", f"![{key}]({p.relative_to(folder.root).as_posix()})", ""]
    return "\n".join(out)


_CSS = (
    PAGE_CSS
    + """
.failed{color:#b00}
.warning{border:2px solid #b00;background:#fff3f3;padding:.6em 1em;font-weight:bold}
.caveat{border-left:4px solid #c80;background:#fff8e8;padding:.4em 1em}
dt{font-weight:bold;float:left;clear:left;width:11em} dd{margin-left:12em}
"""
)


def render_html(
    folder: RunFolder, figures: dict[str, Path], view: tuple[Path | None, str | None] = (None, None)
) -> str:
    """report.html text: one file, figures embedded as base64 PNG data URIs.

    The only links are to the saved maps and the 3D page (`view`), relative to the run folder (the page still shows
    everything on its own; the maps open where the folder is).
    """
    ctx = _context(folder)
    rows = ctx["rows"]
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>repbench run report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>repbench run report</h1>",
    ]
    if ctx["incomplete"]:
        parts.append(f'<p class="warning" id="incomplete">{esc(ctx["incomplete"])}</p>')
    parts.append("<dl>")
    parts += [f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in ctx["facts"]]
    suite = suite_link(ctx["info"])
    if suite is not None:
        href = esc(suite[1])
        parts.append(f'<dt>suite</dt><dd>{esc(suite[0])}: <a id="suite" href="{href}">{href}</a></dd>')
    parts += ["</dl>", "<h2>Results</h2>"]
    if view[0] is not None:
        name = esc(view[0].name)
        parts.append(
            f'<p id="view">3D view of every saved map (offline, viser): <a href="{name}">{name}</a></p>'
        )
    elif view[1]:
        parts.append(f'<p id="view">No 3D view: {esc(view[1])}</p>')
    for title, table, note in result_tables(rows, ctx["ground_truth"]):
        parts += [f"<h3>{esc(title)}</h3>", html_table(*table), f"<p>{esc(note)}</p>"]
    if ctx["per_view"] is not None:
        parts += ["<h3>PSNR per held-out view (dB)</h3>", html_table(*ctx["per_view"])]
    if online.online_rows(rows):
        parts += ["<h2>Online mapping</h2>", f"<p>{esc(online.INTRO)}</p>"]
        parts += [html_table(*table) for table in online.section_tables(rows)]
    parts += _not_applicable_html(rows) + _failed_html(rows) + _paper_html(rows, ctx)
    parts.append("<h2>Figures</h2>")
    for key, p in figures.items():
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(
            f'<h3>{esc(FIGURE_TITLES[key])}</h3><img id="fig-{key}" alt="{esc(key)}" '
            f'src="data:image/png;base64,{data}">'
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def _failed_html(rows: Sequence[ResultRow]) -> list[str]:
    """The failed plugins and their errors as one HTML list ([] when none failed)."""
    failed = [r for r in rows if is_failure(r)]
    if not failed:
        return []
    esc = html.escape
    items = "".join(
        f'<li class="failed"><code>{esc(r["name"])}</code>: {esc(str(r.get("error")))}</li>' for r in failed
    )
    return [f"<ul>{items}</ul>"]


def _not_applicable_html(rows: Sequence[ResultRow]) -> list[str]:
    """The list of not-applicable rows and their reasons (nothing when there are none)."""
    skipped = [r for r in rows if r.get("status") == STATUS_NOT_APPLICABLE]
    if not skipped:
        return []
    items = "".join(
        f'<li class="not-applicable"><code>{html.escape(str(r["name"]))}</code>: '
        f"{html.escape(not_applicable_text(r))}</li>"
        for r in skipped
    )
    return ["<p>Not applicable (not built):</p>", f"<ul>{items}</ul>"]


def write_view_page(folder: RunFolder) -> tuple[Path | None, str | None]:
    """RUN_DIR/view.html, the saved maps as one offline 3D page (`bench.view.export`), and
    why not when it could not be written; (None, None) for a run without saved maps."""
    if not folder.maps_dir.is_dir() or not any(p.is_file() for p in folder.maps_dir.iterdir()):
        return None, None
    from repbench.bench.view.export import RUN_PAGE, export_run_page

    try:
        return export_run_page(folder.root), None
    except Exception as exc:  # the page is an extra: a viewer failure never costs the report
        why = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    # an older page would show maps that are no longer what the folder holds
    (folder.root / RUN_PAGE).unlink(missing_ok=True)
    return None, why


def write_report(run_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Draw the figures and write report.md and report.html into `run_dir`.

    Also RUN_DIR/view.html, the maps' offline 3D page, linked from both (`write_view_page`).

    Returns:
        {"markdown": path, "html": path, "view": path when written, and one entry per figure}.
    """
    folder = RunFolder(run_dir)
    rows = folder.read_rows()
    figures = write_figures(folder, rows)
    view = write_view_page(folder)
    md = write_text(folder.root / "report.md", render_markdown(folder, figures, view))
    page = write_text(folder.root / "report.html", render_html(folder, figures, view))
    pages = {"markdown": md, "html": page} | ({"view": view[0]} if view[0] is not None else {})
    return {**pages, **{f"figure_{k}": v for k, v in figures.items()}}
