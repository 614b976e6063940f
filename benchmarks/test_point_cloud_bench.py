"""point_cloud on the default capture (106 views, 100x100 R2D2): build, 1M-point query, render.

Run: .venv/bin/pytest benchmarks/test_point_cloud_bench.py --benchmark-only
Targets on a 2-core CPU: build < 0.5 s, query > 1M points/s.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins._cloud import cloud_from_views
from repbench.plugins.point_cloud import PointCloud

N_QUERY = 1_000_000


@pytest.fixture(scope="module")
def built(default_captures: CaptureSet) -> PointCloud:
    rep = PointCloud()
    rep.build(default_captures)
    return rep


def test_build(benchmark: Any, default_captures: CaptureSet) -> None:
    benchmark.group = "point_cloud-build"

    def build() -> PointCloud:
        rep = PointCloud()
        rep.build(default_captures)
        return rep

    rep = benchmark(build)
    benchmark.extra_info.update(
        size_bytes=rep.size(),
        points=len(rep.points),
        raw_points=len(cloud_from_views(default_captures).points),
        spacing_m=rep.spacing,
    )


def test_query(benchmark: Any, built: PointCloud, default_captures: CaptureSet) -> None:
    benchmark.group = "point_cloud-query"
    pts = np.random.default_rng(0).uniform(
        default_captures.bounds[0], default_captures.bounds[1], size=(N_QUERY, 3)
    )
    built.query(pts[:10])  # the KD-tree and spacing are built lazily: not part of the rate
    occ = benchmark(built.query, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        occupied_fraction=float((occ > 0).mean()),
        points_per_s=N_QUERY / benchmark.stats.stats.median,
    )


def test_render(benchmark: Any, built: PointCloud, default_captures: CaptureSet) -> None:
    benchmark.group = "point_cloud-render"
    cam = default_captures.cameras[int(default_captures.test[0])]
    benchmark(built.render, cam)
    pixels = cam.width * cam.height
    benchmark.extra_info.update(pixels=pixels, pixels_per_s=pixels / benchmark.stats.stats.median)
