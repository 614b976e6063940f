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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.core.atomic import write_text
from repbench.core.figures import pyplot, save_figure
from repbench.core.metrics import format_metric
from repbench.core.results import STATUS_OK, RunFolder

MB = 1e6  # the paper's MB are 10^6 bytes


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's results table (Gante et al.)."""

    label: str
    plugin: str
    size_mb: float
    time_s: float
    note: str = ""


PAPER_ROWS = (
    PaperRow("mesh", "poisson_mesh", 4.5, 28800.0),
    PaperRow("point cloud", "point_cloud", 12.0, 2.0),
    PaperRow("voxel map", "voxel_carving", 21.2, 166.0),
    PaperRow("Tiny-NeRF", "tiny_nerf", 1.5, 1808.33, "1808.33 s per run in the text, 1008 s in the table"),
)
PAPER_NERF_TABLE_TIME_S = 1008.0

# the paper's conclusion, "Tiny-NeRF needs about 3x less memory and about 6x more time":
# 3x is the mesh's size over Tiny-NeRF's (4.5 / 1.5); 6x is Tiny-NeRF's table time over the
# voxel map's (1008 / 166 = 6.07; with the text's 1808.33 s it is 10.9)
CLAIMS = (
    ("less memory", "Tiny-NeRF needs {r}x less memory than the mesh", "poisson_mesh", "tiny_nerf", "size"),
    ("more time", "Tiny-NeRF needs {r}x more time than the voxel map", "tiny_nerf", "voxel_carving", "time"),
)

