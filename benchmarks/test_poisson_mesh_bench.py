"""poisson_mesh on the default capture (106 views, 100x100 R2D2): build, 1M-point query, render.

Run: .venv/bin/pytest benchmarks/test_poisson_mesh_bench.py --benchmark-only
Targets on a 2-core CPU: build < 10 s, query > 1M points/s. The group "poisson_mesh-build"
also holds Poisson on every raw depth point (voxel_size=0, no down-sampling), run once: both
build a mesh from the same capture (the same `raw_points` in extra_info), so the ratio is the
cost of skipping the down-sampling, and `size_bytes`/`vertices` show what it buys.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins._cloud import cloud_from_views
from repbench.plugins.poisson_mesh import PoissonMesh

N_QUERY = 1_000_000


def _build(captures: CaptureSet, params: PoissonMesh.Params) -> PoissonMesh:
    rep = PoissonMesh(params)
    rep.build(captures)
    return rep


@pytest.fixture(scope="module")
def built(default_captures: CaptureSet) -> PoissonMesh:
    return _build(default_captures, PoissonMesh.Params())


def _info(benchmark: Any, rep: PoissonMesh) -> None:
    benchmark.extra_info.update(
        size_bytes=rep.size(), vertices=len(rep.vertices), faces=len(rep.faces), **rep.params.to_dict()
    )


def test_build_default(benchmark: Any, default_captures: CaptureSet) -> None:
    benchmark.group = "poisson_mesh-build"
    rep = benchmark.pedantic(_build, args=(default_captures, PoissonMesh.Params()), rounds=3, iterations=1)
    _info(benchmark, rep)
    benchmark.extra_info["raw_points"] = len(cloud_from_views(default_captures).points)
    benchmark.extra_info["raw_points_per_s"] = (
        benchmark.extra_info["raw_points"] / benchmark.stats.stats.median
    )


def test_build_all_raw_points(benchmark: Any, default_captures: CaptureSet) -> None:
    # the reference the down-sampling avoids: Poisson on every raw point (tens of seconds)
    benchmark.group = "poisson_mesh-build"
    params = PoissonMesh.Params(voxel_fraction=0.0)
    rep = benchmark.pedantic(_build, args=(default_captures, params), rounds=1, iterations=1)
    _info(benchmark, rep)
    benchmark.extra_info["raw_points"] = len(cloud_from_views(default_captures).points)
    benchmark.extra_info["raw_points_per_s"] = (
        benchmark.extra_info["raw_points"] / benchmark.stats.stats.median
    )


def test_query(benchmark: Any, built: PoissonMesh, default_captures: CaptureSet) -> None:
    benchmark.group = "poisson_mesh-query"
    pts = np.random.default_rng(0).uniform(
        default_captures.bounds[0], default_captures.bounds[1], size=(N_QUERY, 3)
    )
    built.query(pts[:10])  # the RaycastingScene's BVH is built lazily: not part of the rate
    occ = benchmark(built.query, pts)
    benchmark.extra_info.update(
        points=N_QUERY,
        occupied_fraction=float(occ.mean()),
        points_per_s=N_QUERY / benchmark.stats.stats.median,
    )


def test_render(benchmark: Any, built: PoissonMesh, default_captures: CaptureSet) -> None:
    benchmark.group = "poisson_mesh-render"
    cam = default_captures.cameras[int(default_captures.test[0])]
    benchmark(built.render, cam)
    pixels = cam.width * cam.height
    benchmark.extra_info.update(pixels=pixels, pixels_per_s=pixels / benchmark.stats.stats.median)
