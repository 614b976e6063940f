"""The report of a suite run: its long-format table, its aggregates and its pages.

`write_suite_report(folder, suite, rows)` writes into `folder`:

    suite-rows.csv      the long-format table: a row per case x plugin x seed, every field
    suite-rows.json     the same records as a JSON list (`pandas.read_json(p, orient="records")`)
    suite-summary.json  the aggregates (`suite_stats`): means and intervals, ranks, mean ranks,
                        win/tie/loss counts, the figure's points, the verdict, the method in words
    suite-size-quality.png  size against quality, one point per plugin (`figure_size_quality`)
    suite.md, suite.html    the verdict, the per-case tables, ranks, mean ranks, the matrix

Long-format rule: every key of every row becomes a column (the same columns in every record,
empty or null where a row lacks the key), led by case, seed, name, status, reason, error,
stage, then the run table's columns (`results.COLUMNS`) and the rest by name. Lists and dicts
(per-view PSNR, params, build_info) are JSON-encoded into one text cell, so every column is a
scalar; "traceback" is dropped (the case's own run folder keeps it). The CSV writes NaN and
None as empty and infinities as "inf"/"-inf" (pandas and `float()` read those); strict JSON
has no infinity, so the JSON writes null and lists the row's infinite keys in "infinite".

Every file is written atomically, and nothing is written until every page and the figure
have been made: bad input or a failed figure leaves the folder as it was.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from repbench.bench.report import suite_stats as ss
from repbench.bench.report import suite_text as st
from repbench.bench.report.figures import pyplot, style_size_axes
from repbench.bench.report.paper import MB
from repbench.bench.report.suite_text import Heading, Image, Items, Para
from repbench.bench.report.tables import Cell, Link
from repbench.bench.results import COLUMNS, records_csv
from repbench.core.atomic import finite_or_none, write_bytes, write_text
from repbench.core.errors import InputError

LEAD_COLUMNS = ("case", "seed", "name", "status", "reason", "error", "stage")
DROPPED_COLUMNS = ("traceback", "infinite")
FIGURE_NAME = "suite-size-quality.png"
# the figure's quality panels: (metric key, axis label)
FIGURE_PANELS = (("fscore", "F-score (higher is better)"), ("psnr", "PSNR, dB (higher is better)"))


# ----------------------------------------------------------------------------- input
def check_rows(rows: Sequence[Mapping[str, Any]]) -> None:
    """Refuse rows the aggregates cannot place.

    Raises:
        InputError: a row without a text "case", "name" or "status" or an integer "seed",
            naming the row's index and field; or two rows for one case, plugin and seed.
    """
    seen: set[tuple[str, str, int]] = set()
    for i, row in enumerate(rows):
        for key in ("case", "name", "status"):
            if not isinstance(row.get(key), str) or not row[key]:
                raise InputError(
                    f"suite rows: row {i}: {key!r} must be a non-empty text, got {row.get(key)!r}"
                )
        seed = row.get("seed")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise InputError(
                f"suite rows: row {i} ({row['case']}/{row['name']}): 'seed' must be an integer, got {seed!r}"
            )
        ident = (row["case"], row["name"], seed)
        if ident in seen:
            raise InputError(
                f"suite rows: row {i}: a second row for case {ident[0]}, plugin {ident[1]}, seed {seed}"
            )
        seen.add(ident)


def declared_cases(suite: Mapping[str, Any]) -> list[tuple[str, list[str], int]]:
    """(name, plugins, seeds) of the suite's cases, in order (a case's seeds default to the suite's).

    Raises:
        InputError: "cases" not a list, or a case without a text name.
    """
    cases = suite.get("cases", [])
    if not isinstance(cases, list):
        raise InputError(f"suite {suite.get('name')!r}: 'cases' must be a list, got {type(cases).__name__}")
    out = []
    for i, case in enumerate(cases):
        if not isinstance(case, Mapping) or not isinstance(case.get("name"), str):
            raise InputError(f"suite {suite.get('name')!r}: case {i} has no text 'name'")
        seeds = case.get("seeds", suite.get("seeds", 1))
        plugins = [str(p) for p in case.get("plugins") or []]
        out.append(
            (case["name"], plugins, seeds if isinstance(seeds, int) and not isinstance(seeds, bool) else 1)
        )
    return out


# ----------------------------------------------------------------------------- long table
def long_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The long table's columns (the module docstring's order), every key of every row."""
    keys = {k for r in rows for k in r} - set(DROPPED_COLUMNS)
    lead = [c for c in (*LEAD_COLUMNS, *COLUMNS) if c in keys or c in LEAD_COLUMNS]
    return list(dict.fromkeys(lead)) + sorted(keys - set(lead))


def flat_record(row: Mapping[str, Any], columns: Sequence[str]) -> dict[str, Any]:
    """One row's scalar record: lists and dicts JSON-encoded, missing keys None."""
    out: dict[str, Any] = {}
    for c in columns:
        v = row.get(c)
        out[c] = json.dumps(finite_or_none(v), sort_keys=True) if isinstance(v, dict | list | tuple) else v
    return out


