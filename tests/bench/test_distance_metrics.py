"""bench/harness/distance.py: query points, ground truth and metrics, checked against independent code
(a sphere's and a box's analytic distance, hand-computed errors), and the harness's call.

Named test_distance_metrics, not test_distance: tests/ has no packages, so pytest needs basenames
unique across folders (tests/plugins/test_distance.py tests the plugins' distance methods).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import _harness_plugins
import numpy as np
import pytest
from scipy.spatial import cKDTree

from repbench.bench.harness.child import measure
from repbench.bench.harness.distance import (
    NEAR_M,
    ROBOT_RADIUS_M,
    UNIFORM_FRACTION,
    distance_errors,
    distance_query_points,
    score_distance,
    true_distance,
)
from repbench.bench.harness.job import MeasureOptions
from repbench.bench.report import run_report as report
from repbench.core.analytic import analytic_captures, analytic_ground_truth
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.datasets.formats import save_captures
from repbench.plugins.voxel_carving import VoxelCarving

RADIUS = 0.5


@pytest.fixture(scope="module")
def sphere() -> CaptureSet:
    return analytic_captures("sphere", size=RADIUS, views=12, width=32, height=32)


class _Exact:
    """A map whose distance is the analytic sphere's, plus a bias; signed or not."""

    distance_signed: ClassVar[bool] = False

    def __init__(self, bias: float = 0.0) -> None:
        self.bias = bias
        self.calls: list[int] = []

    def distance(self, points: np.ndarray) -> np.ndarray:
        self.calls.append(len(points))
        return (np.abs(np.linalg.norm(points, axis=1) - RADIUS) + self.bias).astype(np.float32)


class _SignedExact(_Exact):
    distance_signed: ClassVar[bool] = True

    def distance(self, points: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(points, axis=1) - RADIUS).astype(np.float32)


# ----------------------------------------------------------------------------- query points
def test_query_points_are_the_stated_mix(sphere: CaptureSet) -> None:
    gt = sphere.ground_truth
    assert gt is not None and gt.visible_points is not None
    pts = distance_query_points(gt, sphere.bounds, 1001, seed=4)
    assert pts.shape == (1001, 3) and pts.dtype == np.float64
    k = round(1001 * UNIFORM_FRACTION)
    lo, hi = sphere.bounds
    assert ((pts[:k] >= lo) & (pts[:k] <= hi)).all()
    # the rest lie within NEAR_M of a visible surface sample (so of the surface), filling the ball
    d, _ = cKDTree(gt.visible_points).query(pts[k:])
    assert d.max() <= NEAR_M + 1e-9
    off = np.abs(np.linalg.norm(pts[k:], axis=1) - RADIUS)
    assert off.max() <= NEAR_M + 1e-9 and (off > NEAR_M / 2).mean() > 0.1
    np.testing.assert_array_equal(pts, distance_query_points(gt, sphere.bounds, 1001, seed=4))
    assert not np.array_equal(pts, distance_query_points(gt, sphere.bounds, 1001, seed=5))


def test_query_points_without_visible_samples_use_the_whole_surface(sphere: CaptureSet) -> None:
    gt = analytic_ground_truth("sphere", RADIUS, grid=8, bounds=sphere.bounds)
    assert gt.visible_points is None
    pts = distance_query_points(gt, sphere.bounds, 200, seed=0)
    d, _ = cKDTree(gt.surface_points).query(pts[100:])
    assert d.max() <= NEAR_M + 1e-6


# ----------------------------------------------------------------------------- ground truth
def test_true_distance_is_the_analytic_sphere_distance(sphere: CaptureSet) -> None:
    gt = sphere.ground_truth
    assert gt is not None
    pts = np.random.default_rng(0).uniform(-1.5, 1.5, (5000, 3))
    # the icosphere's flat facets lie inside the sphere by at most their sagitta (< 0.1 mm)
    np.testing.assert_allclose(
        true_distance(gt, pts), np.abs(np.linalg.norm(pts, axis=1) - RADIUS), atol=2e-4
    )


