"""The statistics of a suite: per-case means and 95 % intervals over seeds, ranks with ties,
mean ranks and win/tie/loss counts. Pure functions of the rows; no I/O (`suite_report` writes).

Definitions (the report prints the same words):

- **Values.** A seed's metric counts when it is a real number (int or float, not bool) and
  finite. None, NaN and ±inf (a perfect render's PSNR) are left out of that cell and counted
  as "dropped", so no mean is ever taken over a value it cannot hold.
- **Interval.** The mean over the counted seeds with a two-sided 95 % Student t interval,
  `mean ± t(0.975, n - 1) * s / sqrt(n)` (s: the sample standard deviation, ddof 1): the seeds
  are few (3 in `standard`), so a normal or bootstrap interval would be too narrow. One seed
  gives no interval: the cell is the point `[mean, mean]`, shown with n = 1.
- **Ranks.** Per case and metric, the plugins with a value are sorted best first (by mean;
  equal means by plugin name). Tie classes are formed greedily in that order: a class starts
  at the first plugin not yet placed and takes each next plugin whose interval overlaps
  (closed intervals: `low_a <= high_b and low_b <= high_a`) the interval of *every* plugin
  already in the class. The members of a class that occupies sorted positions p..q all get
  the rank (p + q) / 2 ("fractional" ranking, as Spearman's ties: 1, 2.5, 2.5, 4). Overlap
  of two 95 % intervals is a conservative test: a tie means "not told apart by these seeds",
  not "equal".
- **Not ranked.** A plugin with no ok seed on a case (not applicable, failed, not run) or
  without the metric (a map that renders nothing has no PSNR) has no rank there; the mean
  rank of a plugin says over how many cases it was ranked.
- **Win/tie/loss.** For a pair (a, b), each case and metric where both are ranked counts once:
  a tie when their intervals overlap, else a win for the better mean. This is the pairwise
  overlap, not the tie classes (which can separate two plugins whose intervals overlap each
  other but not a third's). "all" sums over the headline metrics.
"""

from __future__ import annotations

import functools
import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

CONFIDENCE = 0.95
STATUS_OK, STATUS_FAILED, STATUS_NOT_APPLICABLE = "ok", "failed", "not_applicable"
# why a plugin has no rank on a case and metric, beside the statuses above
NOT_RUN, NOT_MEASURED, NO_FINITE_VALUE = "not_run", "not_measured", "no_finite_value"
ALL_METRICS = "all"


@dataclass(frozen=True)
class Metric:
    """A headline metric: the row key, its name, and which way is better."""

    key: str
    label: str
    higher_better: bool


HEADLINE_METRICS = (
    Metric("psnr", "PSNR", True),
    Metric("fscore", "F-score", True),
    Metric("chamfer_l1", "Chamfer-L1", False),
    Metric("distance_mae", "distance MAE", False),
    Metric("size_bytes", "size", False),
    Metric("build_s", "build time", False),
)


@dataclass(frozen=True)
class Interval:
    """The mean of one cell over its seeds and its 95 % t interval, in the metric's unit.

    `half_width` and `std` are None for one seed (no interval; `low == high == mean`).
    `dropped` counts the seeds whose value was None, NaN or infinite (left out).
    """

    mean: float
    low: float
    high: float
    n: int
    std: float | None
    half_width: float | None
    dropped: int = 0


def finite_values(values: Iterable[Any]) -> tuple[list[float], int]:
    """(the finite real numbers of `values` as floats, how many other values were left out)."""
    kept: list[float] = []
    dropped = 0
    for v in values:
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            kept.append(float(v))
        else:
            dropped += 1
    return kept, dropped


@functools.lru_cache(maxsize=256)
def t_quantile(p: float, dof: int) -> float:
    """The `p` quantile of Student's t distribution with `dof` degrees of freedom (scipy's
    `t.ppf`; cached: a suite asks for the same few quantiles once per cell)."""
    if dof < 1 or not 0.0 < p < 1.0:
        raise ValueError(f"t quantile needs dof >= 1 and 0 < p < 1, got dof={dof}, p={p}")
    from scipy.stats import t  # scipy is a dependency; imported on first use

    return float(t.ppf(p, dof))


