"""Quality metrics: images (PSNR, SSIM, LPIPS), depth (abs rel, RMSE, delta < 1.25), geometry
(Chamfer-L1, F-score, IoU), baselines.

Pure functions on NumPy arrays. Images are float in [0, 1] with data range 1; points are
world coordinates in metres. A perfect image has an infinite PSNR: it is returned as
`math.inf`, written as JSON null and shown as "inf" in tables (`format_metric`).

Over several views, `psnr` pools the error of all of them (one MSE), while `psnr_per_view`
and `mean_std` give the mean of per-view PSNR with its spread, the figure nerfstudio,
NerfBaselines and papers report. `is_collapsed` is the one rule for "no better than a
constant image".
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
from numpy.typing import NDArray

# SSIM constants of Wang et al. (2004), tf.image.ssim and scikit-image's structural_similarity
# with gaussian_weights=True (its sigma 1.5 and truncate 3.5 give the same 11-tap window)
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1 = 0.01
SSIM_K2 = 0.03

# a model whose PSNR is this close to a constant prediction (or below it) has learnt nothing
COLLAPSE_TOL_DB = 0.05


# ----------------------------------------------------------------------------- images
def mse(
    pred: NDArray[np.floating], target: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> float:
    """Mean squared error over pixels and channels.

    Args:
        pred, target: (..., H, W, C) float images in [0, 1], the same shape.
        mask: optional (..., H, W) bool; only these pixels count.

    Returns:
        The mean of the squared difference; NaN when the mask selects no pixel.
    """
    p, t = _same_shape(pred, target)
    sq = (p - t) ** 2
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != sq.shape[:-1]:
            raise ValueError(f"mask has shape {m.shape}, images are {sq.shape}")
        if not m.any():
            return math.nan
        return float(sq[m].mean())
    return float(sq.mean())


def psnr_from_mse(value: float) -> float:
    """PSNR in dB for data range 1: `-10 log10(mse)`; inf for a zero error, NaN for NaN."""
    if math.isnan(value):
        return math.nan
    if value <= 0.0:
        return math.inf
    return -10.0 * math.log10(value)


def psnr(
    pred: NDArray[np.floating], target: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> float:
    """Peak signal-to-noise ratio in dB, data range 1, over all given images at once.

    Args:
        pred, target: (..., H, W, C) float images in [0, 1].
        mask: optional (..., H, W) bool of the pixels that count (object pixels only).

    Returns:
        `-10 log10(MSE)`: `math.inf` for identical images, NaN when the mask is empty.
    """
    return psnr_from_mse(mse(pred, target, mask))


def psnr_per_view(
    pred: NDArray[np.floating], target: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> list[float]:
    """PSNR in dB of each view on its own, data range 1 (what `mean_std` summarises).

    Args:
        pred, target: (N, H, W, C) float images in [0, 1], the same shape; or one (H, W, C)
            image, taken as N = 1.
        mask: optional (N, H, W) bool (or (H, W) for one image) of the pixels that count.

    Returns:
        N values in view order: `math.inf` for a view reproduced exactly, NaN for a view whose
        mask selects no pixel.
    """
    p, t = _same_shape(pred, target)
    m = None if mask is None else np.asarray(mask, bool)
    if p.ndim == 3:
        p, t = p[None], t[None]
        m = None if m is None else m[None]
    if p.ndim != 4:
        raise ValueError(f"images must be (H, W, C) or (N, H, W, C), got {p.shape}")
    if m is not None and m.shape != p.shape[:-1]:
        raise ValueError(f"mask has shape {m.shape}, images are {p.shape}")
    return [psnr(p[i], t[i], None if m is None else m[i]) for i in range(len(p))]


class MeanStd(TypedDict):
    """A per-view metric summarised over views: `mean`, sample `std` (ddof 1), `n` views."""

    mean: float
    std: float
    n: int


def mean_std(values: Iterable[float]) -> MeanStd:
    """Mean and spread of per-view values, the convention of nerfstudio and NerfBaselines.

    nerfstudio's `get_average_eval_image_metrics` reports `torch.std_mean` over the per-view
    values: the mean of per-view PSNR (not the PSNR of the pooled error, which `psnr` gives)
    and the sample standard deviation (Bessel's correction, ddof 1). NaN values (a view whose
    mask selects no pixel has no PSNR) are left out and `n` counts the rest.

    Returns:
        {"mean", "std", "n"}: NaN mean when no value is left, NaN std for fewer than two;
        an infinite value (a perfect view) makes the mean inf and the std NaN, as in torch.
    """
    v = np.array([float(x) for x in values if not math.isnan(float(x))], np.float64)
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    # the std of an infinite value is undefined (inf - inf); torch.std_mean also gives NaN
    std = float(np.std(v, ddof=1)) if v.size > 1 and np.isfinite(v).all() else math.nan
    return {"mean": float(v.mean()), "std": std, "n": int(v.size)}


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> NDArray[np.float64]:
    """(size,) float64 normalised 1-D Gaussian, centred (the separable SSIM window)."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2.0
    g = np.exp(-(x**2) / (2.0 * sigma**2))
    return g / g.sum()