def test_true_distance_is_the_analytic_box_distance() -> None:
    bounds = np.array([[-0.5] * 3, [0.5] * 3])
    gt = analytic_ground_truth("box", 0.4, grid=8, bounds=bounds)
    pts = np.random.default_rng(1).uniform(-1.0, 1.0, (3000, 3))
    q = np.abs(pts) - 0.4
    sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    np.testing.assert_allclose(true_distance(gt, pts), np.abs(sdf), atol=1e-6)


# ----------------------------------------------------------------------------- metrics
def test_errors_by_hand() -> None:
    truth = np.array([0.0, 0.02, 0.04, 0.08, 0.3])
    pred = np.array([0.01, -0.02, 0.07, 0.08, 0.1])  # the -0.02 of a signed map counts as 0.02
    out = distance_errors(pred, truth)
    err = np.array([0.01, 0.0, 0.03, 0.0, 0.2])
    assert out["distance_mae"] == pytest.approx(err.mean())
    assert out["distance_p95"] == pytest.approx(np.percentile(err, 95))
    assert out["distance_mae_near"] == pytest.approx(err[:4].mean())  # truth < 10 cm
    # truly within 5 cm: 0.0, 0.02, 0.04; the map puts the last at 7 cm: 1 of 3 unsafe
    assert out["distance_unsafe_free"] == pytest.approx(1 / 3)
    assert (out["distance_points"], out["distance_near_points"], out["distance_collision_points"]) == (
        5,
        4,
        3,
    )


def test_the_bands_follow_the_true_distance_not_the_map_s() -> None:
    # each pair is on opposite sides of a band: the truth, not the answer, decides the band
    truth = np.array([0.03, 0.08, 0.30, 0.20])
    pred = np.array([0.20, 0.15, 0.02, 0.01])
    err = np.abs(pred - truth)
    out = distance_errors(pred, truth)
    # near (< 10 cm) are the first two, which the map puts beyond 10 cm
    assert out["distance_near_points"] == 2
    assert out["distance_mae_near"] == pytest.approx(err[:2].mean())
    # within 5 cm is only the first, which the map calls free: all unsafe, though the map
    # puts the last two within 5 cm
    assert out["distance_collision_points"] == 1
    assert out["distance_unsafe_free"] == 1.0


def test_errors_when_nothing_is_near() -> None:
    out = distance_errors(np.array([1.0, 2.0]), np.array([1.5, 2.0]))
    assert out["distance_mae"] == pytest.approx(0.25)
    assert out["distance_mae_near"] is None and out["distance_unsafe_free"] is None


def test_score_an_exact_map(sphere: CaptureSet) -> None:
    rep = _Exact()
    out = score_distance(rep, sphere, 2000, seed=0)
    assert out["distance_mae"] < 1e-4 and out["distance_p95"] < 2e-4
    assert out["distance_unsafe_free"] == 0.0
    assert out["distance_signed"] is False and out["distance_rate"] > 0
    assert out["distance_points"] == 2000 and out["distance_near_points"] >= 1000
    assert rep.calls == [1, 2000]  # the one-point call (lazy setup) is not in the rate


def test_score_a_biased_map_is_unsafe(sphere: CaptureSet) -> None:
    out = score_distance(_Exact(bias=ROBOT_RADIUS_M + 0.01), sphere, 2000, seed=0)
    assert out["distance_mae"] == pytest.approx(0.06, abs=1e-4)
    assert out["distance_mae_near"] == pytest.approx(0.06, abs=1e-4)
    assert out["distance_unsafe_free"] == 1.0  # every point within 5 cm is called free


def test_a_signed_map_is_compared_by_magnitude(sphere: CaptureSet) -> None:
    out = score_distance(_SignedExact(), sphere, 2000, seed=0)
    assert out["distance_signed"] is True
    assert out["distance_mae"] < 1e-4 and out["distance_unsafe_free"] == 0.0


