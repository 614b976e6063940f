"""The measurements of a built map: held-out view quality (PSNR, SSIM, LPIPS) and surface geometry.

`harness.child.measure` calls these on the map it built; the shipped pytest benchmarks
(`bench.pytest_benchmarks`) call them on a map built in the test process. The distance
metrics of a `Distance` map are in `harness.distance`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.bench.harness.job import MeasureOptions
from repbench.core import metrics


def check_occupancy(occ: NDArray[Any], n: int) -> None:
    """Raise ValueError unless `occ` (what `query` returned for n points) is (n,) in [0, 1]."""
    if occ.shape != (n,):
        raise ValueError(f"query returned shape {occ.shape}, expected ({n},)")
    if n and not (np.isfinite(occ).all() and occ.min() >= 0 and occ.max() <= 1):
        raise ValueError("query returned values outside [0, 1]")


def image_metrics(
    rep: Any,
    captures: Any,
    run_dir: Path,
    name: str,
    options: MeasureOptions,
    views: NDArray[np.int64] | None = None,
) -> dict[str, Any]:
    """PSNR (whole and object pixels), SSIM, LPIPS and depth error on the held-out views of a
    `Renderable`.

    Keys (dB for PSNR): "psnr" is the mean over test views of each view's PSNR (the headline,
    as nerfstudio and NerfBaselines report it), "psnr_std" its spread over views (sample
    standard deviation, ddof 1; None when a view is perfect, inf), "psnr_views" the per-view values,
    "psnr_pooled" the PSNR of the MSE pooled over all views. "psnr_object" and
    "psnr_object_pooled" are the same on object pixels only (views without object pixels left
    out of the mean). "collapsed" compares the pooled PSNR with the pooled constant baselines
    (like with like). SSIM and LPIPS are means over views; the depth keys are `depth_summary`'s
    (rendered depth against the capture's on the pixels both have). The first `options.saved_renders`
    renders are saved as `run_dir/renders/<name>/view_<index>.png`. `views` are the view
    indices scored (default: the test views).

    Raises:
        PluginOutputError: a render is not float32 (H, W, 3) in [0, 1] with (H, W) depth
            (`core.outputs.check_render`; the row fails at stage "render" with its message).
    """
    indices = (captures.test if views is None else views).tolist()
    preds, depths, seconds = render_views(
        rep, captures, indices, run_dir / "renders" / name, options.saved_renders
    )
    targets = [captures.target_rgb(i) for i in indices]
    masks = [captures.mask[i] for i in indices]
    p, g, m = np.stack(preds), np.stack(targets), np.stack(masks)
    out: dict[str, Any] = {
        "test_views": len(preds),
        "render_s": float(np.mean(seconds)),
        **psnr_summary(p, g, m),
        "ssim": metrics.ssim(p, g) if min(p.shape[1:3]) >= metrics.SSIM_WINDOW else None,
        **depth_summary(depths, [captures.depth[i] for i in indices]),
    }
    out.update(lpips_summary(p, g))
    baselines = metrics.constant_baselines(g, captures.background)
    # the baselines are pooled PSNRs of constant images, so the pooled PSNR is what compares
    out["collapsed"] = metrics.is_collapsed(out["psnr_pooled"], baselines)
    return out


def render_views(
    rep: Any, captures: Any, indices: list[int], renders: Path, saved: int
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float32]], list[float]]:
    """Render the views `indices`: their rgb ((H, W, 3) in [0, 1]), depth ((H, W), NaN where
    empty) and seconds per render; the first `saved` go to `renders/view_<index>.png`.

    Raises:
        PluginOutputError: a render is not float32 (H, W, 3) in [0, 1] with (H, W) depth.
    """
    from PIL import Image

    from repbench.core.atomic import atomic_path
    from repbench.core.outputs import check_render

    preds, depths, seconds = [], [], []
    for k, i in enumerate(indices):
        t = time.perf_counter()
        rgb, depth = rep.render(captures.cameras[i])
        seconds.append(time.perf_counter() - t)
        # the conformance suite's check: 0-255 colours or float64 fail the row with what came
        # instead of being cast or clipped into a wrong score
        rgb, depth = check_render(rgb, depth, captures.cameras[i])
        preds.append(rgb)
        depths.append(depth)
        if k < saved:
            path = renders / f"view_{i:03d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                Image.fromarray(np.round(rgb * 255).astype(np.uint8)).save(tmp, format="PNG")
    return preds, depths, seconds


def lpips_summary(pred: NDArray[np.floating], target: NDArray[np.floating]) -> dict[str, Any]:
    """ "lpips": the mean LPIPS of N views ((N, H, W, 3) in [0, 1]), and "lpips_note": None, or
    why LPIPS is unavailable (then "lpips" is None)."""
    status = metrics.lpips_status()
    if not status.available:
        return {"lpips": None, "lpips_note": f"unavailable: {status.reason}"}
    lp = metrics.LpipsMetric()
    return {
        "lpips": float(np.mean([lp(a, b) for a, b in zip(pred, target, strict=True)])),
        "lpips_note": None,
    }


def depth_summary(preds: list[NDArray[np.float32]], sensor: list[NDArray[np.float32]]) -> dict[str, Any]:
    """The rendered depth of the held-out views against the capture's (the sensor's) depth.

    Keys: "depth_abs_rel", "depth_rmse" (metres), "depth_delta_1_25" (`metrics.depth_errors`)
    and "depth_coverage", each the mean over the views with sensor depth of the per-view value
    (a view the map renders no depth on has coverage 0 and no errors); "depth_views" how many
    views had sensor depth. None where no view has one (a capture without depth).
    """
    per: list[dict[str, Any]] = [
        dict(metrics.depth_errors(p, t)) for p, t in zip(preds, sensor, strict=True) if np.isfinite(t).any()
    ]
    out: dict[str, Any] = {"depth_views": len(per)}
    for key in ("abs_rel", "rmse", "delta_1_25", "coverage"):
        # the errors of the views the map rendered some depth on; the coverage of every view
        values = [float(e[key]) for e in per if e["pixels"] > 0 or key == "coverage"]
        out[f"depth_{key}"] = float(np.mean(values)) if values else None
    return out


def extrapolation_metrics(
    rep: Any, captures: Any, run_dir: Path, name: str, options: MeasureOptions
) -> dict[str, Any]:
    """`image_metrics` on the capture's extrapolation views (off the camera path), beside the
    test views': the same keys with "_extrap" appended ("psnr_extrap", "psnr_std_extrap",
    "psnr_views_extrap", "ssim_extrap", "lpips_extrap", ...) and "extrap_views" for the count.
    "collapsed" stays the test views' verdict (the constant baselines are theirs)."""
    got = image_metrics(rep, captures, run_dir, name, options, views=captures.extrapolation)
    got.pop("collapsed", None)
    views = got.pop("test_views")
    return {"extrap_views": views, **{f"{k}_extrap": v for k, v in got.items()}}