def mean_interval(values: Iterable[Any], confidence: float = CONFIDENCE) -> Interval | None:
    """The mean of the finite `values` and its two-sided Student t interval (module docstring).

    Returns:
        None when no value is finite; an `Interval` without half-width for one value.
    """
    kept, dropped = finite_values(values)
    n = len(kept)
    if n == 0:
        return None
    mean = statistics.fmean(kept)
    if n == 1:
        return Interval(mean, mean, mean, 1, None, None, dropped)
    std = statistics.stdev(kept)
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * std / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, n, std, half, dropped)


def overlap(a: Interval, b: Interval) -> bool:
    """Whether the closed intervals [a.low, a.high] and [b.low, b.high] share a point."""
    return a.low <= b.high and b.low <= a.high


@dataclass(frozen=True)
class Rank:
    """A plugin's place on one case and metric: its fractional rank (1 is best), its tie
    class (1 is the best class) and the other members of that class."""

    rank: float
    tie_class: int
    tied_with: tuple[str, ...]


def best_first(cells: Mapping[str, Interval], higher_better: bool) -> list[str]:
    """Plugin names sorted best mean first; equal means by name (deterministic)."""
    sign = -1.0 if higher_better else 1.0
    return sorted(cells, key=lambda name: (sign * cells[name].mean, name))


def tie_classes(cells: Mapping[str, Interval], higher_better: bool) -> list[list[str]]:
    """The tie classes of `cells`, best first (the greedy rule of the module docstring)."""
    classes: list[list[str]] = []
    for name in best_first(cells, higher_better):
        if classes and all(overlap(cells[name], cells[m]) for m in classes[-1]):
            classes[-1].append(name)
        else:
            classes.append([name])
    return classes


def rank_cells(cells: Mapping[str, Interval], higher_better: bool) -> dict[str, Rank]:
    """{plugin: Rank} of one case and metric; plugins absent from `cells` are not ranked."""
    out: dict[str, Rank] = {}
    start = 1
    for index, members in enumerate(tie_classes(cells, higher_better), start=1):
        end = start + len(members) - 1
        for name in members:
            out[name] = Rank((start + end) / 2.0, index, tuple(m for m in members if m != name))
        start = end + 1
    return out


def compare(a: Interval, b: Interval, higher_better: bool) -> int:
    """+1 when a beats b (no overlap, better mean), -1 when b beats a, 0 for a tie."""
    if overlap(a, b):  # equal means always overlap
        return 0
    return 1 if (a.mean > b.mean) == higher_better else -1


def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """(first quartile, median, third quartile) of `values` (linear interpolation between
    order statistics, numpy's default and `statistics.quantiles(method="inclusive")`)."""
    if not values:
        raise ValueError("quartiles of no values")
    if len(values) == 1:
        return values[0], values[0], values[0]
    q1, q2, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, q2, q3


@dataclass
class Cell:
    """One plugin on one case, over its seeds.

    Attributes:
        counts: seeds per status ("ok", "failed", "not_applicable", or another status).
        expected: the seeds the suite declares for the case.
        reasons: the not-applicable reasons given, distinct, in order.
        errors: the failures' errors, distinct, in order.
        metrics: {metric key: Interval over the ok seeds}; a key without a finite value is absent.
        seen: the metric keys some ok seed gave a value (not None) for, finite or not.
    """

    counts: dict[str, int] = field(default_factory=dict)
    expected: int = 0
    reasons: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    metrics: dict[str, Interval] = field(default_factory=dict)
    seen: set[str] = field(default_factory=set)

    @property
    def state(self) -> str:
        """ "ok" when any seed is ok, else "not_applicable", "failed" or "not_run"."""
        if self.counts.get(STATUS_OK):
            return STATUS_OK
        if self.counts.get(STATUS_NOT_APPLICABLE):
            return STATUS_NOT_APPLICABLE
        return STATUS_FAILED if sum(self.counts.values()) else NOT_RUN

    def unranked(self, key: str) -> str | None:
        """Why this cell has no rank on metric `key`, None when it has one: its state when no
        seed is ok, else "not_measured" (no ok seed gave the key) or "no_finite_value"."""
        if self.state != STATUS_OK:
            return self.state
        if key in self.metrics:
            return None
        return NO_FINITE_VALUE if key in self.seen else NOT_MEASURED


