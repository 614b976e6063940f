"""The metric rows the harness writes: per-view PSNR beside pooled, visible beside whole geometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.measurements import geometry_metrics, image_metrics, psnr_summary
from repbench.core import metrics
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet, GroundTruth


def test_psnr_is_the_mean_of_per_view_psnr_beside_the_pooled_value() -> None:
    target = np.full((2, 4, 4, 3), 0.5)
    pred = target.copy()
    pred[0] += 0.1  # MSE 1e-2: 20 dB
    pred[1] += 0.01  # MSE 1e-4: 40 dB
    mask = np.zeros((2, 4, 4), bool)
    mask[0, :2] = True  # view 1 has no object pixels: left out of the object mean
    out = psnr_summary(pred, target, mask)
    assert out["psnr_views"] == pytest.approx([20.0, 40.0])
    assert out["psnr"] == pytest.approx(30.0)
    assert out["psnr_std"] == pytest.approx(math.sqrt(200.0))  # sample std (ddof 1), as nerfstudio
    assert out["psnr_pooled"] == pytest.approx(-10 * math.log10((1e-2 + 1e-4) / 2))
    assert out["psnr_object"] == pytest.approx(20.0)
    assert out["psnr_object_pooled"] == pytest.approx(20.0)


def test_a_perfect_view_makes_the_mean_infinite_and_the_spread_unknown() -> None:
    target = np.full((2, 4, 4, 3), 0.5)
    pred = target.copy()
    pred[0] += 0.1
    out = psnr_summary(pred, target, np.ones((2, 4, 4), bool))
    assert out["psnr"] == math.inf and out["psnr_std"] is None
    assert out["psnr_pooled"] == pytest.approx(-10 * math.log10(0.01 / 2))


class _Constant:
    """Renders one colour everywhere: the constant baseline itself."""

    def __init__(self, colour: np.ndarray) -> None:
        self.colour = np.asarray(colour, np.float32)

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        shape = (camera.height, camera.width)
        return np.broadcast_to(self.colour, (*shape, 3)).copy(), np.full(shape, np.nan, np.float32)


def test_collapse_compares_pooled_with_pooled(sphere_captures: CaptureSet, tmp_path: Path) -> None:
    rep = _Constant(sphere_captures.background)
    out = image_metrics(rep, sphere_captures, tmp_path, "flat", MeasureOptions(saved_renders=0))
    targets = np.stack([sphere_captures.target_rgb(i) for i in sphere_captures.test.tolist()])
    baseline = metrics.constant_baselines(targets, sphere_captures.background)["background"]
    # the pooled PSNR of the background image is the background baseline, to the last bit
    assert out["psnr_pooled"] == baseline
    assert out["psnr"] != out["psnr_pooled"]  # views differ, so the mean of per-view does too
    assert out["collapsed"] is True
    assert len(out["psnr_views"]) == out["test_views"] == len(sphere_captures.test)


def _grid(z: float, n: int = 11) -> np.ndarray:
    """(n*n, 3) float32 grid on the unit square at height z."""
    u = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1).astype(np.float32)


def _ground_truth(visible: np.ndarray | None) -> GroundTruth:
    """A unit cube's top and bottom faces sampled as a grid; the cameras saw only the top."""
    corners = np.array([[0, 0, 0], [1, 1, 1]], np.float64)
    return GroundTruth(
        vertices=corners,
        faces=np.zeros((0, 3), np.int64),
        surface_points=np.concatenate([_grid(1.0), _grid(0.0)]),
        occupancy=np.ones((2, 2, 2), bool),
        occupancy_origin=np.zeros(3),
        occupancy_voxel=0.5,
        visible_points=visible,
    )


class _Surface:
    def __init__(self, points: np.ndarray) -> None:
        self.points = points

    def surface_points(self, n: int) -> np.ndarray:
        return self.points


def test_geometry_headline_is_the_seen_surface_and_whole_is_beside_it() -> None:
    out = geometry_metrics(_Surface(_grid(1.0)), _ground_truth(_grid(1.0)), MeasureOptions())
    assert out["geometry_reference"] == "visible"
    assert out["fscore_threshold"] == pytest.approx(0.01 * math.sqrt(3))
    # the top face exactly: perfect against what was seen
    assert (out["chamfer_l1"], out["fscore"], out["precision"], out["recall"]) == (0.0, 1.0, 1.0, 1.0)
    # against the whole surface, the unseen bottom (1 m below the top) is missed
    assert out["chamfer_l1_whole"] == pytest.approx(0.25)  # (0 + (0 + 1) / 2) / 2
    assert out["precision_whole"] == 1.0 and out["recall_whole"] == 0.5
    assert out["fscore_whole"] == pytest.approx(2 / 3)


def test_geometry_without_visible_points_is_against_the_whole_surface() -> None:
    out = geometry_metrics(_Surface(_grid(1.0)), _ground_truth(None), MeasureOptions())
    assert out["geometry_reference"] == "whole"
    assert out["recall"] == out["recall_whole"] == 0.5
    assert out["chamfer_l1"] == out["chamfer_l1_whole"] == pytest.approx(0.25)