def psnr_summary(
    pred: NDArray[np.floating], target: NDArray[np.floating], mask: NDArray[np.bool_]
) -> dict[str, Any]:
    """Per-view and pooled PSNR of N views, whole image and object pixels.

    Args:
        pred, target: (N, H, W, 3) float images in [0, 1].
        mask: (N, H, W) bool object pixels.

    Returns:
        "psnr" (mean of per-view PSNR, dB), "psnr_std", "psnr_views" (N values),
        "psnr_pooled", "psnr_object" (mean over views with object pixels), "psnr_object_pooled".
    """
    views = metrics.psnr_per_view(pred, target)
    whole = metrics.mean_std(views)
    # a view without the object says nothing about it: mean_std leaves its NaN out
    objects = metrics.mean_std(metrics.psnr_per_view(pred, target, mask))
    return {
        "psnr": whole["mean"] if views else math.nan,
        "psnr_std": whole["std"] if math.isfinite(whole["std"]) else None,
        "psnr_views": views,
        "psnr_pooled": metrics.psnr(pred, target),
        "psnr_object": objects["mean"],
        "psnr_object_pooled": metrics.psnr(pred, target, mask),
    }


def geometry_metrics(rep: Any, gt: Any, options: MeasureOptions) -> dict[str, Any]:
    """Chamfer-L1 (metres), F-score, precision and recall of a `HasSurface`'s points.

    The headline keys ("chamfer_l1", "fscore", "precision", "recall") compare with the
    ground-truth surface seen by at least one camera (`gt.visible_points`) when the capture
    carries it, else with the whole surface; "geometry_reference" says which ("visible" or
    "whole"). The "*_whole" keys always compare with the whole surface (`gt.surface_points`).
    The F-score threshold ("fscore_threshold", metres) is `options.fscore_fraction` of the
    whole ground truth's bounding-box diagonal in both.
    """
    pred = np.asarray(rep.surface_points(options.surface_points), np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f"surface_points returned shape {pred.shape}, expected (n, 3)")
    threshold = options.fscore_fraction * gt.diagonal
    whole = _surface_scores(pred, _subset(gt.surface_points, options), threshold)
    visible = getattr(gt, "visible_points", None)
    if visible is not None and len(visible):
        headline, reference = _surface_scores(pred, _subset(visible, options), threshold), "visible"
    else:
        headline, reference = whole, "whole"
    return {
        **headline,
        **{f"{k}_whole": v for k, v in whole.items()},
        "geometry_reference": reference,
        "fscore_threshold": threshold,
    }


def _subset(points: Any, options: MeasureOptions) -> NDArray[np.float64]:
    """At most `options.gt_points` of `points` (a fixed random subset), float64 (K, 3)."""
    ref = np.asarray(points, np.float64)
    if len(ref) > options.gt_points:
        rng = np.random.default_rng(options.seed + 1)
        ref = ref[rng.choice(len(ref), options.gt_points, replace=False)]
    return ref


def _surface_scores(
    pred: NDArray[np.float64], ref: NDArray[np.float64], threshold: float
) -> dict[str, float]:
    f = metrics.fscore(pred, ref, threshold)
    return {
        "chamfer_l1": metrics.chamfer_l1(pred, ref),
        "fscore": f["fscore"],
        "precision": f["precision"],
        "recall": f["recall"],
    }
