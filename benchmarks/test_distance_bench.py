"""Occupancy and distance queries of every explicit map on the default capture (106 views, 100x100 R2D2).

Run: .venv/bin/python -m pytest benchmarks/test_distance_bench.py --benchmark-columns=median,ops
Target on a 2-core CPU (the issue's): occupancy and distance queries above 1M points/s for
every explicit map.

A group holds only timings of the same work on the same points, so pytest-benchmark's ratio
column is true:
- `query-1M-<plugin>`: the map's occupancy `query` on 1M points uniform in the scene bounds
  (the harness's `query_rate`), each map at its quick-profile parameters.
- `distance-1M-<plugin>`: `distance` on 1M points of the harness's mix (`bench.harness.distance`: half
  uniform in the bounds, half within 10 cm of the seen surface), and for point_cloud and
  poisson_mesh their exact search `distance_exact` (the baseline the sampled field replaces).
- `distance-reference-<plugin>`: the fast path against its plain reference on the same few
  points (`_distance.distance_reference`, the EDT's KD-tree definition, on 20k points for the
  voxel maps; the mesh's exact `distance_exact` against the NumPy closest-point loop on 50 points).
- `distance-field`: making each map's distance structure once, what the harness reports as
  `distance_prep_s` (the voxel maps' distance transform; the exact distance at the nodes of
  the point cloud's and the mesh's `SampledDistance`).
Every timing records `points_per_s` in extra_info; the `distance` timings also record the
distance errors of the harness (against the exact distance to the simulator's mesh), and the
sampled fields their gap to the exact search (`max_over_exact_mm`, `max_under_exact_mm`,
within the bound `SampledDistance` states) and the share of points sent to it (`exact_share`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.bench.harness.distance import distance_query_points, score_distance
from repbench.core.captures import CaptureSet
from repbench.core.registry import load_registry
from repbench.core.representation import Distance, Representation
from repbench.plugins._distance import GridDistance, SampledDistance, distance_reference

N_QUERY = 1_000_000
N_REFERENCE = 20_000
N_MESH_REFERENCE = 50
EXPLICIT = ("point_cloud", "voxel_carving", "poisson_mesh", "octree", "tsdf")
#: the maps whose `distance` is a `SampledDistance` over an exact `distance_exact`
SAMPLED = ("point_cloud", "poisson_mesh")


@pytest.fixture(scope="module")
def maps(default_captures: CaptureSet, bench_profile: str) -> dict[str, Representation]:
    """Every explicit map with `distance`, built once at the profile's parameters."""
    registry = load_registry()
    out = {}
    for name in EXPLICIT:
        cls = registry.get(name)
        rep = cls(cls.profile_params(bench_profile))
        rep.build(default_captures)
        assert isinstance(rep, Distance), name
        out[name] = rep
    return out


@pytest.fixture(scope="module")
def points(default_captures: CaptureSet) -> np.ndarray:
    """1M points uniform in the bounds (the harness's occupancy `query_rate`)."""
    lo, hi = default_captures.bounds
    return np.random.default_rng(0).uniform(lo, hi, (N_QUERY, 3))


@pytest.fixture(scope="module")
def mix(default_captures: CaptureSet) -> np.ndarray:
    """1M points of the harness's distance mix (seed 2, as `score_distance` below)."""
    gt = default_captures.ground_truth
    assert gt is not None
    return distance_query_points(gt, default_captures.bounds, N_QUERY, seed=2)


def _record_rate(benchmark: Any, n: int) -> None:
    median = benchmark.stats.stats.median
    benchmark.extra_info.update(points=n, points_per_s=n / median, us_per_point=1e6 * median / n)


@pytest.mark.parametrize("name", EXPLICIT)
def test_query(benchmark: Any, maps: dict[str, Representation], points: np.ndarray, name: str) -> None:
    benchmark.group = f"query-1M-{name}"
    benchmark.pedantic(maps[name].query, args=(points,), rounds=5, iterations=1, warmup_rounds=1)
    _record_rate(benchmark, len(points))


@pytest.mark.parametrize("name", EXPLICIT)
def test_distance(
    benchmark: Any,
    maps: dict[str, Representation],
    mix: np.ndarray,
    default_captures: CaptureSet,
    name: str,
) -> None:
    benchmark.group = f"distance-1M-{name}"
    rep = maps[name]
    assert isinstance(rep, Distance)
    dist = benchmark.pedantic(rep.distance, args=(mix,), rounds=5, iterations=1, warmup_rounds=1)
    _record_rate(benchmark, len(mix))
    scores = score_distance(rep, default_captures, N_QUERY, seed=2)
    benchmark.extra_info.update(
        signed=scores["distance_signed"],
        mae_mm=1e3 * scores["distance_mae"],
        p95_mm=1e3 * scores["distance_p95"],
        mae_near_mm=1e3 * scores["distance_mae_near"],
        unsafe_free=scores["distance_unsafe_free"],
        size_bytes=rep.size(),
        negative_fraction=float((dist < 0).mean()),
    )
    if name in SAMPLED:
        field: SampledDistance = rep._sampled()  # type: ignore[attr-defined]
        gap = dist.astype(np.float64) - rep.distance_exact(mix)  # type: ignore[attr-defined]
        benchmark.extra_info.update(
            cell_mm=1e3 * field.cell,
            nodes=int(field.squared.size),
            exact_share=float(field.needs_exact(mix)[0].mean()),
            max_over_exact_mm=1e3 * float(gap.max()),
            max_under_exact_mm=-1e3 * float(gap.min()),
        )


