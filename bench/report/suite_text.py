"""The words and tables of a suite report (`suite_report` writes them): the verdict in
generated sentences, the per-case tables of means with their intervals and ranks, the mean
ranks and the win/tie/loss matrix, as blocks that render to both Markdown and HTML.

A cell is never blank: a plugin without a value on a case says why ("not applicable",
"failed", "not run", "not measured", "no finite value").
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from repbench.bench.report import suite_stats as ss
from repbench.bench.report.suite_stats import Cell as StatsCell
from repbench.bench.report.suite_stats import Interval, Metric, SuiteStats
from repbench.bench.report.tables import PAGE_CSS, Cell, Link, html_table, markdown_cell, markdown_table


@dataclass(frozen=True)
class Unit:
    """How a metric is shown: its unit's name, the factor from the row's unit, decimals."""

    name: str
    scale: float
    digits: int


UNITS = {
    "psnr": Unit("dB", 1.0, 2),
    "fscore": Unit("", 1.0, 3),
    "chamfer_l1": Unit("mm", 1e3, 2),
    "distance_mae": Unit("mm", 1e3, 2),
    "size_bytes": Unit("kB", 1e-3, 1),
    "build_s": Unit("s", 1.0, 2),
}
UNRANKED_TEXT = {
    ss.STATUS_NOT_APPLICABLE: "not applicable",
    ss.STATUS_FAILED: "failed",
    ss.NOT_RUN: "not run",
    ss.NOT_MEASURED: "not measured",
    ss.NO_FINITE_VALUE: "no finite value",
}

VALUES_NOTE = (
    "A seed's value counts when it is a finite number; None, NaN and infinite values (a perfect "
    "render's PSNR) are left out of the mean and said so in the cell. Only seeds whose status is ok "
    "are averaged: n is the number of seeds that gave the value."
)
INTERVAL_NOTE = (
    "Cells are the mean over seeds ± the half-width of a two-sided 95 % Student t interval "
    "(t(0.975, n - 1) · s / √n, s the sample standard deviation): few seeds, so neither a normal "
    "nor a bootstrap interval. One seed gives no interval (the cell says so)."
)
TIE_NOTE = (
    "Ranks: 1 is best. Per case and metric the plugins are sorted by mean, best first (equal means by "
    "name); a tie class takes each next plugin whose 95 % interval overlaps the interval of every plugin "
    "already in it, and its members share the mean of the places they occupy (1, 2.5, 2.5, 4). A tie "
    "means the seeds do not tell the plugins apart, not that they are equal. A plugin without a value "
    "(not applicable, failed, not measured) is not ranked on that case."
)
WTL_NOTE = (
    "Win/tie/loss of the row's plugin against the column's, summed over every case and headline metric "
    "where both are ranked: a tie when their 95 % intervals overlap, else a win for the better mean "
    "(pairwise, so it can differ from the tie classes of the ranks)."
)
MEAN_RANK_NOTE = (
    "The mean of a plugin's per-case ranks and the number of cases it was ranked on; cases hold "
    "different numbers of ranked plugins, so compare mean ranks over similar case counts."
)
FIGURE_NOTE = (
    "One point per plugin: the median over cases of its per-case mean size and quality; the bars span "
    "the interquartile range (first to third quartile) over those cases. Only cases where the plugin "
    "has both values count."
)


def count(n: int, noun: str) -> str:
    """ "1 case", "3 cases"."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def metric_header(m: Metric) -> str:
    """A column header: the label, the unit, which way is better ("PSNR dB ↑")."""
    unit = UNITS[m.key].name
    return f"{m.label}{' ' + unit if unit else ''} {'↑' if m.higher_better else '↓'}"


def number(key: str, value: float) -> str:
    """`value` (the row's unit) in the metric's display unit and decimals."""
    unit = UNITS[key]
    return f"{value * unit.scale:.{unit.digits}f}"


def value_text(cell: StatsCell, key: str) -> str:
    """A per-case cell: "mean ± half-width (n=3)", "mean (n=1, no interval)", or why not."""
    why = cell.unranked(key)
    if why is not None:
        return UNRANKED_TEXT[why]
    iv: Interval = cell.metrics[key]
    if iv.half_width is None:
        text = f"{number(key, iv.mean)} (n=1, no interval)"
    else:
        text = f"{number(key, iv.mean)} ± {number(key, iv.half_width)} (n={iv.n})"
    return text + (f"; {iv.dropped} non-finite left out" if iv.dropped else "")


