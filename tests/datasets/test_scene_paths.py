"""Scenes and camera paths together: a room captured from its default path (a mobile base
inside it) and a tabletop along every path land their depth on the scene's ground truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _depth_on_gt import footprint_distances

from repbench.core.captures import CaptureSet
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

TINY = CaptureOptions(views=8, width=32, height=32, test_fraction=0.25, gt_samples=5000, gt_grid=16)


def _median_footprints(cs: CaptureSet) -> list[float]:
    """Per view with depth: the median distance of its unprojected depth to the ground-truth
    mesh, in pixel footprints (the width one pixel covers at that view's mean depth)."""
    return [float(np.median(d)) for d in footprint_distances(cs).values()]


def test_a_room_is_captured_from_inside_by_default() -> None:
    cs = generate_captures(replace(TINY, scene="room"))
    assert cs.metadata["path"]["kind"] == "mobile", "the room's default_path"
    eyes = np.stack([c.c2w[:3, 3] for c in cs.cameras])
    lo, hi = cs.bounds
    assert ((eyes > lo) & (eyes < hi)).all(), "every camera stands inside the room"
    assert cs.mask.mean() > 0.95, "from inside, the room's bodies fill the views"
    assert max(_median_footprints(cs)) < 0.1
    assert cs.near < np.nanmin(cs.depth) and np.nanmax(cs.depth) < cs.far


@pytest.mark.parametrize("path", ["orbit", "mobile", "wrist"])
def test_a_tabletop_along_each_path_lands_on_its_ground_truth(path: str) -> None:
    cs = generate_captures(replace(TINY, scene="tabletop", path=path))
    assert cs.metadata["scene"]["kind"] == "tabletop" and cs.metadata["path"]["kind"] == path
    assert max(_median_footprints(cs)) < 0.1