def test_bad_answers_and_no_ground_truth(sphere: CaptureSet) -> None:
    class Short(_Exact):
        def distance(self, points: np.ndarray) -> np.ndarray:
            return np.zeros(max(len(points) - 1, 0), np.float32)

    class Nan(_Exact):
        def distance(self, points: np.ndarray) -> np.ndarray:
            return np.full(len(points), np.nan, np.float32)

    with pytest.raises(ValueError, match="shape"):
        score_distance(Short(), sphere, 10, seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        score_distance(Nan(), sphere, 10, seed=0)
    bare = analytic_captures("sphere", size=RADIUS, views=4, width=8, height=8)
    bare.ground_truth = None
    with pytest.raises(InputError, match="ground truth"):
        score_distance(_Exact(), bare, 10, seed=0)


# ----------------------------------------------------------------------------- the harness
@pytest.fixture(scope="module")
def captures_dir(sphere: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(sphere, folder)
    return folder


def _measure(cls: type, captures_dir: Path, run_dir: Path, **options: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    opts = MeasureOptions(query_points=1000, surface_points=500, gt_points=500, saved_renders=0, **options)
    measure(cls, cls.profile_params("smoke"), captures_dir, run_dir, opts, out, lambda _stage: None)
    return out


def test_harness_measures_distance_of_a_distance_map(captures_dir: Path, tmp_path: Path) -> None:
    out = _measure(VoxelCarving, captures_dir, tmp_path, distance_points=3000)
    assert out["distance_points"] == 3000 and out["distance_signed"] is True
    # the carved hull of 9 views at 32^3: within a couple of voxels (3.9 cm) on average
    assert 0 < out["distance_mae"] < 0.04 and out["distance_mae_near"] < 0.04
    assert 0 <= out["distance_unsafe_free"] < 0.2 and out["distance_rate"] > 0
    assert out["distance_prep_s"] >= 0
    assert _measure(VoxelCarving, captures_dir, tmp_path / "b")["distance_points"] == 1000  # query_points


def test_harness_skips_maps_without_distance(captures_dir: Path, tmp_path: Path) -> None:
    out = _measure(_harness_plugins.BallMap, captures_dir, tmp_path)
    assert out["query_rate"] > 0 and not any(k.startswith("distance") for k in out)


# ----------------------------------------------------------------------------- the report
def _row(name: str, size: float, **extra: Any) -> dict[str, Any]:
    return {"name": name, "status": "ok", "size_bytes": size * 1e6, **extra}


def test_report_distance_table_and_panel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = [
        _row(
            "voxel_carving",
            2.0,
            distance_signed=True,
            distance_mae=0.0123,
            distance_p95=0.04,
            distance_mae_near=0.008,
            distance_unsafe_free=0.0125,
            distance_rate=4.5e6,
            chamfer_l1=0.009,
        ),
        _row("point_cloud", 0.25, distance_signed=False, distance_mae=0.02, chamfer_l1=0.007),
        _row("tiny_nerf", 1.5, psnr=28.0),  # no distance
    ]
    tables = {title: t for title, t, _ in report.result_tables(rows)}
    header, body = tables["Distance"]
    cells = [dict(zip(header, r, strict=True)) for r in body]
    assert (cells[0]["distance"], cells[0]["distance MAE mm"], cells[0]["p95 mm"]) == (
        "signed",
        "12.30",
        "40.00",
    )
    assert (cells[0]["MAE < 10 cm mm"], cells[0]["unsafe free < 5 cm"]) == ("8.00", "0.0125")
    assert cells[0]["distance Mpt/s"] == "4.500"
    assert (cells[1]["distance"], cells[2]["distance"], cells[2]["distance MAE mm"]) == ("unsigned", "-", "-")
    seen: list[Any] = []
    real = report.save_figure

    def keep(fig: Any, path: Path) -> Path:
        seen.extend(fig.axes)
        return real(fig, path)

    monkeypatch.setattr(report, "save_figure", keep)
    assert report.figure_pareto(rows, tmp_path / "p.png") is not None
    assert [ax.get_ylabel().split(",")[0] for ax in seen] == ["PSNR", "Chamfer-L1", "distance MAE"]
    ys = sorted(float(c.get_offsets()[0][1]) for c in seen[2].collections)
    assert ys == pytest.approx([12.3, 20.0])  # millimetres
