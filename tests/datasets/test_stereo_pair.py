"""The Middlebury 2014 motorcycle pair (scikit-image's copy) as a two-view real capture: its
geometry against the stereo relation, and every depth-based map built from it through the
registry (smoke profile), scored against independent computations of the metrics."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.core.metrics import depth_errors, psnr
from repbench.core.registry import load_registry
from repbench.datasets.stereo_pair import MOTORCYCLE, disparity_depth, motorcycle_captures

STRIDE = 4  # 125 x 185 pixels: seconds per map
#: the maps that build from depth (voxel carving needs masks, the NeRFs images only)
DEPTH_MAPS = ("point_cloud", "poisson_mesh", "octree", "tsdf", "gaussian_splats")


@cache
def moto() -> CaptureSet:
    return motorcycle_captures(STRIDE)


def test_depth_is_middleburys_formula_and_the_right_camera_sees_u_minus_d() -> None:
    from skimage import data

    _, _, disp = data.stereo_motorcycle()
    z = disparity_depth(disp, MOTORCYCLE)
    i, j = np.argwhere(np.isfinite(disp))[len(np.argwhere(np.isfinite(disp))) // 2]
    assert z[i, j] == pytest.approx(994.978 * 0.193001 / (disp[i, j] + 31.086), rel=1e-6)
    assert np.isnan(z[~np.isfinite(disp)]).all()
    c = motorcycle_captures(1)
    assert c.image_size == (500, 741) and c.ground_truth is None and c.metadata["has_masks"] is False
    left, right = c.cameras
    pts, valid = left.unproject(c.depth[0])
    uv, depth_r = right.project(pts)
    vv, uu = np.nonzero(valid)
    # u_R = u_L - d in pixel centres (+ 0.5 in repbench's coordinates), same row, same depth
    np.testing.assert_allclose(uv[:, 0], uu + 0.5 - disp[valid], atol=1e-4)  # float32 depth
    np.testing.assert_allclose(uv[:, 1], vv + 0.5, atol=1e-6)
    np.testing.assert_allclose(depth_r, c.depth[0][valid], rtol=1e-6)


def _depth_loop(pred: np.ndarray, target: np.ndarray) -> tuple[float, float, float]:
    """abs rel, RMSE and delta < 1.25 one pixel at a time (valid pixels of both)."""
    rel, sq, within, n = 0.0, 0.0, 0, 0
    for p, t in zip(pred.ravel().tolist(), target.ravel().tolist(), strict=True):
        if math.isfinite(t) and t > 0 and math.isfinite(p) and p > 0:
            n += 1
            rel += abs(p - t) / t
            sq += (p - t) ** 2
            within += max(p / t, t / p) < 1.25
    return rel / n, math.sqrt(sq / n), within / n


@pytest.mark.slow
@pytest.mark.parametrize("plugin", DEPTH_MAPS)
def test_every_depth_map_builds_from_the_real_pair_and_is_scored(plugin: str) -> None:
    from skimage.metrics import peak_signal_noise_ratio

    registry = load_registry()
    if plugin not in registry.names():
        pytest.skip(f"{plugin} is not registered here")
    cls = registry.get(plugin)
    c = moto()
    train = c.train_set()
    assert cls.not_applicable(train) is None
    rep = cls(cls.profile_params("smoke"))
    rep.build(train)
    _, depth_l = rep.render(c.cameras[0])  # type: ignore[attr-defined]
    errors = depth_errors(depth_l, c.depth[0])
    want = _depth_loop(np.asarray(depth_l, np.float64), c.depth[0].astype(np.float64))
    assert (errors["abs_rel"], errors["rmse"], errors["delta_1_25"]) == pytest.approx(want, rel=1e-9)
    # a map of the left view's depth puts the scene where the sensor saw it; smoke builds, so
    # loose bounds (measured: abs rel 0.007 to 0.12, delta 0.83 to 0.997, coverage 0.18 to 1)
    assert errors["abs_rel"] < 0.25 and errors["delta_1_25"] > 0.7 and errors["coverage"] > 0.1
    rgb_r, _ = rep.render(c.cameras[1])  # type: ignore[attr-defined]
    target = c.target_rgb(1)  # no masks: the whole image is the target
    assert np.array_equal(target, c.rgb[1] / np.float32(255))
    ours = psnr(rgb_r, target)
    theirs = peak_signal_noise_ratio(target.astype(np.float64), np.asarray(rgb_r, np.float64), data_range=1.0)
    assert ours == pytest.approx(theirs, rel=1e-5) and math.isfinite(ours)


def test_voxel_carving_is_not_applicable_without_masks() -> None:
    registry = load_registry()
    if "voxel_carving" not in registry.names():
        pytest.skip("voxel_carving is not registered here")
    reason = registry.get("voxel_carving").not_applicable(moto().train_set())
    assert reason is not None and "mask" in reason
