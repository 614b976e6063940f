"""Collapse and divergence detection for NeRF runs, on the core metrics.

The paper lost 24 of 36 runs to a network stuck at a constant output (PSNR 2.6257 dB). A
run is `diverged` when a loss (or its PSNR) is NaN or infinite, `collapsed` when its PSNR is
no better than a constant prediction's (`repbench.core.metrics.is_collapsed`: within
`COLLAPSE_TOL_DB` of the background colour's or the mean colour's PSNR, or below it), else
`ok`. Neither failed kind is reported as a result.

PSNR, the constant baselines and the collapse rule are the core's own functions, re-exported
here so that this module and the harness can never disagree on what "collapsed" means;
`classify_run` is the neural plugins' shared verdict (`repbench.plugins._neural`).
"""

from __future__ import annotations

from repbench.core.metrics import COLLAPSE_TOL_DB, constant_baselines, is_collapsed, psnr
from repbench.plugins._neural import classify_run

__all__ = ["COLLAPSE_TOL_DB", "classify_run", "constant_baselines", "is_collapsed", "psnr"]
