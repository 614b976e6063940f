"""The suite's statistics: t intervals against scipy and a coverage check, ranks with ties,
win/tie/loss counts, and cells that are not applicable, failed, not run or not measured."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import pytest
import scipy.stats

from repbench.bench.report import suite_stats as ss
from repbench.bench.report.suite_stats import Interval


def _iv(mean: float, half: float | None, n: int = 3) -> Interval:
    if half is None:
        return Interval(mean, mean, mean, 1, None, None)
    return Interval(mean, mean - half, mean + half, n, 1.0, half)


# ----------------------------------------------------------------------------- intervals
@pytest.mark.parametrize(
    "values",
    [[1.0, 2.0], [30.1, 29.7, 30.6], [0.81, 0.83, 0.80, 0.86, 0.79], list(np.linspace(-3.0, 7.0, 11) ** 2)],
)
def test_interval_matches_scipy_t_interval(values: list[float]) -> None:
    got = ss.mean_interval(values)
    assert got is not None
    low, high = scipy.stats.t.interval(
        0.95, len(values) - 1, loc=np.mean(values), scale=scipy.stats.sem(values)
    )
    assert got.n == len(values)
    assert got.mean == pytest.approx(np.mean(values), rel=1e-12)
    assert got.low == pytest.approx(low, rel=1e-10) and got.high == pytest.approx(high, rel=1e-10)
    assert got.half_width == pytest.approx((high - low) / 2, rel=1e-10)
    assert got.std == pytest.approx(np.std(values, ddof=1), rel=1e-12)


def test_t_quantile_closed_forms() -> None:
    # Student t has closed-form quantiles for 1 and 2 degrees of freedom
    for p in (0.6, 0.9, 0.975, 0.995):
        assert ss.t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-10)
        assert ss.t_quantile(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-10)
    assert ss.t_quantile(0.975, 2) == pytest.approx(4.302652729911275, rel=1e-9)  # the textbook table
    with pytest.raises(ValueError, match="dof"):
        ss.t_quantile(0.975, 0)


def test_interval_covers_the_true_mean_95_percent_of_the_time() -> None:
    # 3 seeds from a normal law with a fixed seed: a t interval covers the mean in 95 % of samples
    # (a normal 1.96 interval would cover only about 81 %); 4000 draws give a standard error of 0.34 %
    rng = random.Random(20251221)
    trials, covered = 4000, 0
    for _ in range(trials):
        iv = ss.mean_interval([rng.gauss(5.0, 2.0) for _ in range(3)])
        assert iv is not None
        covered += iv.low <= 5.0 <= iv.high
    assert covered / trials == pytest.approx(0.95, abs=0.015)


def test_one_seed_has_no_interval_and_no_value_gives_none() -> None:
    iv = ss.mean_interval([0.7])
    assert iv == Interval(0.7, 0.7, 0.7, 1, None, None, 0)
    assert ss.mean_interval([]) is None
    assert ss.mean_interval([None, math.nan, math.inf]) is None


def test_non_finite_values_are_dropped_and_counted() -> None:
    iv = ss.mean_interval([1.0, math.nan, math.inf, None, 3.0, True, "2", -math.inf])
    assert iv is not None
    assert (iv.n, iv.dropped, iv.mean) == (2, 6, 2.0)
    assert ss.finite_values([2, 2.5, False]) == ([2.0, 2.5], 1)


def test_quartiles_match_numpy() -> None:
    values = [3.0, 1.0, 10.0, 4.0, 7.5]
    assert ss.quartiles(values) == pytest.approx(tuple(np.percentile(values, [25, 50, 75])))
    assert ss.quartiles([2.0]) == (2.0, 2.0, 2.0)
    assert ss.quartiles([2.0, 4.0]) == pytest.approx((2.5, 3.0, 3.5))


# ----------------------------------------------------------------------------- ranks
def test_ranks_of_a_constructed_table_with_ties() -> None:
    # higher is better. Sorted: e 20 (one seed), c 13±1, b 11.5±1, a 10±1, d 10±1 (the same mean
    # as a: the name decides the order), f 2±0.5.
    # Classes: {e}; {c, b} (overlap); a overlaps b but not c, so a starts a class, d joins it
    # (overlaps a); f overlaps nothing. Fractional ranks: 1; 2.5, 2.5; 4.5, 4.5; 6.
    cells = {
        "a": _iv(10.0, 1.0),
        "b": _iv(11.5, 1.0),
        "c": _iv(13.0, 1.0),
        "d": _iv(10.0, 1.0),
        "e": _iv(20.0, None),
        "f": _iv(2.0, 0.5),
    }
    assert ss.tie_classes(cells, higher_better=True) == [["e"], ["c", "b"], ["a", "d"], ["f"]]
    ranks = ss.rank_cells(cells, higher_better=True)
    assert {p: r.rank for p, r in ranks.items()} == {"e": 1, "c": 2.5, "b": 2.5, "a": 4.5, "d": 4.5, "f": 6}
    assert ranks["b"] == ss.Rank(2.5, 2, ("c",))
    assert ranks["e"].tied_with == ()
    # lower is better: sorted f, a, d, b, c, e. b overlaps both a and d, so it joins their
    # class; c overlaps b but not a: a class of its own (the greedy walk depends on the order)
    low = ss.rank_cells(cells, higher_better=False)
    assert {p: r.rank for p, r in low.items()} == {"f": 1, "a": 3, "d": 3, "b": 3, "c": 5, "e": 6}


def test_a_class_needs_overlap_with_every_member() -> None:
    # b overlaps a and c, but c does not overlap a: {a, b} then {c}
    cells = {"a": _iv(1.0, 0.6), "b": _iv(2.0, 0.6), "c": _iv(3.0, 0.6)}
    assert ss.tie_classes(cells, higher_better=False) == [["a", "b"], ["c"]]
    # touching ends overlap (closed intervals)
    assert ss.overlap(_iv(1.0, 0.5), _iv(2.0, 0.5))
    assert not ss.overlap(_iv(1.0, 0.5), _iv(2.0, 0.49))


def test_one_seed_points_tie_only_when_equal() -> None:
    cells = {"a": _iv(1.0, None), "b": _iv(1.0, None), "c": _iv(1.5, None)}
    ranks = ss.rank_cells(cells, higher_better=False)
    assert (ranks["a"].rank, ranks["b"].rank, ranks["c"].rank) == (1.5, 1.5, 3.0)


# ----------------------------------------------------------------------------- aggregate
def _row(case: str, name: str, seed: int, status: str = "ok", **metrics: Any) -> dict[str, Any]:
    return {"case": case, "name": name, "seed": seed, "status": status, **metrics}


def _suite_rows() -> tuple[list[tuple[str, list[str], int]], list[dict[str, Any]]]:
    """Two cases, three plugins, 3 seeds. On "duck": p (fscore .90 .91 .92) beats q (.50 .52 .54),
    r is not applicable. On "room": q (.80 .82 .84) and p (.79 .81 .83) overlap, r failed on
    every seed. Sizes: p 100 B, q 300 B, r 50 B where it ran (never)."""
    cases = [("duck", ["p", "q", "r"], 3), ("room", ["p", "q", "r"], 3)]
    rows = []
    for seed in range(3):
        rows.append(_row("duck", "p", seed, fscore=0.90 + 0.01 * seed, size_bytes=100))
        rows.append(_row("duck", "q", seed, fscore=0.50 + 0.02 * seed, size_bytes=300))
        rows.append(_row("duck", "r", seed, "not_applicable", reason="needs a closed object"))
        rows.append(_row("room", "p", seed, fscore=0.79 + 0.02 * seed, size_bytes=100))
        rows.append(_row("room", "q", seed, fscore=0.80 + 0.02 * seed, size_bytes=300))
        rows.append(_row("room", "r", seed, "failed", error="out of memory"))
    return cases, rows


def test_aggregate_ranks_and_not_applicable() -> None:
    cases, rows = _suite_rows()
    st = ss.aggregate(cases, rows)
    assert st.cases == ["duck", "room"] and st.plugins == ["p", "q", "r"]
    duck_r, room_r = st.cells[("duck", "r")], st.cells[("room", "r")]
    assert duck_r.state == "not_applicable" and duck_r.reasons == ["needs a closed object"]
    assert room_r.state == "failed" and room_r.errors == ["out of memory"]
    assert duck_r.unranked("fscore") == "not_applicable" and room_r.unranked("size_bytes") == "failed"
    assert st.cells[("duck", "p")].unranked("psnr") == "not_measured"
    assert {p: r.rank for p, r in st.ranks["duck"]["fscore"].items()} == {"p": 1.0, "q": 2.0}
    assert {p: r.rank for p, r in st.ranks["room"]["fscore"].items()} == {"p": 1.5, "q": 1.5}
    assert "r" not in st.ranks["duck"]["size_bytes"]
    assert st.mean_ranks["p"]["fscore"] == ss.MeanRank(1.25, 2)
    assert st.mean_ranks["r"]["fscore"] == ss.MeanRank(None, 0)
    assert st.mean_ranks["q"]["psnr"] == ss.MeanRank(None, 0)
    iv = st.cells[("duck", "p")].metrics["fscore"]
    assert (iv.n, iv.mean) == (3, pytest.approx(0.91))


def test_win_tie_loss_of_a_constructed_case() -> None:
    cases, rows = _suite_rows()
    st = ss.aggregate(cases, rows)
    # fscore: p beats q on duck, ties on room; size (lower better, exact): p beats q on both
    assert st.wtl["fscore"]["p"]["q"] == (1, 1, 0)
    assert st.wtl["fscore"]["q"]["p"] == (0, 1, 1)
    assert st.wtl["size_bytes"]["p"]["q"] == (2, 0, 0)
    assert st.wtl["all"]["p"]["q"] == (3, 1, 0)
    assert st.wtl["all"]["q"]["p"] == (0, 1, 3)
    # r was never ranked: it meets nobody
    assert st.wtl["all"]["p"]["r"] == (0, 0, 0) and st.wtl["all"]["r"]["q"] == (0, 0, 0)
    assert "p" not in st.wtl["all"]["p"]


def test_partial_seeds_and_undeclared_rows() -> None:
    # one of three seeds failed; a NaN metric on one ok seed; a case only the rows name
    cases = [("duck", ["p"], 3)]
    rows = [
        _row("duck", "p", 0, psnr=30.0, fscore=math.nan),
        _row("duck", "p", 1, psnr=32.0, fscore=math.nan),
        _row("duck", "p", 2, "failed", error="boom"),
        _row("mug", "z", 0, psnr=math.inf),
    ]
    st = ss.aggregate(cases, rows)
    cell = st.cells[("duck", "p")]
    assert cell.state == "ok" and cell.counts == {"ok": 2, "failed": 1} and cell.expected == 3
    assert cell.metrics["psnr"].n == 2 and cell.metrics["psnr"].mean == 31.0
    assert cell.unranked("fscore") == "no_finite_value"
    assert st.cases == ["duck", "mug"] and st.case_plugins["mug"] == ["z"]
    assert st.cells[("mug", "z")].unranked("psnr") == "no_finite_value"
    empty = ss.aggregate([("duck", ["p", "q"], 3)], [])
    assert empty.cells[("duck", "q")].state == "not_run"
    assert empty.ranks["duck"]["psnr"] == {}


def test_size_quality_points_are_quartiles_over_ranked_cases() -> None:
    cases = [(c, ["p", "q"], 1) for c in ("a", "b", "c", "d")]
    rows = []
    for i, case in enumerate(("a", "b", "c", "d")):
        rows.append(_row(case, "p", 0, size_bytes=100 * (i + 1), fscore=0.5 + 0.1 * i))
        # q has a size everywhere but an F-score on two cases only: those two count
        rows.append(_row(case, "q", 0, size_bytes=1000, **({"fscore": 0.9} if i < 2 else {})))
    st = ss.aggregate(cases, rows)
    pts = ss.size_quality_points(st, "fscore")
    assert pts["p"].cases == 4
    assert pts["p"].size == pytest.approx(tuple(np.percentile([100, 200, 300, 400], [25, 50, 75])))
    assert pts["p"].quality == pytest.approx(tuple(np.percentile([0.5, 0.6, 0.7, 0.8], [25, 50, 75])))
    assert pts["q"].cases == 2 and pts["q"].quality == pytest.approx((0.9, 0.9, 0.9))
    assert ss.size_quality_points(st, "psnr") == {}