def rank_text(ranks: Mapping[str, ss.Rank], cell: StatsCell, plugin: str, key: str) -> str:
    """A rank cell: "1", "2.5 (tied with b)", or why there is none."""
    why = cell.unranked(key)
    if why is not None:
        return UNRANKED_TEXT[why]
    rank = ranks[plugin]
    text = f"{rank.rank:g}"
    return text + (f" (tied with {', '.join(rank.tied_with)})" if rank.tied_with else "")


def case_tables(stats: SuiteStats, case: str) -> tuple[Table, Table]:
    """(values, ranks) of one case: a row per plugin, a column per headline metric."""
    header = ["plugin", "seeds ok", *(metric_header(m) for m in stats.metrics)]
    values, ranks = [], []
    for p in stats.case_plugins[case]:
        cell = stats.cells[(case, p)]
        seeds = f"{cell.counts.get(ss.STATUS_OK, 0)}/{cell.expected or sum(cell.counts.values())}"
        values.append([p, seeds, *(value_text(cell, m.key) for m in stats.metrics)])
        ranks.append(
            [p, seeds, *(rank_text(stats.ranks[case][m.key], cell, p, m.key) for m in stats.metrics)]
        )
    return Table(header, values), Table(header, ranks)


def mean_rank_table(stats: SuiteStats) -> Table:
    """A row per plugin: its mean rank and case count on every headline metric."""
    header = ["plugin", *(metric_header(m) for m in stats.metrics)]
    body: list[list[Cell]] = []
    for p in stats.plugins:
        cells: list[Cell] = [p]
        for m in stats.metrics:
            mr = stats.mean_ranks[p][m.key]
            cells.append(
                "not ranked (0 cases)" if mr.mean is None else f"{mr.mean:.2f} ({count(mr.cases, 'case')})"
            )
        body.append(cells)
    return Table(header, body)


def wtl_table(stats: SuiteStats, key: str = ss.ALL_METRICS) -> Table:
    """The win/tie/loss matrix of `key` ("all": every headline metric): "w/t/l" cells."""
    header = ["plugin \\ against", *stats.plugins]
    body: list[list[Cell]] = []
    for a in stats.plugins:
        row: list[Cell] = [a]
        for b in stats.plugins:
            w, t, lo = stats.wtl[key][a][b] if a != b else (0, 0, 0)
            row.append("—" if a == b else f"{w}/{t}/{lo}")
        body.append(row)
    return Table(header, body)


def leader(stats: SuiteStats, m: Metric) -> tuple[str, int, int, int] | None:
    """The plugin most often in the best tie class on `m` (fewer: lower mean rank, then name):
    (plugin, cases in the best class, of which alone, cases ranked); None when nobody is ranked."""
    tally: dict[str, list[int]] = {}
    for case in stats.cases:
        for p, r in stats.ranks[case][m.key].items():
            t = tally.setdefault(p, [0, 0, 0])
            t[2] += 1
            if r.tie_class == 1:
                t[0] += 1
                t[1] += not r.tied_with
    if not tally:
        return None

    def key(p: str) -> tuple[int, float, str]:
        mean = stats.mean_ranks[p][m.key].mean
        return (-tally[p][0], mean if mean is not None else float("inf"), p)

    best = min(tally, key=key)
    return best, tally[best][0], tally[best][1], tally[best][2]


def metric_sentence(stats: SuiteStats, m: Metric) -> str | None:
    """One verdict sentence for metric `m` (None when no plugin was ranked on it)."""
    lead = leader(stats, m)
    if lead is None:
        return None
    p, top, alone, ranked = lead
    way = "higher" if m.higher_better else "lower"
    ranked_means = [
        (mr.mean, q) for q in stats.plugins if (mr := stats.mean_ranks[q][m.key]).mean is not None
    ]
    low_mean, low_p = min(ranked_means)
    text = (
        f"On {m.label} ({way} is better), {p} is in the best class on {top} of the {count(ranked, 'case')} "
        f"it was ranked on (alone on {alone}, tied within overlapping 95 % intervals on {top - alone})"
    )
    cases = stats.mean_ranks[low_p][m.key].cases
    return text + f"; the lowest mean rank is {low_p}'s, {low_mean:.2f} over {count(cases, 'case')}."