def add_row(cell: Cell, row: Mapping[str, Any], metrics: Sequence[Metric]) -> None:
    """Count one seed's row into `cell` (its metric values are gathered by `finish_cell`)."""
    status = str(row.get("status"))
    cell.counts[status] = cell.counts.get(status, 0) + 1
    text = row.get("reason") if status == STATUS_NOT_APPLICABLE else row.get("error")
    notes = cell.reasons if status == STATUS_NOT_APPLICABLE else cell.errors
    if status != STATUS_OK and text and str(text) not in notes:
        notes.append(str(text))
    if status == STATUS_OK:
        cell.seen |= {m.key for m in metrics if row.get(m.key) is not None}


def group_cells(
    cases: Sequence[tuple[str, Sequence[str], int]],
    rows: Sequence[Mapping[str, Any]],
    metrics: Sequence[Metric] = HEADLINE_METRICS,
) -> dict[tuple[str, str], Cell]:
    """{(case, plugin): Cell} of every declared pair and every pair a row names.

    Args:
        cases: (case name, its plugins, its seeds) in suite order.
        rows: long-format rows with "case", "name" (the plugin), "status" and the metrics.
    """
    cells = {(c, p): Cell(expected=seeds) for c, plugins, seeds in cases for p in plugins}
    ok: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in rows:
        pair = (str(row["case"]), str(row["name"]))
        add_row(cells.setdefault(pair, Cell()), row, metrics)
        if row.get("status") == STATUS_OK:
            ok.setdefault(pair, []).append(row)
    for pair, ok_rows in ok.items():
        for m in metrics:
            interval = mean_interval(r.get(m.key) for r in ok_rows)
            if interval is not None:
                cells[pair].metrics[m.key] = interval
    return cells


@dataclass(frozen=True)
class MeanRank:
    """A plugin's mean rank on one metric over the cases it was ranked on (None: on none)."""

    mean: float | None
    cases: int


@dataclass
class SuiteStats:
    """Everything the suite report shows, computed by `aggregate`.

    Attributes:
        cases: case names in suite order. plugins: every plugin, in order of first appearance.
        case_plugins: {case: its plugins}. cells: {(case, plugin): Cell}.
        ranks: {case: {metric key: {plugin: Rank}}}, ranked plugins only.
        mean_ranks: {plugin: {metric key: MeanRank}}.
        wtl: {metric key or "all": {a: {b: (wins, ties, losses) of a against b}}}.
    """

    metrics: tuple[Metric, ...]
    cases: list[str]
    plugins: list[str]
    case_plugins: dict[str, list[str]]
    cells: dict[tuple[str, str], Cell]
    ranks: dict[str, dict[str, dict[str, Rank]]]
    mean_ranks: dict[str, dict[str, MeanRank]]
    wtl: dict[str, dict[str, dict[str, tuple[int, int, int]]]]

    def ranked_interval(self, case: str, plugin: str, key: str) -> Interval | None:
        """The interval of a ranked cell (None when `plugin` has no rank on `case` and `key`)."""
        cell = self.cells.get((case, plugin))
        return cell.metrics[key] if cell is not None and cell.unranked(key) is None else None


def case_ranks(cells: Mapping[str, Cell], metrics: Sequence[Metric]) -> dict[str, dict[str, Rank]]:
    """{metric key: {plugin: Rank}} of one case from its {plugin: Cell}."""
    out = {}
    for m in metrics:
        ranked = {p: c.metrics[m.key] for p, c in cells.items() if c.unranked(m.key) is None}
        out[m.key] = rank_cells(ranked, m.higher_better)
    return out


