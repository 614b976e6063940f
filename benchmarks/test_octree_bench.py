"""octree on the default capture (106 views, 100x100 R2D2): build at 1 cm, 1M-point query.

Run: .venv/bin/pytest benchmarks/test_octree_bench.py --benchmark-only
Targets on a 2-core CPU: build at 1 cm < 5 s (rays clipped to the bounds; the reference,
insertPointCloud from the camera, takes over a minute and is not timed here), query > 1M
points/s (group octree-query also times the per-point tree.search reference on 20k points).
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


def test_query(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-query"
    pts = _points(default_captures, N_QUERY)
    occ = benchmark(built.query, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        points_per_s=N_QUERY / benchmark.stats.stats.median,
        occupied_fraction=float((occ == 1).mean()),
        unknown_fraction=float((occ == 0.5).mean()),
    )


def test_query_reference_search(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-query"
    pts = _points(default_captures, N_REFERENCE)
    benchmark.pedantic(built.query_reference, (pts,), rounds=3, iterations=1)
    benchmark.extra_info.update(points=N_REFERENCE, points_per_s=N_REFERENCE / benchmark.stats.stats.median)


def test_render(benchmark: Any, built: Octree, default_captures: CaptureSet) -> None:
    benchmark.group = "octree-render"
    cam = default_captures.cameras[int(default_captures.test[0])]
    _, depth = benchmark(built.render, cam)
    benchmark.extra_info.update(hit_fraction=float(np.isfinite(depth).mean()))