# (key, header, scale, digits) of the results table
TABLE_COLUMNS = (
    ("name", "plugin", None, 0),
    ("status", "status", None, 0),
    ("size_bytes", "size", None, 0),
    ("build_s", "build s", 1.0, 2),
    ("cpu_s", "CPU s", 1.0, 2),
    ("peak_rss_bytes", "peak RSS MB", MB, 0),
    ("query_rate", "query Mpt/s", MB, 3),
    ("psnr", "PSNR dB", 1.0, 2),
    ("psnr_object", "PSNR obj dB", 1.0, 2),
    ("ssim", "SSIM", 1.0, 4),
    ("lpips", "LPIPS", 1.0, 4),
    ("chamfer_l1", "Chamfer mm", 1e-3, 2),
    ("fscore", "F-score", 1.0, 3),
    ("iou", "IoU", 1.0, 3),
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


def _cell(row: dict[str, Any], key: str, scale: float | None, digits: int) -> str:
    v = row.get(key)
    if key == "size_bytes":
        return size_text(v)
    if key == "status" and v != STATUS_OK:
        return "FAILED"
    if key == "psnr" and row.get("collapsed"):
        return f"{format_metric(v, digits)} (collapsed)"
    if isinstance(v, int | float) and not isinstance(v, bool) and scale:
        v = float(v) / scale
    return format_metric(v, digits) if not isinstance(v, str) else v


def table_cells(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and text cells of the results table ("inf" for infinite, "-" for missing)."""
    header = [h for _, h, _, _ in TABLE_COLUMNS]
    body = [[_cell(r, k, s, d) for k, _, s, d in TABLE_COLUMNS] for r in rows]
    return header, body


def format_table(rows: list[dict[str, Any]]) -> str:
    """The results table as fixed-width text for a terminal, failures listed below it."""
    header, body = table_cells(rows)
    widths = [max(len(x) for x in col) for col in zip(header, *body, strict=True)]
    lines = [
        "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)),
        "  ".join("-" * w for w in widths),
    ]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    failed = [r for r in rows if r.get("status") != STATUS_OK]
    if failed:
        lines.append("")
        lines += [f"{r['name']} failed: {r.get('error')}" for r in failed]
    return "\n".join(lines)


def _markdown_table(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in body]
    return "\n".join(lines)


def _html_table(header: list[str], body: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def _ok(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {r["name"]: r for r in rows if r.get("status") == STATUS_OK}


def paper_comparison(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """The paper's sizes and times beside ours, one line per paper row."""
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
        r = ours.get(p.plugin, {})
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


def paper_claims(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's two ratios and ours: [{"claim", "paper", "paper_alt", "ours", "text"}]."""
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
        out.append(
            {
                "claim": key,
                "paper": p_val,
                "paper_alt": alt,
                "ours": o_val,
                "text": text.format(r=format_metric(o_val, 1) if o_val is not None else "?"),
            }
        )
    return out


def _ratio_text(ours: float | None, paper: float) -> str:
    if ours is None or paper <= 0:
        return "-"
    return f"{ours / paper:.3g}x"


def _claims_lines(claims: list[dict[str, Any]]) -> list[str]:
    lines = []
    for c in claims:
        alt = f" ({c['paper_alt']:.1f}x with the text's 1808.33 s)" if c["paper_alt"] else ""
        if c["ours"] is None:
            ours = "not measured (a plugin is missing or failed)"
        elif c["ours"] < 1:
            ours = f"{c['ours']:.2f}x, the opposite way round ({1 / c['ours']:.2f}x)"
        else:
            ours = f"{c['ours']:.2f}x"
        lines.append(f"{c['claim']}: paper {c['paper']:.2f}x{alt}; ours {ours}")
    return lines


# ----------------------------------------------------------------------------- figures


def figure_bars(
    rows: list[dict[str, Any]],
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


def figure_pareto(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """Size against quality: PSNR (renderers) and Chamfer-L1 (surfaces), Pareto front marked."""
    panels = [
        ("psnr", "PSNR, dB (higher is better)", True),
        ("chamfer_l1", "Chamfer-L1, mm (lower is better)", False),
    ]
    used = []
    for key, label, hb in panels:
        pts = [
            (r["name"], r["size_bytes"] / MB, float(r[key]) * (1e3 if key == "chamfer_l1" else 1.0))
            for r in rows
            if r.get("status") == STATUS_OK
            and isinstance(r.get("size_bytes"), int | float)
            and isinstance(r.get(key), int | float)
            and math.isfinite(r[key])
        ]
        if pts:
            used.append((key, label, hb, pts))
    if not used:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(used), figsize=(5.2 * len(used), 3.8), squeeze=False)
    for ax, (_, label, hb, pts) in zip(axes[0], used, strict=True):
        front = pareto_front([(s, q) for _, s, q in pts], higher_better=hb)
        for i, (name, s, q) in enumerate(pts):
            on = i in front
            ax.scatter([s], [q], s=60, color="#dd8452" if on else "#4c72b0", zorder=3)
            ax.annotate(name, (s, q), textcoords="offset points", xytext=(5, 5), fontsize=8)
        fp = sorted((pts[i][1], pts[i][2]) for i in front)
        if len(fp) > 1:
            ax.plot([p[0] for p in fp], [p[1] for p in fp], "--", color="#dd8452", label="Pareto front")
            ax.legend(fontsize=8)
        ax.set_xscale("log")
        ax.set_xlabel("size on disk, MB (log)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def figure_views(folder: RunFolder, rows: list[dict[str, Any]], views: list[int], path: Path) -> Path | None:
    """Grid: one row per held-out view, ground truth first, then every plugin that rendered it."""
    from PIL import Image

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
                with Image.open(p) as im:
                    ax.imshow(im.convert("RGB"), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(name.replace("_", " "), fontsize=9)
            if c == 0:
                ax.set_ylabel(f"view {v}", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def write_figures(folder: RunFolder, rows: list[dict[str, Any]]) -> dict[str, Path]:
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
    }
    return {k: v for k, v in made.items() if v is not None}


FIGURE_TITLES = {
    "size": "Size on disk, log scale (bars: ours; red marks: the paper)",
    "build_time": "Build time, log scale (bars: ours; red marks: the paper)",
    "pareto": "Size against quality",
    "views": "Held-out views: ground truth, then every representation",
}


# ----------------------------------------------------------------------------- documents
def _context(folder: RunFolder) -> dict[str, Any]:
    info = folder.read_run_info()
    env = folder.read_environment()
    rows = folder.read_rows()
    caps = info.get("captures", {})
    meta = caps.get("metadata", {}) or {}
    baselines = info.get("baselines", {}) or {}
    notes = sorted({r["lpips_note"] for r in rows if r.get("lpips_note")})
    git = env.get("git", {}) or {}
    facts = [
        (
            "captures",
            f"{caps.get('path', '?')} ({meta.get('object', 'object ?')}, {caps.get('views', '?')} views "
            f"of {'x'.join(map(str, caps.get('image_size', [])))}, {len(caps.get('test', []))} held out)",
        ),
        ("profile", str(info.get("profile", "?"))),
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
    if notes:
        facts.append(("LPIPS", "; ".join(notes)))
    return {"info": info, "env": env, "rows": rows, "facts": facts}


def render_markdown(folder: RunFolder, figures: dict[str, Path]) -> str:
    """report.md text; figures are linked relative to the run folder."""
    ctx = _context(folder)
    rows = ctx["rows"]
    out = ["# repbench run report", ""]
    out += [f"- **{k}**: {v}" for k, v in ctx["facts"]]
    out += ["", "## Results", "", _markdown_table(*table_cells(rows)), ""]
    failed = [r for r in rows if r.get("status") != STATUS_OK]
    if failed:
        out += ["Failed:", ""] + [f"- `{r['name']}`: {r.get('error')}" for r in failed] + [""]
    collapsed = [r["name"] for r in rows if r.get("collapsed")]
    if collapsed:
        out += [f"Collapsed (PSNR within 0.05 dB of a constant prediction): {', '.join(collapsed)}", ""]
    out += ["## The paper's table beside ours", "", _markdown_table(*paper_comparison(rows)), ""]
    out += ["The paper's conclusion, recomputed from our numbers:", ""]
    out += [f"- {line}" for line in _claims_lines(paper_claims(rows))] + [""]
    out += ["## Figures", ""]
    for key, p in figures.items():
        out += [f"### {FIGURE_TITLES[key]}", "", f"![{key}]({p.relative_to(folder.root).as_posix()})", ""]
    return "\n".join(out)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1200px;color:#222;padding:0 1em}
table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .6em;text-align:right}
th{background:#f0f0f0} td{white-space:nowrap} td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee} .failed{color:#b00}
dt{font-weight:bold;float:left;clear:left;width:11em} dd{margin-left:12em}
"""


def render_html(folder: RunFolder, figures: dict[str, Path]) -> str:
    """report.html text: one file, figures embedded as base64 PNG data URIs."""
    ctx = _context(folder)
    rows = ctx["rows"]
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>repbench run report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>repbench run report</h1><dl>",
    ]
    parts += [f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in ctx["facts"]]
    parts += ["</dl>", "<h2>Results</h2>", _html_table(*table_cells(rows))]
    failed = [r for r in rows if r.get("status") != STATUS_OK]
    if failed:
        parts.append(
            "<ul>"
            + "".join(
                f'<li class="failed"><code>{esc(r["name"])}</code>: {esc(str(r.get("error")))}</li>'
                for r in failed
            )
            + "</ul>"
        )
    parts += [
        "<h2>The paper's table beside ours</h2>",
        _html_table(*paper_comparison(rows)),
        "<p>The paper's conclusion, recomputed from our numbers:</p><ul>",
    ]
    parts += [f"<li>{esc(line)}</li>" for line in _claims_lines(paper_claims(rows))]
    parts += ["</ul>", "<h2>Figures</h2>"]
    for key, p in figures.items():
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(
            f'<h3>{esc(FIGURE_TITLES[key])}</h3><img id="fig-{key}" alt="{esc(key)}" '
            f'src="data:image/png;base64,{data}">'
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(run_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Draw the figures and write report.md and report.html into `run_dir`.

    Returns:
        {"markdown": path, "html": path, and one entry per figure drawn}.
    """
    folder = RunFolder(run_dir)
    rows = folder.read_rows()
    figures = write_figures(folder, rows)
    md = write_text(folder.root / "report.md", render_markdown(folder, figures))
    page = write_text(folder.root / "report.html", render_html(folder, figures))
    return {"markdown": md, "html": page, **{f"figure_{k}": v for k, v in figures.items()}}