def rows_json(records: Sequence[Mapping[str, Any]]) -> str:
    """The records as a strict JSON list: non-finite floats null, +inf/-inf keys under "infinite"."""
    out = []
    for rec in records:
        inf = [k for k, v in rec.items() if isinstance(v, float) and math.isinf(v)]
        out.append({**finite_or_none(dict(rec)), "infinite": json.dumps(inf) if inf else None})
    return json.dumps(out, indent=1) + "\n"


# ----------------------------------------------------------------------------- summary
def interval_json(iv: ss.Interval) -> dict[str, Any]:
    return {
        "mean": iv.mean,
        "low": iv.low,
        "high": iv.high,
        "half_width": iv.half_width,
        "std": iv.std,
        "n": iv.n,
        "dropped": iv.dropped,
    }


def cell_json(stats: ss.SuiteStats, case: str, plugin: str) -> dict[str, Any]:
    """One case x plugin of the summary: state, seed counts, values and ranks (or why not)."""
    cell = stats.cells[(case, plugin)]
    values: dict[str, Any] = {}
    ranks: dict[str, Any] = {}
    for m in stats.metrics:
        why = cell.unranked(m.key)
        if why is not None:
            values[m.key] = ranks[m.key] = {"unranked": why}
            continue
        values[m.key] = interval_json(cell.metrics[m.key])
        r = stats.ranks[case][m.key][plugin]
        ranks[m.key] = {"rank": r.rank, "tie_class": r.tie_class, "tied_with": list(r.tied_with)}
    return {
        "state": cell.state,
        "seeds": dict(cell.counts),
        "expected_seeds": cell.expected,
        "reasons": cell.reasons,
        "errors": cell.errors,
        "values": values,
        "ranks": ranks,
    }


def summary(suite: Mapping[str, Any], stats: ss.SuiteStats, env: Mapping[str, Any] | None) -> dict[str, Any]:
    """suite-summary.json: the aggregates, the method in words, the verdict, the environment."""
    info = {c.get("name"): c for c in suite.get("cases", []) if isinstance(c, Mapping)}
    return {
        "suite": {k: suite.get(k) for k in ("name", "file", "seeds", "budget")},
        "method": {
            "values": st.VALUES_NOTE,
            "interval": st.INTERVAL_NOTE,
            "ranks": st.TIE_NOTE,
            "mean_rank": st.MEAN_RANK_NOTE,
            "win_tie_loss": st.WTL_NOTE,
            "figure": st.FIGURE_NOTE,
        },
        "metrics": [
            {"key": m.key, "label": m.label, "higher_better": m.higher_better} for m in stats.metrics
        ],
        "verdict": st.verdict(stats),
        "cases": [
            {
                "name": c,
                "description": info.get(c, {}).get("description"),
                "report": info.get(c, {}).get("report"),
                "plugins": {p: cell_json(stats, c, p) for p in stats.case_plugins[c]},
            }
            for c in stats.cases
        ],
        "mean_rank": {
            p: {k: {"mean": mr.mean, "cases": mr.cases} for k, mr in by.items()}
            for p, by in stats.mean_ranks.items()
        },
        "win_tie_loss": {
            k: {
                a: {b: dict(zip(("wins", "ties", "losses"), c, strict=True)) for b, c in row.items()}
                for a, row in by.items()
            }
            for k, by in stats.wtl.items()
        },
        "figure": {
            key: {
                p: {"size_bytes": list(pt.size), "quality": list(pt.quality), "cases": pt.cases}
                for p, pt in ss.size_quality_points(stats, key).items()
            }
            for key, _ in FIGURE_PANELS
        },
        "environment": dict(env) if env else None,
    }


# ----------------------------------------------------------------------------- figure
def figure_size_quality(stats: ss.SuiteStats) -> bytes | None:
    """The size-against-quality figure as PNG bytes (F-score and PSNR panels): one point per
    plugin at the medians over cases, bars over the interquartile range (`FIGURE_NOTE`);
    None when no plugin has a size and a quality on any case."""
    panels = [(key, label, ss.size_quality_points(stats, key)) for key, label in FIGURE_PANELS]
    if not any(points for _, _, points in panels):
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    # one colour per plugin on every panel
    colour = {p: plt.get_cmap("tab10")(i % 10) for i, p in enumerate(stats.plugins)}
    for ax, (_, label, points) in zip(axes[0], panels, strict=True):
        for plugin, pt in points.items():
            (q1x, mx, q3x), (q1y, my, q3y) = (v / MB for v in pt.size), pt.quality
            ax.errorbar(
                [mx], [my], xerr=[[mx - q1x], [q3x - mx]], yerr=[[my - q1y], [q3y - my]],
                fmt="o", capsize=3, color=colour[plugin], label=f"{plugin} ({st.count(pt.cases, 'case')})",
            )  # fmt: skip
        style_size_axes(ax, label)
        if points:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no plugin measured this", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle("Size against quality: median over cases, bars: interquartile range")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


