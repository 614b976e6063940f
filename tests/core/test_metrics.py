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


# ----------------------------------------------------------------------------- per-view PSNR
def test_psnr_per_view_matches_an_independent_computation() -> None:
    rng = np.random.default_rng(3)
    target = rng.uniform(0, 1, (4, 9, 7, 3))
    pred = np.clip(
        target + rng.normal(0, 1, target.shape) * np.array([0.01, 0.05, 0.2, 0.4])[:, None, None, None], 0, 1
    )
    want = [10 * math.log10(1.0 / np.mean((pred[i] - target[i]) ** 2)) for i in range(4)]
    got = metrics.psnr_per_view(pred, target)
    assert got == pytest.approx(want, rel=1e-12)
    # the mean of per-view PSNR is not the pooled PSNR: errors of 0.01 and 0.4 average apart
    assert metrics.mean_std(got)["mean"] > metrics.psnr(pred, target) + 1.0


def test_psnr_per_view_with_a_mask_and_special_views() -> None:
    target = np.zeros((3, 2, 2, 3))
    pred = target.copy()
    pred[0] = 0.5  # every pixel off by 0.5: 10 log10(4)
    pred[2, 0, 0] = 1.0  # one wrong pixel, masked out below
    mask = np.ones((3, 2, 2), bool)
    mask[1] = False  # view 1 has no pixel
    mask[2, 0, 0] = False
    got = metrics.psnr_per_view(pred, target, mask)
    assert got[0] == pytest.approx(10 * math.log10(4)) and math.isnan(got[1]) and got[2] == math.inf
    assert metrics.psnr_per_view(pred[0], target[0]) == pytest.approx([10 * math.log10(4)])
    with pytest.raises(ValueError, match="mask has shape"):
        metrics.psnr_per_view(pred, target, mask[0])


def test_mean_std_is_nerfstudio_s_std_mean() -> None:
    torch = pytest.importorskip("torch")
    values = [21.5, 24.25, 19.0, 30.125]
    std, mean = torch.std_mean(torch.tensor(values, dtype=torch.float64))  # nerfstudio's call
    got = metrics.mean_std(values)
    assert got == {"mean": pytest.approx(float(mean)), "std": pytest.approx(float(std)), "n": 4}
    # by hand: mean 23.71875, sample variance sum((v - mean)^2) / 3
    assert got["mean"] == 23.71875
    assert got["std"] == pytest.approx(math.sqrt(sum((v - 23.71875) ** 2 for v in values) / 3))


def test_mean_std_edge_cases() -> None:
    one = metrics.mean_std([20.0])
    assert one["mean"] == 20.0 and math.isnan(one["std"]) and one["n"] == 1
    skipped = metrics.mean_std([20.0, math.nan, 22.0])  # a view without masked pixels
    assert skipped["mean"] == 21.0 and skipped["n"] == 2
    assert skipped["std"] == pytest.approx(math.sqrt(2.0))
    perfect = metrics.mean_std([math.inf, 20.0])
    assert perfect["mean"] == math.inf and math.isnan(perfect["std"]) and perfect["n"] == 2
    empty = metrics.mean_std([])
    assert math.isnan(empty["mean"]) and math.isnan(empty["std"]) and empty["n"] == 0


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


