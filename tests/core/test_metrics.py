"""Metrics against known answers."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from repbench.core import metrics


def _image(seed: int = 0, shape: tuple[int, ...] = (24, 20, 3)) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, shape).astype(np.float32)


# ----------------------------------------------------------------------------- PSNR
def test_psnr_of_identical_images_is_infinite() -> None:
    img = _image()
    assert metrics.psnr(img, img) == math.inf
    assert metrics.format_metric(metrics.psnr(img, img)) == "inf"


def test_psnr_known_value() -> None:
    # an error of 0.1 everywhere: MSE 0.01, PSNR 20 dB
    target = np.full((8, 8, 3), 0.5, np.float32)
    assert metrics.psnr(target + 0.1, target) == pytest.approx(20.0, abs=1e-5)


def test_psnr_with_mask_counts_only_masked_pixels() -> None:
    target = np.zeros((4, 4, 3))
    pred = target.copy()
    pred[0] = 1.0  # wrong only in row 0
    mask = np.zeros((4, 4), bool)
    mask[1:] = True
    assert metrics.psnr(pred, target, mask) == math.inf
    mask[0, 0] = True  # one wrong pixel of 13: MSE 1/13
    assert metrics.psnr(pred, target, mask) == pytest.approx(10 * math.log10(13))
    assert math.isnan(metrics.psnr(pred, target, np.zeros((4, 4), bool)))


# ----------------------------------------------------------------------------- SSIM
def test_ssim_of_an_image_with_itself_is_one() -> None:
    img = _image()
    assert metrics.ssim(img, img) == pytest.approx(1.0, abs=1e-12)


def test_ssim_of_constant_images_has_the_closed_form() -> None:
    # no variance: SSIM = (2 a b + c1) / (a^2 + b^2 + c1) everywhere
    a, b = 0.3, 0.7
    c1 = (metrics.SSIM_K1 * 1.0) ** 2
    want = (2 * a * b + c1) / (a * a + b * b + c1)
    got = metrics.ssim(np.full((16, 16, 3), a), np.full((16, 16, 3), b))
    assert got == pytest.approx(want, rel=1e-12)


def test_ssim_matches_a_torch_reference() -> None:
    pytest.importorskip("torch")
    import torch
    import torch.nn.functional as F

    x, y = _image(1, (2, 20, 17, 3)), _image(2, (2, 20, 17, 3))
    g = torch.from_numpy(metrics.gaussian_window())
    w = torch.outer(g, g)[None, None].repeat(3, 1, 1, 1)

    def filt(t: torch.Tensor) -> torch.Tensor:  # 'valid': no padding
        return F.conv2d(t, w, groups=3)

    tx = torch.from_numpy(x.astype(np.float64)).permute(0, 3, 1, 2)
    ty = torch.from_numpy(y.astype(np.float64)).permute(0, 3, 1, 2)
    c1, c2 = 0.01**2, 0.03**2
    mx, my = filt(tx), filt(ty)
    sxx, syy, sxy = filt(tx * tx) - mx**2, filt(ty * ty) - my**2, filt(tx * ty) - mx * my
    ref = ((2 * mx * my + c1) * (2 * sxy + c2) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))).mean()
    assert metrics.ssim(x, y) == pytest.approx(float(ref), abs=1e-12)


def test_ssim_rejects_images_smaller_than_the_window() -> None:
    with pytest.raises(ValueError, match="at least 11x11"):
        metrics.ssim(np.zeros((10, 30, 3)), np.zeros((10, 30, 3)))


# ----------------------------------------------------------------------------- LPIPS
def test_lpips_is_unavailable_without_the_package(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "lpips" else real(name, *a)
    )
    status = metrics.lpips_status()
    assert status == metrics.LpipsStatus(False, "lpips package not installed")
    with pytest.raises(RuntimeError, match="lpips package not installed"):
        metrics.LpipsMetric()


# ----------------------------------------------------------------------------- geometry
def _grid_points() -> np.ndarray:
    # points 1 m apart, so a small shift keeps every nearest neighbour
    g = np.arange(4, dtype=np.float64)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_chamfer_of_a_set_with_itself_is_zero() -> None:
    pts = _grid_points()
    assert metrics.chamfer_l1(pts, pts) == 0.0


def test_chamfer_of_a_shifted_copy_is_the_shift() -> None:
    pts = _grid_points()
    shift = np.array([0.03, -0.04, 0.0])  # length 0.05
    assert metrics.chamfer_l1(pts + shift, pts) == pytest.approx(0.05, abs=1e-12)


def test_fscore_precision_and_recall() -> None:
    pts = _grid_points()
    assert metrics.fscore(pts, pts, 0.01) == {"precision": 1.0, "recall": 1.0, "fscore": 1.0}
    assert metrics.fscore(pts + np.array([0.1, 0, 0]), pts, 0.01)["fscore"] == 0.0
    # half of the prediction is near the truth, the truth is fully covered
    pred = np.concatenate([pts, pts + np.full(3, 0.5)])
    f = metrics.fscore(pred, pts, 0.01)
    assert (f["precision"], f["recall"]) == (0.5, 1.0)
    assert f["fscore"] == pytest.approx(2 * 0.5 / 1.5)


def test_occupancy_iou() -> None:
    grid = np.zeros((4, 4, 4), bool)
    grid[1:3, 1:3, 1:3] = True
    assert metrics.occupancy_iou(grid, grid) == 1.0
    half = grid.copy()
    half[1] = False
    assert metrics.occupancy_iou(half, grid) == 0.5
    empty = np.zeros_like(grid)
    assert metrics.occupancy_iou(empty, empty) == 1.0
    assert metrics.occupancy_iou(empty, grid) == 0.0


# ----------------------------------------------------------------------------- baselines
def test_constant_baselines() -> None:
    bg = np.ones(3, np.float32)
    targets = np.ones((2, 8, 8, 3), np.float32)
    targets[:, :4] = 0.5  # half the pixels at 0.5, half background
    base = metrics.constant_baselines(targets, bg)
    assert base["background"] == pytest.approx(-10 * math.log10(0.5 * 0.25))
    # mean colour 0.75: every pixel off by 0.25
    assert base["mean"] == pytest.approx(-10 * math.log10(0.0625))
    assert metrics.constant_baselines(np.ones((1, 4, 4, 3)), bg)["background"] == math.inf


def test_is_collapsed() -> None:
    base = {"background": 2.6257, "mean": 9.0}
    assert metrics.is_collapsed(2.6257, base)
    assert metrics.is_collapsed(9.04, base)
    assert not metrics.is_collapsed(9.06, base)
    assert not metrics.is_collapsed(26.2, base)
    assert not metrics.is_collapsed(None, base)


def test_format_metric() -> None:
    assert [metrics.format_metric(v) for v in (None, math.nan, math.inf, 1.23456, 7, True)] == [
        "-",
        "-",
        "inf",
        "1.235",
        "7",
        "yes",
    ]
