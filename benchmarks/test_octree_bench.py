"""octree on the default capture (106 views, 100x100 R2D2): build, occupancy queries, render.

Run: .venv/bin/pytest benchmarks/test_octree_bench.py --benchmark-columns=median,ops
Targets on a 2-core CPU: build at the default leaf < 5 s (rays clipped to the bounds; the
reference, insertPointCloud from the camera, takes over a minute and is not timed here),
query > 1M points/s.

A group holds only timings of the same work, so pytest-benchmark's ratio column is true:
`octree-query-20k` times the fast query and the per-point `tree.search` reference on the same
20k points (the reference is too slow for more); `octree-query-1M` times the fast query alone
on 1M points. Every query records `points_per_s` (and `us_per_point`) in extra_info, the
rate to compare across groups.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins.octree import Octree

N_QUERY = 1_000_000
N_REFERENCE = 20_000


@pytest.fixture(scope="module")
def built(default_captures: CaptureSet) -> Octree:
    rep = Octree()
    rep.build(default_captures)
    return rep


def _points(cap: CaptureSet, n: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(cap.bounds[0], cap.bounds[1], (n, 3))


def test_build(benchmark: Any, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-build"

    def build() -> Octree:
        rep = Octree()
        rep.build(default_captures)
        return rep

    rep = benchmark.pedantic(build, rounds=3, iterations=1)
    train = default_captures.train_set()
    raw = int((np.isfinite(train.depth) & (train.depth > 0)).sum())
    benchmark.extra_info.update(size_bytes=rep.size(), raw_points=raw, **rep.stats())


def _record_rate(benchmark: Any, n: int) -> None:
    median = benchmark.stats.stats.median
    benchmark.extra_info.update(points=n, points_per_s=n / median, us_per_point=1e6 * median / n)


def _record_fractions(benchmark: Any, occ: np.ndarray) -> None:
    benchmark.extra_info.update(
        occupied_fraction=float((occ == 1).mean()), unknown_fraction=float((occ == 0.5).mean())
    )


def test_query_20k(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-query-20k"
    pts = _points(default_captures, N_REFERENCE)
    occ = benchmark(built.query, pts)
    _record_rate(benchmark, N_REFERENCE)
    _record_fractions(benchmark, occ)


def test_query_reference_search_20k(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-query-20k"
    pts = _points(default_captures, N_REFERENCE)
    occ = benchmark.pedantic(built.query_reference, (pts,), rounds=3, iterations=1)
    _record_rate(benchmark, N_REFERENCE)
    _record_fractions(benchmark, occ)
    # the timing is only worth comparing if both paths give the same answer
    assert np.array_equal(occ, built.query(pts))


def test_query_1m(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-query-1M"
    pts = _points(default_captures, N_QUERY)
    occ = benchmark(built.query, pts)
    _record_rate(benchmark, N_QUERY)
    _record_fractions(benchmark, occ)


def test_render(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-render"
    cam = default_captures.cameras[int(default_captures.test[0])]
    _, depth = benchmark(built.render, cam)
    benchmark.extra_info.update(hit_fraction=float(np.isfinite(depth).mean()))
