"""Held-out depth errors (abs rel, RMSE, delta < 1.25) against known answers and a plain
per-pixel loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repbench.core.metrics import depth_errors


def _loop(pred: np.ndarray, target: np.ndarray) -> tuple[float, float, float, int, float]:
    """The same figures, one pixel at a time in plain Python (the definitions, read literally)."""
    rel, sq, within, n, valid = 0.0, 0.0, 0, 0, 0
    for p, t in zip(pred.ravel().tolist(), target.ravel().tolist(), strict=True):
        if not (math.isfinite(t) and t > 0):
            continue
        valid += 1
        if not (math.isfinite(p) and p > 0):
            continue
        n += 1
        rel += abs(p - t) / t
        sq += (p - t) ** 2
        within += max(p / t, t / p) < 1.25
    return rel / n, math.sqrt(sq / n), within / n, n, n / valid


def test_depth_errors_match_a_per_pixel_loop() -> None:
    rng = np.random.default_rng(0)
    target = rng.uniform(0.5, 4.0, (3, 24, 32))
    pred = target * rng.uniform(0.6, 1.5, target.shape)
    target[0, :3] = np.nan  # no sensor depth: not scored, not in the coverage
    target[1, 5, 5] = 0.0
    pred[2, :, :4] = np.nan  # the map renders nothing: not scored, counted against coverage
    pred[2, 0, 10] = -1.0
    got = depth_errors(pred.astype(np.float32), target.astype(np.float32))
    want = _loop(pred.astype(np.float32).astype(np.float64), target.astype(np.float32).astype(np.float64))
    assert got["abs_rel"] == pytest.approx(want[0], rel=1e-12)
    assert got["rmse"] == pytest.approx(want[1], rel=1e-12)
    assert got["delta_1_25"] == pytest.approx(want[2], rel=1e-12)
    assert (got["pixels"], got["coverage"]) == (want[3], pytest.approx(want[4]))


def test_depth_errors_known_values() -> None:
    target = np.array([[1.0, 2.0], [4.0, np.nan]])
    got = depth_errors(1.1 * target, target)
    assert got["abs_rel"] == pytest.approx(0.1) and got["delta_1_25"] == 1.0
    assert got["rmse"] == pytest.approx(0.1 * math.sqrt((1 + 4 + 16) / 3))
    assert depth_errors(1.3 * target, target)["delta_1_25"] == 0.0
    assert depth_errors(target / 1.3, target)["delta_1_25"] == 0.0  # both directions count
    none = depth_errors(np.full((2, 2), np.nan), target)
    assert none["pixels"] == 0 and none["coverage"] == 0.0 and math.isnan(none["rmse"])
    with pytest.raises(ValueError, match="differ in shape"):
        depth_errors(target, target[:1])
