"""Collapse and divergence detection for NeRF runs, as plain functions the harness can reuse.

The paper lost 24 of 36 runs to a network stuck at a constant output (PSNR 2.6257 dB). A
run is `collapsed` when its test PSNR is within `COLLAPSE_DB` of a constant prediction (the
background colour or the targets' mean colour), `diverged` when a loss is NaN or infinite,
else `ok`. Neither failed kind is reported as a result.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

COLLAPSE_DB = 0.05


def psnr(pred: NDArray[np.floating], target: NDArray[np.floating]) -> float:
    """PSNR in dB with data range 1 (inf for a perfect match)."""
    mse = float(np.mean((np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2))
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def constant_baselines(targets: NDArray[np.floating], background: NDArray[np.floating]) -> dict[str, float]:
    """PSNR of the two constant predictions on `targets`.

    Args:
        targets: (N, H, W, 3) or (H, W, 3) float images in [0, 1].
        background: (3,) background colour.

    Returns:
        {"background": PSNR of predicting the background everywhere,
         "mean": PSNR of predicting the targets' mean colour everywhere}, dB.
    """
    t = np.asarray(targets, np.float64)
    bg = np.broadcast_to(np.asarray(background, np.float64).reshape(3), t.shape)
    mean = np.broadcast_to(t.reshape(-1, 3).mean(0), t.shape)
    return {"background": psnr(bg, t), "mean": psnr(mean, t)}


def classify_run(test_psnr: float, baselines: dict[str, float], losses: Iterable[float]) -> str:
    """ "diverged" if any loss is not finite, "collapsed" if `test_psnr` is within 0.05 dB of
    (or below) a constant baseline, else "ok".

    A test PSNR that is itself NaN counts as diverged.
    """
    if any(not math.isfinite(float(x)) for x in losses) or math.isnan(test_psnr):
        return "diverged"
    if any(test_psnr <= b + COLLAPSE_DB for b in baselines.values() if math.isfinite(b)):
        return "collapsed"
    return "ok"