def verdict(stats: SuiteStats) -> list[str]:
    """The verdict in sentences: the leader of each headline metric, how often intervals
    overlapped, and how many cells were not ranked."""
    out = [s for m in stats.metrics if (s := metric_sentence(stats, m)) is not None]
    if not out:
        return ["No plugin has a value on any case yet: nothing is ranked."]
    pairs = [
        stats.wtl[ss.ALL_METRICS][a][b] for i, a in enumerate(stats.plugins) for b in stats.plugins[i + 1 :]
    ]
    compared, ties = sum(sum(x) for x in pairs), sum(x[1] for x in pairs)
    out.append(
        f"Over all cases and headline metrics, {ties} of {compared} pairwise comparisons are ties "
        "(overlapping 95 % intervals)."
    )
    states = [c.state for c in stats.cells.values()]
    missing = {s: states.count(s) for s in (ss.STATUS_NOT_APPLICABLE, ss.STATUS_FAILED, ss.NOT_RUN)}
    if any(missing.values()):
        parts = ", ".join(f"{n} {UNRANKED_TEXT[s]}" for s, n in missing.items() if n)
        out.append(f"Of {len(states)} case × plugin cells, {parts}: those are not ranked on their case.")
    return out


# ----------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class Table:
    header: Sequence[Cell]
    body: Sequence[Sequence[Cell]]


@dataclass(frozen=True)
class Heading:
    level: int
    text: str


@dataclass(frozen=True)
class Para:
    cells: Sequence[Cell]  # text and links, joined by nothing


@dataclass(frozen=True)
class Items:
    items: Sequence[Sequence[Cell]]


@dataclass(frozen=True)
class Image:
    alt: str
    name: str  # the PNG beside the page
    data: bytes  # embedded in the HTML page


Block = Table | Heading | Para | Items | Image


def _md_inline(cells: Sequence[Cell]) -> str:
    return "".join(markdown_cell(c) if isinstance(c, Link) else c for c in cells)


def _html_inline(cells: Sequence[Cell]) -> str:
    return "".join(
        f'<a href="{html.escape(c.href)}">{html.escape(c.text)}</a>'
        if isinstance(c, Link)
        else html.escape(c)
        for c in cells
    )


def to_markdown(blocks: Sequence[Block]) -> str:
    """The blocks as GitHub-flavoured Markdown (images linked by name)."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Para):
            out += [_md_inline(b.cells), ""]
        elif isinstance(b, Items):
            out += [f"- {_md_inline(item)}" for item in b.items] + [""]
        elif isinstance(b, Table):
            out += [markdown_table(b.header, b.body), ""]
        else:
            out += [f"![{b.alt}]({b.name})", ""]
    return "\n".join(out)


_CSS = PAGE_CSS


def to_html(blocks: Sequence[Block], title: str) -> str:
    """The blocks as one self-contained HTML page (images embedded as base64 PNG)."""
    import base64

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            parts.append(f"<h{b.level}>{html.escape(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            parts.append(f"<p>{_html_inline(b.cells)}</p>")
        elif isinstance(b, Items):
            parts.append("<ul>" + "".join(f"<li>{_html_inline(i)}</li>" for i in b.items) + "</ul>")
        elif isinstance(b, Table):
            parts.append(html_table(b.header, b.body))
        else:
            data = base64.b64encode(b.data).decode("ascii")
            parts.append(f'<img alt="{html.escape(b.alt)}" src="data:image/png;base64,{data}">')
    return "\n".join([*parts, "</body></html>"]) + "\n"


def environment_facts(env: Mapping[str, Any] | None) -> list[tuple[str, str]]:
    """(name, text) lines of an environment.json-shaped dict (`bench.environment`); [] for none."""
    if not env:
        return []
    git = env.get("git") or {}
    gpus = ", ".join(str(g.get("name")) for g in env.get("gpus") or [] if isinstance(g, Mapping))
    facts = [
        ("machine", f"{env.get('cpu', '?')}, {env.get('usable_cpus', '?')} CPUs, GPU: {gpus or 'none'}"),
        ("python", f"{env.get('python', '?')} on {env.get('platform', '?')}"),
        ("commit", f"{git.get('commit') or 'unknown'}{' (dirty)' if git.get('dirty') else ''}"),
    ]
    if env.get("created"):
        facts.append(("recorded", str(env["created"])))
    return facts
