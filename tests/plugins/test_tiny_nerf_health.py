"""tiny_nerf's run health uses the core's one collapse rule, so it agrees with the harness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repbench.core import metrics
from repbench.plugins.tiny_nerf import health


def _targets() -> np.ndarray:
    # (2, 4, 4, 3): a white background with a dark 2x2 object in each view
    t = np.ones((2, 4, 4, 3), np.float32)
    t[:, 1:3, 1:3] = 0.2
    return t


def test_health_has_no_second_psnr_baseline_or_rule() -> None:
    assert health.psnr is metrics.psnr
    assert health.constant_baselines is metrics.constant_baselines
    assert health.is_collapsed is metrics.is_collapsed


def _both(value: float, base: dict[str, float]) -> tuple[str, bool]:
    return health.classify_run(value, base, [0.1, 0.05]), metrics.is_collapsed(value, base)


def test_a_score_below_both_baselines_is_collapsed_by_both_paths() -> None:
    targets = _targets()
    base = metrics.constant_baselines(targets, np.ones(3, np.float32))
    # a black image: far worse than the background colour and the mean colour
    value = metrics.psnr(np.zeros_like(targets), targets)
    assert value < min(base.values()) - 1.0
    assert _both(value, base) == ("collapsed", True)


def test_a_score_exactly_at_the_tolerance_is_collapsed_by_both_paths() -> None:
    base = metrics.constant_baselines(_targets(), np.ones(3, np.float32))
    at = max(base.values()) + metrics.COLLAPSE_TOL_DB
    assert _both(at, base) == ("collapsed", True)


def test_a_score_just_above_the_tolerance_is_ok_by_both_paths() -> None:
    base = metrics.constant_baselines(_targets(), np.ones(3, np.float32))
    above = math.nextafter(max(base.values()) + metrics.COLLAPSE_TOL_DB, math.inf)
    assert _both(above, base) == ("ok", False)


@pytest.mark.parametrize(
    ("losses", "value"), [([0.1, math.nan], 30.0), ([0.1, math.inf], 30.0), ([0.1], math.nan)]
)
def test_a_non_finite_loss_or_psnr_is_diverged(losses: list[float], value: float) -> None:
    base = metrics.constant_baselines(_targets(), np.ones(3, np.float32))
    assert health.classify_run(value, base, losses) == "diverged"
