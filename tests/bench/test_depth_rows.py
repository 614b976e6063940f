"""The held-out depth error in a result row: the rendered depth of the test views against the
capture's, through `image_metrics` as the child calls it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.measurements import image_metrics
from repbench.core.analytic import analytic_captures
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet


class _ScaledDepth:
    """Renders the capture's own depth of a view times `factor` (NaN on the left half of the
    first test view: a map that sees nothing there)."""

    def __init__(self, captures: CaptureSet, factor: float) -> None:
        self.captures, self.factor = captures, factor

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        i = next(k for k, c in enumerate(self.captures.cameras) if c is camera)
        depth = (self.captures.depth[i] * self.factor).astype(np.float32)
        if i == int(self.captures.test[0]):
            depth[:, : camera.width // 2] = np.nan
        return self.captures.target_rgb(i), depth


def test_rows_carry_the_depth_error_of_the_held_out_views(tmp_path: Path) -> None:
    cap = analytic_captures("box", views=8, width=32, height=24, test_fraction=0.25)
    out = image_metrics(_ScaledDepth(cap, 1.1), cap, tmp_path, "x", MeasureOptions(saved_renders=0))
    assert out["depth_views"] == cap.test.size == 2
    assert out["depth_abs_rel"] == pytest.approx(0.1, rel=1e-5) and out["depth_delta_1_25"] == 1.0
    known = [np.isfinite(cap.depth[i]) for i in cap.test]
    half = known[0][:, 16:].sum() / known[0].sum()
    assert out["depth_coverage"] == pytest.approx((half + 1.0) / 2)
    # RMSE: the mean over the views of each view's, 0.1 x the depth's root mean square
    per_view = []
    for k, i in enumerate(cap.test):
        d = cap.depth[i].astype(np.float64)[known[k]] if k else cap.depth[i][:, 16:][known[0][:, 16:]]
        per_view.append(0.1 * np.sqrt(np.mean(np.asarray(d, np.float64) ** 2)))
    assert out["depth_rmse"] == pytest.approx(np.mean(per_view), rel=1e-4)


def test_without_sensor_depth_the_depth_keys_are_none(tmp_path: Path) -> None:
    cap = analytic_captures("box", views=8, width=32, height=24, test_fraction=0.25)
    cap.depth[:] = np.nan
    out = image_metrics(_ScaledDepth(cap, 1.0), cap, tmp_path, "x", MeasureOptions(saved_renders=0))
    assert out["depth_views"] == 0 and out["depth_abs_rel"] is None and out["depth_coverage"] is None
