"""tiny_nerf's training loop reports its progress through `repbench.core.progress`."""

from __future__ import annotations

from typing import Any

from repbench.core import progress
from repbench.core.captures import CaptureSet
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap


def test_training_reports_step_loss_psnr(sphere_captures: CaptureSet) -> None:
    calls: list[tuple[int, int, dict[str, Any]]] = []
    previous = progress.set_sink(lambda done, total, info: calls.append((done, total, info)))
    try:
        params = TinyNeRFMap.profile_params("smoke").replace(iterations=12)
        TinyNeRFMap(params).build(sphere_captures)
    finally:
        progress.set_sink(previous)
    assert calls, "no progress report"
    assert calls[0][0] == 1  # the first step reports at once, then about once a second
    assert calls[-1][:2] == (12, 12)  # the last step always reports
    steps = [c[0] for c in calls]
    assert steps == sorted(set(steps))
    assert all(set(info) == {"loss", "psnr"} and info["loss"] >= 0 for _, _, info in calls)