@pytest.mark.parametrize("name", SAMPLED)
def test_distance_exact(benchmark: Any, maps: dict[str, Representation], mix: np.ndarray, name: str) -> None:
    """The exact search on the same points: the baseline of `distance-1M-<name>`."""
    benchmark.group = f"distance-1M-{name}"
    rep = maps[name]
    rep.distance_exact(mix[:1])  # type: ignore[attr-defined]  # its index is made once, lazily
    benchmark.pedantic(rep.distance_exact, args=(mix,), rounds=3, iterations=1, warmup_rounds=1)  # type: ignore[attr-defined]
    _record_rate(benchmark, len(mix))


def _grid(rep: Representation) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """(occupied cells, origin, voxel, signed) of a voxel map, as its `distance` builds them."""
    if rep.name == "voxel_carving":
        return rep.occ, rep.origin, rep.voxel, True  # type: ignore[attr-defined]
    res = float(rep.tree.getResolution())  # type: ignore[attr-defined]
    return rep._state == 1, rep._k0 * res, res, False  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", ["voxel_carving", "octree"])
def test_field_build(benchmark: Any, maps: dict[str, Representation], name: str) -> None:
    benchmark.group = "distance-field"
    occ, origin, voxel, signed = _grid(maps[name])
    field = benchmark.pedantic(GridDistance, args=(occ, origin, voxel, signed), rounds=3, iterations=1)
    benchmark.extra_info.update(cells=int(occ.size), occupied=int(occ.sum()), edt=field.field is not None)


@pytest.mark.parametrize("name", SAMPLED)
def test_sampled_field_build(benchmark: Any, maps: dict[str, Representation], name: str) -> None:
    """The exact distance at every node of the map's `SampledDistance` (its `distance_prep_s`)."""
    benchmark.group = "distance-field"
    rep = maps[name]
    old: SampledDistance = rep._sampled()  # type: ignore[attr-defined]  # the index, made once
    lo, hi = old.lo, old.lo + old.cell * (old.dims - 1)
    field = benchmark.pedantic(SampledDistance, args=(old.exact, lo, hi), rounds=3, iterations=1)
    benchmark.extra_info.update(nodes=int(field.squared.size), cell_mm=1e3 * field.cell)


@pytest.mark.parametrize("path", ["fast", "reference"])
@pytest.mark.parametrize("name", ["voxel_carving", "octree"])
def test_grid_reference(
    benchmark: Any, maps: dict[str, Representation], points: np.ndarray, name: str, path: str
) -> None:
    benchmark.group = f"distance-reference-{name}"
    rep = maps[name]
    assert isinstance(rep, Distance)
    occ, origin, voxel, signed = _grid(rep)
    pts = points[:N_REFERENCE]
    if path == "fast":
        got = benchmark.pedantic(rep.distance, args=(pts,), rounds=5, iterations=1, warmup_rounds=1)
    else:
        got = benchmark.pedantic(
            distance_reference, args=(occ, origin, voxel, signed, pts), rounds=3, iterations=1
        )
    _record_rate(benchmark, len(pts))
    gap = np.abs(np.asarray(got, np.float64) - distance_reference(occ, origin, voxel, signed, pts))
    benchmark.extra_info.update(max_gap_to_reference_voxels=float(gap.max() / voxel))


@pytest.mark.parametrize("path", ["fast", "reference"])
def test_mesh_reference(
    benchmark: Any, maps: dict[str, Representation], points: np.ndarray, path: str
) -> None:
    benchmark.group = "distance-reference-poisson_mesh"
    rep = maps["poisson_mesh"]
    pts = points[:N_MESH_REFERENCE]
    # the exact search (what the sampled field interpolates and falls back to) against NumPy
    fn = rep.distance_exact if path == "fast" else rep.distance_reference  # type: ignore[attr-defined]
    got = benchmark.pedantic(fn, args=(pts,), rounds=3, iterations=1)
    _record_rate(benchmark, len(pts))
    ref = rep.distance_reference(pts)  # type: ignore[attr-defined]
    benchmark.extra_info.update(max_gap_to_reference_m=float(np.abs(np.asarray(got, np.float64) - ref).max()))
