"""voxel_carving on the default capture (106 views, 100x100 R2D2): carving, build, 1M-point query.

Run: .venv/bin/pytest benchmarks/test_voxel_carving_bench.py --benchmark-only
Targets on a 2-core CPU: carving at 128^3 < 1 s (group voxel_carving-carve also times Open3D's
`carve_silhouette` on the same grid and masks, so the ratio shows), query > 1M points/s.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins.voxel_carving import VoxelCarving, carve_fast, grid_for_bounds, open3d_carve

N_QUERY = 1_000_000
RESOLUTION = 128


@pytest.fixture(scope="module")
def train(default_captures: CaptureSet) -> CaptureSet:
    return default_captures.train_set()


@pytest.fixture(scope="module")
def built(default_captures: CaptureSet) -> VoxelCarving:
    rep = VoxelCarving(VoxelCarving.Params(resolution=RESOLUTION))
    rep.build(default_captures)
    return rep


def test_carve_fast(benchmark: Any, train: CaptureSet) -> None:
    benchmark.group = "voxel_carving-carve"
    origin, voxel, dims = grid_for_bounds(train.bounds, RESOLUTION)
    occ = benchmark(carve_fast, train.mask, train.cameras, origin, voxel, dims)
    benchmark.extra_info.update(dims=list(dims), voxels=int(occ.sum()), views=train.num_views)


def test_carve_open3d(benchmark: Any, train: CaptureSet) -> None:
    benchmark.group = "voxel_carving-carve"
    origin, voxel, dims = grid_for_bounds(train.bounds, RESOLUTION)
    occ = benchmark.pedantic(
        open3d_carve, (train.mask, train.cameras, origin, voxel, dims), rounds=3, iterations=1
    )
    ours = carve_fast(train.mask, train.cameras, origin, voxel, dims)
    benchmark.extra_info.update(
        dims=list(dims),
        voxels=int(occ.sum()),
        plugin_voxels=int(ours.sum()),
        open3d_over_plugin=float(occ.sum() / max(1, ours.sum())),
    )


def test_build(benchmark: Any, default_captures: CaptureSet) -> None:
    benchmark.group = "voxel_carving-build"

    def build() -> VoxelCarving:
        rep = VoxelCarving(VoxelCarving.Params(resolution=RESOLUTION))
        rep.build(default_captures)
        return rep

    rep = benchmark(build)
    benchmark.extra_info.update(size_bytes=rep.size(), **rep.stats())


def test_query(benchmark: Any, built: VoxelCarving, default_captures: CaptureSet) -> None:
    benchmark.group = "voxel_carving-query"
    pts = np.random.default_rng(0).uniform(
        default_captures.bounds[0], default_captures.bounds[1], (N_QUERY, 3)
    )
    occ = benchmark(built.query, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        occupied_fraction=float(occ.mean()),
        points_per_s=N_QUERY / benchmark.stats.stats.median,
    )


def test_render(benchmark: Any, built: VoxelCarving, default_captures: CaptureSet) -> None:
    benchmark.group = "voxel_carving-render"
    cam = default_captures.cameras[int(default_captures.test[0])]
    _, depth = benchmark(built.render, cam)
    benchmark.extra_info.update(hit_fraction=float(np.isfinite(depth).mean()))