def _filter_valid(x: NDArray[np.float64], g: NDArray[np.float64]) -> NDArray[np.float64]:
    """Separable 'valid' correlation of (..., H, W) with the 1-D window `g` on both axes.

    Returns:
        (..., H - k + 1, W - k + 1), k = len(g).
    """
    k = g.size
    h, w = x.shape[-2], x.shape[-1]
    # explicit accumulation (not sum()): sum's start value 0 would type the result as int
    rows = np.zeros((*x.shape[:-2], h - k + 1, w), dtype=np.float64)
    for i in range(k):
        rows += g[i] * x[..., i : h - k + 1 + i, :]
    out = np.zeros((*x.shape[:-2], h - k + 1, w - k + 1), dtype=np.float64)
    for i in range(k):
        out += g[i] * rows[..., :, i : w - k + 1 + i]
    return out


def ssim(pred: NDArray[np.floating], target: NDArray[np.floating]) -> float:
    """Structural similarity (Wang et al. 2004), as tf.image.ssim and scikit-image compute it.

    Gaussian window 11, sigma 1.5, k1 0.01, k2 0.03, data range 1, population (not sample)
    covariances, 'valid' filtering: only windows wholly inside the image count. The SSIM map is
    averaged over pixels and channels of each image, then over images. It equals
    `skimage.metrics.structural_similarity(p, t, gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=1.0, channel_axis=-1)` per image (tested to 1e-10).

    It does not equal torchmetrics' `structural_similarity_index_measure`: torchmetrics 1.9
    reflect-pads the images by 5 pixels and averages the whole map, the padded border
    included, so its values differ (0.94424 against 0.94115 here and in scikit-image on one
    24x20 pair; the gap shrinks as images grow).

    Args:
        pred, target: (H, W, C) or (N, H, W, C) float images in [0, 1], H and W >= 11.

    Returns:
        Mean SSIM in [-1, 1]; 1 for identical images.
    """
    p, t = _same_shape(pred, target)
    if p.ndim == 3:
        p, t = p[None], t[None]
    if p.ndim != 4:
        raise ValueError(f"images must be (H, W, C) or (N, H, W, C), got {p.shape}")
    if min(p.shape[1], p.shape[2]) < SSIM_WINDOW:
        raise ValueError(f"SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW}, got {p.shape[1:3]}")
    # channels first, so the filter runs over the last two axes
    x = np.moveaxis(p, -1, 1)
    y = np.moveaxis(t, -1, 1)
    g = gaussian_window()
    c1 = (SSIM_K1 * 1.0) ** 2
    c2 = (SSIM_K2 * 1.0) ** 2
    mu_x, mu_y = _filter_valid(x, g), _filter_valid(y, g)
    sxx = _filter_valid(x * x, g) - mu_x**2
    syy = _filter_valid(y * y, g) - mu_y**2
    sxy = _filter_valid(x * y, g) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sxy + c2)
    den = (mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2)
    per_image = (num / den).reshape(num.shape[0], -1).mean(axis=1)
    return float(per_image.mean())