def _structured_pairs() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Image pairs of several kinds and sizes (float64 in [0, 1]), none of them symmetric."""
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:40, 0:32] / 40.0
    ramp = np.stack([xx, yy, 0.5 * (xx + yy)], -1)
    checker = np.kron((np.indices((5, 4)).sum(0) % 2), np.ones((8, 8)))[..., None].repeat(3, -1)
    noisy = np.clip(ramp + rng.normal(0, 0.08, ramp.shape), 0, 1)
    return [
        ("uniform noise", _image(3, (24, 20, 3)), _image(4, (24, 20, 3))),
        ("noise added", noisy, ramp),
        ("ramp vs checker", ramp, checker.astype(np.float64)),
        ("inverted", ramp, 1.0 - ramp),
        ("shifted", np.roll(checker, 3, axis=1).astype(np.float64), checker.astype(np.float64)),
        ("constant vs texture", np.full((16, 29, 3), 0.4), _image(5, (16, 29, 3))),
        ("window-sized", _image(6, (11, 11, 3)), _image(7, (11, 11, 3))),
    ]


def _skimage_ssim(pred: np.ndarray, target: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    # scikit-image computes in the inputs' precision: give it float64, as ours computes
    return float(
        structural_similarity(
            np.asarray(pred, np.float64),
            np.asarray(target, np.float64),
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
            data_range=1.0,
            channel_axis=-1,
        )
    )


@pytest.mark.parametrize("kind", [name for name, _, _ in _structured_pairs()])
def test_ssim_matches_scikit_image(kind: str) -> None:
    pytest.importorskip("skimage")
    _, pred, target = next(p for p in _structured_pairs() if p[0] == kind)
    want = _skimage_ssim(pred, target)
    assert metrics.ssim(pred, target) == pytest.approx(want, abs=1e-10)
    assert metrics.ssim(target, pred) == pytest.approx(want, abs=1e-10)  # SSIM is symmetric


def test_ssim_of_float32_images_matches_scikit_image_in_float32() -> None:
    pytest.importorskip("skimage")
    from skimage.metrics import structural_similarity

    pred, target = _image(9, (30, 26, 3)), _image(10, (30, 26, 3))
    assert pred.dtype == np.float32
    want = structural_similarity(
        pred,
        target,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=-1,
    )
    assert metrics.ssim(pred, target) == pytest.approx(float(want), abs=1e-6)


def test_ssim_of_a_batch_is_the_mean_of_scikit_image_per_view() -> None:
    pytest.importorskip("skimage")
    rng = np.random.default_rng(11)
    target = _image(8, (5, 23, 27, 3)).astype(np.float64)
    # a different amount of noise per view, so the views' SSIM differ widely
    noise = rng.normal(0, 1, target.shape) * np.array([0.0, 0.02, 0.1, 0.3, 0.6])[:, None, None, None]
    pred = np.clip(target + noise, 0, 1)
    per_view = [_skimage_ssim(p, t) for p, t in zip(pred, target, strict=True)]
    assert np.ptp(per_view) > 0.5
    assert metrics.ssim(pred, target) == pytest.approx(float(np.mean(per_view)), abs=1e-10)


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


def test_chamfer_of_an_asymmetric_pair_has_the_exact_answer() -> None:
    grid = _grid_points()  # 64 points, 1 m apart, in [0, 3]^3
    far = np.array([[3.0, 3.0, 13.0]])  # 10 m above the grid's corner (3, 3, 3)
    pred = np.concatenate([grid, far])
    # pred -> grid: 64 zeros and one 10 m, mean 10/65; grid -> pred: all zeros
    want = 0.5 * (10.0 / 65.0 + 0.0)
    assert metrics.chamfer_l1(pred, grid) == pytest.approx(want, rel=1e-12)
    assert metrics.chamfer_l1(grid, pred) == pytest.approx(want, rel=1e-12)


def test_chamfer_is_symmetric_in_its_arguments() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-1, 1, (50, 3)), rng.uniform(0, 2, (80, 3))
    assert metrics.nearest_distances(a, b).mean() != pytest.approx(metrics.nearest_distances(b, a).mean())
    assert metrics.chamfer_l1(a, b) == pytest.approx(metrics.chamfer_l1(b, a), rel=1e-12)


def test_fscore_counts_a_point_exactly_at_the_threshold() -> None:
    grid = _grid_points()
    # every predicted point exactly 0.25 m (exact in binary) from its nearest grid point
    at = grid + np.array([0.25, 0.0, 0.0])
    assert metrics.nearest_distances(at, grid).max() == 0.25
    assert metrics.fscore(at, grid, 0.25) == {"precision": 1.0, "recall": 1.0, "fscore": 1.0}
    # half the prediction at the threshold, half just beyond it (0.5 m with threshold 0.25)
    pred = np.concatenate([at, grid + np.array([0.0, 0.0, 0.5])])
    f = metrics.fscore(pred, grid, 0.25)
    assert (f["precision"], f["recall"]) == (0.5, 1.0)
    assert metrics.fscore(at, grid, np.nextafter(0.25, 0.0))["fscore"] == 0.0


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


@pytest.mark.parametrize(
    ("pred", "gt", "iou"),
    [
        ([1, 1, 0], [1, 0, 0], 0.5),  # a false positive: the union, not the truth, is the denominator
        ([1, 1, 1, 1], [1, 0, 0, 0], 0.25),
        ([1, 0, 1, 0], [1, 1, 0, 0], 1 / 3),  # one hit, one miss, one false positive
        ([0, 1, 1], [1, 0, 0], 0.0),
    ],
)
def test_occupancy_iou_counts_false_positives(pred: list[int], gt: list[int], iou: float) -> None:
    got = metrics.occupancy_iou(np.array(pred, bool), np.array(gt, bool))
    assert got == pytest.approx(iou)
    # symmetric: swapping prediction and truth swaps false positives and misses
    assert metrics.occupancy_iou(np.array(gt, bool), np.array(pred, bool)) == pytest.approx(iou)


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
    assert not metrics.is_collapsed(math.nan, base)


def test_a_score_below_both_baselines_is_collapsed() -> None:
    # worse than either constant image by far more than the tolerance: it learnt nothing
    base = {"background": 12.65, "mean": 13.15}
    assert metrics.is_collapsed(1.0, base)
    assert metrics.is_collapsed(12.0, base)
    assert metrics.is_collapsed(-math.inf, base)


def test_collapse_tolerance_is_inclusive() -> None:
    base = {"background": 12.65, "mean": 13.15, "all background": math.inf}
    at = base["mean"] + metrics.COLLAPSE_TOL_DB
    assert metrics.is_collapsed(at, base)
    assert not metrics.is_collapsed(math.nextafter(at, math.inf), base)
    # with values exact in binary: 2.25 is exactly 0.25 above 2.0
    assert metrics.is_collapsed(2.25, {"mean": 2.0}, tol=0.25)
    assert not metrics.is_collapsed(math.nextafter(2.25, 3.0), {"mean": 2.0}, tol=0.25)


def test_format_metric() -> None:
    assert [metrics.format_metric(v) for v in (None, math.nan, math.inf, 1.23456, 7, True)] == [
        "-",
        "-",
        "inf",
        "1.235",
        "7",
        "yes",
    ]