def mean_ranks(
    ranks: Mapping[str, Mapping[str, Mapping[str, Rank]]], plugins: Sequence[str], metrics: Sequence[Metric]
) -> dict[str, dict[str, MeanRank]]:
    """{plugin: {metric key: MeanRank}} over the cases of `ranks` ({case: {metric: {plugin: Rank}}})."""
    out: dict[str, dict[str, MeanRank]] = {}
    for p in plugins:
        out[p] = {}
        for m in metrics:
            got = [by_metric[m.key][p].rank for by_metric in ranks.values() if p in by_metric[m.key]]
            out[p][m.key] = MeanRank(statistics.fmean(got) if got else None, len(got))
    return out


def win_tie_loss(
    cells: Mapping[tuple[str, str], Cell],
    cases: Sequence[str],
    plugins: Sequence[str],
    metrics: Sequence[Metric],
) -> dict[str, dict[str, dict[str, tuple[int, int, int]]]]:
    """{metric key or "all": {a: {b: (wins, ties, losses)}}} (the pairwise rule of the module
    docstring); a pair never ranked together counts (0, 0, 0); no plugin meets itself."""
    keys = [m.key for m in metrics] + [ALL_METRICS]
    counts = {k: {a: {b: [0, 0, 0] for b in plugins if b != a} for a in plugins} for k in keys}
    for case in cases:
        for m in metrics:
            for a in plugins:
                for b in plugins:
                    ca, cb = cells.get((case, a)), cells.get((case, b))
                    if a == b or ca is None or cb is None or ca.unranked(m.key) or cb.unranked(m.key):
                        continue
                    slot = 1 - compare(ca.metrics[m.key], cb.metrics[m.key], m.higher_better)
                    counts[m.key][a][b][slot] += 1
                    counts[ALL_METRICS][a][b][slot] += 1
    return {
        k: {a: {b: (w, t, lo) for b, (w, t, lo) in row.items()} for a, row in by.items()}
        for k, by in counts.items()
    }


def aggregate(
    cases: Sequence[tuple[str, Sequence[str], int]],
    rows: Sequence[Mapping[str, Any]],
    metrics: Sequence[Metric] = HEADLINE_METRICS,
) -> SuiteStats:
    """The suite's statistics from its declared cases ((name, plugins, seeds), in order) and its
    long-format rows; cases and plugins that only the rows name follow the declared ones."""
    cells = group_cells(cases, rows, metrics)
    case_names = list(dict.fromkeys([c for c, _, _ in cases] + [c for c, _ in cells]))
    plugins = list(dict.fromkeys(p for _, p in cells))
    case_plugins = {c: [p for cc, p in cells if cc == c] for c in case_names}
    ranks = {c: case_ranks({p: cells[(c, p)] for p in case_plugins[c]}, metrics) for c in case_names}
    return SuiteStats(
        metrics=tuple(metrics),
        cases=case_names,
        plugins=plugins,
        case_plugins=case_plugins,
        cells=cells,
        ranks=ranks,
        mean_ranks=mean_ranks(ranks, plugins, metrics),
        wtl=win_tie_loss(cells, case_names, plugins, metrics),
    )


@dataclass(frozen=True)
class SpreadPoint:
    """One plugin in the size-against-quality figure: (first quartile, median, third
    quartile) over cases of its per-case mean size (bytes) and mean quality (the metric's
    unit), and the number of cases that had both."""

    size: tuple[float, float, float]
    quality: tuple[float, float, float]
    cases: int


def size_quality_points(stats: SuiteStats, key: str) -> dict[str, SpreadPoint]:
    """{plugin: SpreadPoint} for quality metric `key`, over the cases where the plugin was
    ranked on both size and `key`; plugins with no such case are left out."""
    out = {}
    for p in stats.plugins:
        pairs = [
            (stats.ranked_interval(c, p, "size_bytes"), stats.ranked_interval(c, p, key))
            for c in stats.cases
            if (c, p) in stats.cells
        ]
        both = [(s, q) for s, q in pairs if s is not None and q is not None]
        if both:
            sizes, quality = [s.mean for s, _ in both], [q.mean for _, q in both]
            out[p] = SpreadPoint(quartiles(sizes), quartiles(quality), len(both))
    return out