def _same_shape(
    a: NDArray[np.floating], b: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x = np.asarray(a, np.float64)
    y = np.asarray(b, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"images differ in shape: {x.shape} vs {y.shape}")
    return x, y


# ----------------------------------------------------------------------------- LPIPS
ALEXNET_WEIGHTS = "alexnet-owt-7be5be79.pth"  # what torchvision's alexnet(pretrained=True) loads


@dataclass(frozen=True)
class LpipsStatus:
    """Whether LPIPS (AlexNet) can run without a download, and why not."""

    available: bool
    reason: str


def lpips_status() -> LpipsStatus:
    """Check, without downloading or importing torch models, that LPIPS can run offline.

    It needs the `lpips` package, its linear-layer weights (shipped inside the package) and
    torchvision's AlexNet backbone weights already in the torch hub cache.
    """
    spec = importlib.util.find_spec("lpips")
    if spec is None or spec.origin is None:
        return LpipsStatus(False, "lpips package not installed")
    linear = Path(spec.origin).parent / "weights" / "v0.1" / "alex.pth"
    if not linear.is_file():
        return LpipsStatus(False, f"lpips linear weights missing: {linear}")
    import torch.hub

    backbone = Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_WEIGHTS
    if not backbone.is_file():
        return LpipsStatus(False, f"AlexNet weights not cached (no download): {backbone}")
    return LpipsStatus(True, "")


class LpipsMetric:
    """LPIPS distance with the AlexNet backbone; build only when `lpips_status()` is available."""

    def __init__(self) -> None:
        status = lpips_status()
        if not status.available:
            raise RuntimeError(f"LPIPS unavailable: {status.reason}")
        import lpips

        self._net = lpips.LPIPS(net="alex", verbose=False).eval()

    def __call__(self, pred: NDArray[np.floating], target: NDArray[np.floating]) -> float:
        """LPIPS of two (H, W, 3) float images in [0, 1] (lower is closer; 0 for identical)."""
        import torch

        def tensor(img: NDArray[np.floating]) -> torch.Tensor:
            # lpips expects (N, 3, H, W) in [-1, 1]
            return torch.from_numpy(np.asarray(img, np.float32)).permute(2, 0, 1)[None] * 2 - 1

        with torch.no_grad():
            return float(self._net(tensor(pred), tensor(target)).mean())


# ----------------------------------------------------------------------------- geometry
def nearest_distances(src: NDArray[np.floating], dst: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N,) float64 distance in metres from each point of `src` (N, 3) to its nearest in `dst` (M, 3)."""
    from scipy.spatial import cKDTree

    a = _points(src, "src")
    b = _points(dst, "dst")
    if len(b) == 0:
        return np.full(len(a), np.inf)
    dist, _ = cKDTree(b).query(a, k=1, workers=-1)
    return np.asarray(dist, np.float64)


def chamfer_l1(pred: NDArray[np.floating], gt: NDArray[np.floating]) -> float:
    """Chamfer-L1 distance in metres: the mean of the two directions' mean nearest distances.

    Args:
        pred: (N, 3) points of the representation's surface.
        gt: (M, 3) ground-truth surface points.

    Returns:
        `(mean_p min_g |p - g| + mean_g min_p |g - p|) / 2`; inf when a set is empty.
    """
    a, b = _points(pred, "pred"), _points(gt, "gt")
    if len(a) == 0 or len(b) == 0:
        return math.inf
    return 0.5 * (float(nearest_distances(a, b).mean()) + float(nearest_distances(b, a).mean()))


def fscore(pred: NDArray[np.floating], gt: NDArray[np.floating], threshold: float) -> dict[str, float]:
    """F-score at distance `threshold` metres (Tanks and Temples / Knapitsch et al.).

    Precision: fraction of predicted points within `threshold` of the ground truth; recall:
    fraction of ground-truth points within `threshold` of the prediction.

    Returns:
        {"precision", "recall", "fscore"} in [0, 1] (fscore 0 when both are 0).
    """
    a, b = _points(pred, "pred"), _points(gt, "gt")
    precision = float((nearest_distances(a, b) <= threshold).mean()) if len(a) else 0.0
    recall = float((nearest_distances(b, a) <= threshold).mean()) if len(b) else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": f}


def occupancy_iou(pred: NDArray[np.bool_], gt: NDArray[np.bool_]) -> float:
    """Intersection over union of two boolean occupancy arrays of the same shape.

    Returns:
        |pred & gt| / |pred | gt|; 1.0 when both are empty (they agree everywhere).
    """
    p = np.asarray(pred, bool)
    g = np.asarray(gt, bool)
    if p.shape != g.shape:
        raise ValueError(f"occupancy grids differ in shape: {p.shape} vs {g.shape}")
    union = int(np.count_nonzero(p | g))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(p & g)) / union


def _points(x: NDArray[np.floating], what: str) -> NDArray[np.float64]:
    arr = np.asarray(x, np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{what} must have shape (N, 3), got {arr.shape}")
    return arr


# ----------------------------------------------------------------------------- depth
#: a pixel is "within 1.25" when max(pred / target, target / pred) < this (delta < 1.25)
DEPTH_DELTA = 1.25


class DepthErrors(TypedDict):
    """Rendered depth against a sensor's depth on the pixels both have (Eigen et al. 2014, as
    the depth-estimation and SLAM papers report them).

    abs_rel: mean |pred - target| / target. rmse: sqrt(mean (pred - target)^2), metres.
    delta_1_25: share of pixels with max(pred / target, target / pred) < 1.25.
    pixels: how many pixels were scored. coverage: that count over the pixels with a sensor
    depth (a map that renders nothing somewhere is not scored there, and says so here).
    """

    abs_rel: float
    rmse: float
    delta_1_25: float
    pixels: int
    coverage: float


def depth_errors(pred: NDArray[np.floating], target: NDArray[np.floating]) -> DepthErrors:
    """Depth error of `pred` against `target`, valid pixels only.

    Args:
        pred: depth in metres along the optical axis (any shape, e.g. (H, W) or (V, H, W)),
            NaN (or <= 0) where the map renders nothing.
        target: the sensor's depth, the same shape, NaN (or <= 0) where it measured nothing.

    Returns:
        `DepthErrors` over the pixels where both are finite and positive, pooled (for the mean
        over views of per-view values, call this per view). With no such pixel the three
        errors are NaN and `pixels` is 0.
    """
    p = np.asarray(pred, np.float64)
    t = np.asarray(target, np.float64)
    if p.shape != t.shape:
        raise ValueError(f"depth maps differ in shape: {p.shape} vs {t.shape}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(t) & (t > 0)
        both = valid & np.isfinite(p) & (p > 0)
    n = int(both.sum())
    coverage = n / int(valid.sum()) if valid.any() else 0.0
    if n == 0:
        return DepthErrors(abs_rel=math.nan, rmse=math.nan, delta_1_25=math.nan, pixels=0, coverage=coverage)
    pv, tv = p[both], t[both]
    ratio = np.maximum(pv / tv, tv / pv)
    return DepthErrors(
        abs_rel=float(np.mean(np.abs(pv - tv) / tv)),
        rmse=float(np.sqrt(np.mean((pv - tv) ** 2))),
        delta_1_25=float(np.mean(ratio < DEPTH_DELTA)),
        pixels=n,
        coverage=coverage,
    )


# ----------------------------------------------------------------------------- baselines
def constant_baselines(targets: NDArray[np.floating], background: NDArray[np.floating]) -> dict[str, float]:
    """PSNR of constant predictions on the test images: a model must beat both to count.

    Args:
        targets: (N, H, W, 3) float32 test images in [0, 1].
        background: (3,) background colour (an image of only background).

    Returns:
        {"background": PSNR of predicting `background` everywhere, "mean": PSNR of predicting
        the targets' mean colour everywhere}, dB.
    """
    t = np.asarray(targets, np.float64)
    if t.ndim != 4 or t.shape[-1] != 3:
        raise ValueError(f"targets must be (N, H, W, 3), got {t.shape}")
    bg = np.asarray(background, np.float64).reshape(3)
    mean = t.reshape(-1, 3).mean(axis=0)
    return {
        "background": psnr_from_mse(float(((t - bg) ** 2).mean())),
        "mean": psnr_from_mse(float(((t - mean) ** 2).mean())),
    }


def is_collapsed(value: float | None, baselines: dict[str, float], tol: float = COLLAPSE_TOL_DB) -> bool:
    """Whether a PSNR is no better than a constant prediction's: `value <= baseline + tol`.

    A model scoring within `tol` dB of predicting one colour everywhere, or below it, has
    collapsed, like 24 of the paper's 36 Tiny-NeRF runs (2.6257 dB). The comparison is
    one-sided on purpose: a model worse than a constant image by more than `tol` has learnt
    nothing either. This is the one collapse rule; the harness, the sweeps and tiny_nerf's
    health check all call it.

    Args:
        value: PSNR in dB; None or NaN (nothing measured) is not collapsed.
        baselines: PSNR in dB of each constant prediction (`constant_baselines`); values that
            are None or not finite (an all-background test set gives inf) are skipped.
        tol: dB above a baseline that still counts as collapsed.
    """
    if value is None or math.isnan(value):
        return False
    finite = [b for b in baselines.values() if b is not None and math.isfinite(b)]
    return any(value <= b + tol for b in finite)


# ----------------------------------------------------------------------------- display
def format_metric(value: Any, digits: int = 3) -> str:
    """A metric as table text: "inf" for infinity, "-" for missing or NaN, else `digits` decimals."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.{digits}f}"
    return str(value)