# ----------------------------------------------------------------------------- pages
def head_blocks(
    suite: Mapping[str, Any], stats: ss.SuiteStats, env: Mapping[str, Any] | None
) -> list[st.Block]:
    """The title, the suite's facts and environment, the verdict."""
    facts = [
        ("suite file", str(suite.get("file") or "-")),
        ("cases", f"{len(stats.cases)}; plugins: {', '.join(stats.plugins) or '-'}"),
        ("seeds", str(suite.get("seeds", "-"))),
        ("neural budget", str(suite.get("budget") or "-")),
        *st.environment_facts(env),
    ]
    intro = [Para([str(suite["description"])])] if suite.get("description") else []
    return [
        Heading(1, f"repbench suite: {suite.get('name', '?')}"),
        *intro,
        Items([[f"{k}: {v}"] for k, v in facts]),
        Heading(2, "Verdict"),
        Items([[s] for s in st.verdict(stats)]),
        Para([st.VALUES_NOTE + " " + st.INTERVAL_NOTE]),
    ]


def case_blocks(suite: Mapping[str, Any], stats: ss.SuiteStats, case: str) -> list[st.Block]:
    """One case: its recipe, its run report's link, its values and ranks, why cells are empty."""
    info = next((c for c in suite.get("cases", []) if isinstance(c, Mapping) and c.get("name") == case), {})
    line: list[Cell] = [str(info.get("description") or "no recipe given")]
    if info.get("report"):
        line += [". Run report: ", Link(str(info["report"]), str(info["report"]))]
    values, ranks = st.case_tables(stats, case)
    blocks: list[st.Block] = [Heading(3, case), Para(line), values, Para(["Ranks (1 is best):"]), ranks]
    notes: list[list[Cell]] = []
    for p in stats.case_plugins[case]:
        cell = stats.cells[(case, p)]
        notes += [[f"{p}: not applicable: {r}"] for r in cell.reasons]
        notes += [[f"{p}: failed: {e}"] for e in cell.errors]
    return blocks + ([Items(notes)] if notes else [])


def page_blocks(
    suite: Mapping[str, Any], stats: ss.SuiteStats, env: Mapping[str, Any] | None, figure: bytes | None
) -> list[st.Block]:
    """Every block of suite.md and suite.html, in order."""
    blocks = head_blocks(suite, stats, env)
    blocks += [Heading(2, "Per case"), Para([st.TIE_NOTE])]
    for case in stats.cases:
        blocks += case_blocks(suite, stats, case)
    blocks += [Heading(2, "Mean rank over cases"), Para([st.MEAN_RANK_NOTE]), st.mean_rank_table(stats)]
    blocks += [Heading(2, "Win/tie/loss over all headline metrics"), Para([st.WTL_NOTE]), st.wtl_table(stats)]
    if figure is not None:
        blocks += [
            Heading(2, "Size against quality"),
            Para([st.FIGURE_NOTE]),
            Image("size against quality", FIGURE_NAME, figure),
        ]
    return blocks


def suite_environment(
    suite: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]
) -> Mapping[str, Any] | None:
    """The suite's "environment" (environment.json's shape), else the first row's, else None."""
    for source in (suite, *rows):
        env = source.get("environment")
        if isinstance(env, Mapping) and env:
            return env
    return None


def write_suite_report(
    folder: Path, suite: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]
) -> list[Path]:
    """Write the suite's long table, summary, figure and pages into `folder` (module docstring).

    Args:
        folder: the suite's folder (made when absent).
        suite: {"name", "file", "seeds", "budget", "cases": [{"name", "description", "plugins",
            "seeds", "report"}]}; "environment" (environment.json's shape) when recorded.
        rows: result rows with "case", "seed", "name" (the plugin), "status" and the metrics.

    Returns:
        The paths written: CSV, JSON rows, summary, the figure (when any plugin has a size and a
        quality), suite.md, suite.html.

    Raises:
        InputError: rows or cases the aggregates cannot place (`check_rows`, `declared_cases`);
            nothing is written then.
    """
    check_rows(rows)
    stats = ss.aggregate(declared_cases(suite), rows)
    env = suite_environment(suite, rows)
    columns = long_columns(rows)
    records = [flat_record(r, columns) for r in rows]
    texts = {
        "suite-rows.csv": records_csv(records, columns),
        "suite-rows.json": rows_json(records),
        "suite-summary.json": json.dumps(finite_or_none(summary(suite, stats, env)), indent=2) + "\n",
    }
    figure = figure_size_quality(stats)
    blocks = page_blocks(suite, stats, env, figure)
    texts["suite.md"] = st.to_markdown(blocks)
    texts["suite.html"] = st.to_html(blocks, f"repbench suite: {suite.get('name', '?')}")
    folder = Path(folder)
    paths = [write_text(folder / name, text) for name, text in list(texts.items())[:3]]
    if figure is not None:
        paths.append(write_bytes(folder / FIGURE_NAME, figure))
    else:  # an older suite's figure would show points this one does not have
        (folder / FIGURE_NAME).unlink(missing_ok=True)
    return paths + [write_text(folder / name, texts[name]) for name in ("suite.md", "suite.html")]
