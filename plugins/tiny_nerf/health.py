"""Collapse and divergence detection for NeRF runs, on the core metrics.

The paper lost 24 of 36 runs to a network stuck at a constant output (PSNR 2.6257 dB). A
run is `diverged` when a loss (or its PSNR) is NaN or infinite, `collapsed` when its PSNR is
no better than a constant prediction's (`repbench.core.metrics.is_collapsed`: within
`COLLAPSE_TOL_DB` of the background colour's or the mean colour's PSNR, or below it), else
`ok`. Neither failed kind is reported as a result.

PSNR, the constant baselines and the collapse rule are the core's own functions, re-exported
here so that this module and the harness can never disagree on what "collapsed" means.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from repbench.core.metrics import COLLAPSE_TOL_DB, constant_baselines, is_collapsed, psnr

__all__ = ["COLLAPSE_TOL_DB", "classify_run", "constant_baselines", "is_collapsed", "psnr"]


def classify_run(test_psnr: float, baselines: dict[str, float], losses: Iterable[float]) -> str:
    """The run's health: "diverged", "collapsed" or "ok".

    Args:
        test_psnr: PSNR in dB of the run's renders (`psnr`); NaN counts as diverged.
        baselines: PSNR in dB of the constant predictions on the same images
            (`constant_baselines`).
        losses: the training losses; any non-finite one means the run diverged.

    Returns:
        "diverged" if a loss is not finite or `test_psnr` is NaN; else "collapsed" if
        `is_collapsed(test_psnr, baselines)`; else "ok".
    """
    if any(not math.isfinite(float(x)) for x in losses) or math.isnan(test_psnr):
        return "diverged"
    return "collapsed" if is_collapsed(test_psnr, baselines) else "ok"
