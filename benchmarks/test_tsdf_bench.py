"""tsdf on the default capture (106 views, 100x100 R2D2): integration, 1M-point query and distance.

Run: .venv/bin/python -m pytest benchmarks/test_tsdf_bench.py --benchmark-only
Group tsdf-integrate times both Open3D paths on the same input (the 95 train views at the
default voxel, 1/128 of the bounds' longest side, 4-voxel band, 8^3 blocks): the tensor
`VoxelBlockGrid` the plugin uses and the legacy `ScalableTSDFVolume`; extra_info holds ms per
frame and what each produced (the legacy volume integrates nothing with open3d-cpu 0.20 here,
which its mesh_vertices = 0 shows). voxblox and nvblox publish per-frame integration times for
640x480 depth frames (nvblox on a GPU); our frames are 100x100, so compare per pixel, not per frame.
Targets on a 2-core CPU: integration < 1 s, query and distance > 1M points/s.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins.tsdf import Tsdf, integrate_legacy, integrate_vbg

N_QUERY = 1_000_000


@pytest.fixture(scope="module")
def built(default_captures: CaptureSet) -> Tsdf:
    rep = Tsdf()
    rep.build(default_captures)
    return rep


def _points(cap: CaptureSet, n: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(cap.bounds[0], cap.bounds[1], (n, 3))


def _mesh_vertices(volume: Any) -> int:
    mesh = volume.extract_triangle_mesh()
    return len(mesh.to_legacy().vertices if hasattr(mesh, "to_legacy") else mesh.vertices)


@pytest.mark.parametrize("path", ["voxel_block_grid", "legacy_scalable"])
def test_integrate(benchmark: Any, default_captures: CaptureSet, path: str) -> None:
    benchmark.group = "tsdf-integrate"
    train = default_captures.train_set()
    rep = Tsdf()
    voxel = rep.voxel_for(default_captures)
    p = Tsdf.Params()
    depth_max = float(default_captures.far + p.trunc_voxels * voxel)
    fn: Callable[..., Any] = integrate_vbg if path == "voxel_block_grid" else integrate_legacy
    volume = benchmark.pedantic(
        fn,
        args=(train, voxel, p.block_resolution, p.trunc_voxels, depth_max),
        rounds=5,
        iterations=1,
        warmup_rounds=1,
    )
    benchmark.extra_info.update(
        frames=train.num_views,
        ms_per_frame=1000 * benchmark.stats.stats.median / train.num_views,
        voxel_size_m=voxel,
        mesh_vertices=_mesh_vertices(volume),
    )


def test_build(benchmark: Any, default_captures: CaptureSet) -> None:
    benchmark.group = "tsdf-build"

    def build() -> Tsdf:
        rep = Tsdf()
        rep.build(default_captures)
        return rep

    rep = benchmark.pedantic(build, rounds=3, iterations=1)
    benchmark.extra_info.update(size_bytes=rep.size(), **rep.stats())


def test_query(benchmark: Any, built: Tsdf, default_captures: CaptureSet) -> None:
    benchmark.group = "tsdf-query"
    pts = _points(default_captures, N_QUERY)
    occ = benchmark(built.query, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        points_per_s=N_QUERY / benchmark.stats.stats.median,
        occupied_fraction=float((occ == 1).mean()),
        unknown_fraction=float((occ == 0.5).mean()),
    )


def test_distance(benchmark: Any, built: Tsdf, default_captures: CaptureSet) -> None:
    benchmark.group = "tsdf-query"
    pts = _points(default_captures, N_QUERY)
    dist = benchmark(built.distance, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        points_per_s=N_QUERY / benchmark.stats.stats.median,
        negative_fraction=float((dist < 0).mean()),
    )
