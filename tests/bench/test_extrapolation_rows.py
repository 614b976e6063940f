"""The harness scores a capture's extrapolation views (off the camera path) beside its test views,
and the report shows both."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import _harness_plugins
import numpy as np
import pytest

from repbench.bench.harness.child import measure
from repbench.bench.harness.job import MeasureOptions
from repbench.bench.report import run_report as report
from repbench.core import metrics
from repbench.core.captures import CaptureSet
from repbench.datasets.formats import save_captures


@pytest.fixture(scope="module")
def with_extrapolation(sphere_captures: CaptureSet) -> CaptureSet:
    """The sphere's 12 views: 7 train, the same 3 test, 2 extrapolation (taken from train)."""
    train = sphere_captures.train
    return replace(sphere_captures, train=train[:-2], extrapolation=train[-2:])


def _measure(captures: CaptureSet, tmp_path: Path) -> dict[str, Any]:
    folder = save_captures(captures, tmp_path / "cap")
    out: dict[str, Any] = {}
    opts = MeasureOptions(query_points=500, surface_points=300, gt_points=300, saved_renders=0)
    cls = _harness_plugins.BallMap
    measure(cls, cls.profile_params("smoke"), folder, tmp_path / "run", opts, out, lambda _stage: None)
    return out


def test_extrapolation_views_are_scored_beside_the_test_views(
    with_extrapolation: CaptureSet, sphere_captures: CaptureSet, tmp_path: Path
) -> None:
    out = _measure(with_extrapolation, tmp_path)
    assert out["test_views"] == 3 and out["extrap_views"] == 2
    # the same metrics, on those views: recompute them from the ball the build fitted
    rep = _harness_plugins.BallMap.load(tmp_path / "run" / out["map_file"])
    idx = with_extrapolation.extrapolation.tolist()
    pred = np.stack([np.clip(rep.render(with_extrapolation.cameras[i])[0], 0, 1) for i in idx])
    target = np.stack([with_extrapolation.target_rgb(i) for i in idx])
    assert out["psnr_views_extrap"] == pytest.approx(metrics.psnr_per_view(pred, target))
    assert out["psnr_extrap"] == pytest.approx(np.mean(out["psnr_views_extrap"]))
    assert out["ssim_extrap"] == pytest.approx(metrics.ssim(pred, target))
    assert "collapsed_extrap" not in out and "collapsed" in out
    # a capture without them has no extrapolation keys at all
    plain = _measure(sphere_captures, tmp_path / "plain")
    assert not any(k.endswith("_extrap") or k == "extrap_views" for k in plain)


def _row(name: str, **extra: Any) -> dict[str, Any]:
    return {
        "name": name,
        "status": "ok",
        "size_bytes": 1e6,
        "psnr": 25.0,
        "psnr_std": 1.0,
        "ssim": 0.9,
        **extra,
    }


def test_report_gives_interpolation_and_extrapolation_side_by_side() -> None:
    rows = [_row("a", extrap_views=2, psnr_extrap=20.5, psnr_std_extrap=0.5, ssim_extrap=0.81), _row("b")]
    tables = {title: t for title, t, _ in report.result_tables(rows)}
    header, body = tables["Interpolation and extrapolation views"]
    assert header[:5] == [
        "plugin",
        "PSNR dB (mean ± std)",
        "SSIM",
        "PSNR extrap dB (mean ± std)",
        "PSNR extrap pooled dB",
    ]
    assert body[0][:4] == ["a", "25.00 ± 1.00", "0.9000", "20.50 ± 0.50"] and body[1][3] == "-"
    text = report.format_table(rows)
    assert "PSNR extrap dB (mean ± std)" in text and "SSIM extrap" in text and "20.50 ± 0.50" in text
    # without extrapolation views the tables are as before
    plain = [_row("a"), _row("b")]
    assert "Interpolation and extrapolation views" not in {t for t, _, _ in report.result_tables(plain)}
    assert "extrap" not in report.format_table(plain)
