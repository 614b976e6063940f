"""Defaults that fit any object (issue 9): the same scene at 9 cm, 1 m and 3 m gives every plugin
the same quality and about the same file size.

The analytic sphere is scaled with its camera distance, so every image is identical at every
scale and only the metres change. With lengths fixed in metres (the old 1 cm octree leaf and
point-cloud voxel) the 9 cm sphere got a few leaves (F-score near 0.1) and the 3 m one a
map 300^3 cells large; with lengths relative to the scene bounds the maps are the same up to
floating point. Bounds (stated): F-score within 0.1 of the 1x result, size within a factor of
3, a test view's render within 0.02 mean absolute difference, and the octree's leaf count on the 3 m sphere within a factor of 3 of the 1x one.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.metrics import fscore
from repbench.core.registry import load_registry
from repbench.core.representation import Representation
from repbench.plugins.octree import Octree

#: 0.09 m and 3 m across: pybullet_data's duck and a large teddy, as in the issue
SCALES = (0.09, 3.0)
PLUGINS = ("point_cloud", "poisson_mesh", "voxel_carving", "octree", "tiny_nerf")
F_TOL = 0.1
SIZE_FACTOR = 3.0
RGB_TOL = 0.02


@cache
def captures(diameter: float) -> CaptureSet:
    """The fixture sphere (radius 0.5 m, cameras at 3 m) scaled to `diameter` metres across."""
    s = diameter / 1.0
    return analytic_captures("sphere", size=0.5 * s, radius=3.0 * s, views=12, width=32, height=32)


@cache
def measured(plugin: str, diameter: float) -> tuple[float, int, np.ndarray]:
    """(F-score at 1 % of the ground truth's bbox diagonal, saved bytes, first test view's
    rendered rgb) of the plugin's smoke build."""
    cls = load_registry().get(plugin)
    cap = captures(diameter)
    rep: Representation = cls(cls.profile_params("smoke"))
    rep.build(cap)
    gt = cap.ground_truth
    assert gt is not None
    pts = rep.surface_points(4000)  # type: ignore[attr-defined]
    diag = float(np.linalg.norm(gt.vertices.max(0) - gt.vertices.min(0)))
    rgb = rep.render(cap.cameras[int(cap.test[0])])[0]  # type: ignore[attr-defined]
    return fscore(pts, gt.surface_points, 0.01 * diag)["fscore"], rep.size(), rgb


@pytest.mark.slow
@pytest.mark.parametrize("plugin", PLUGINS)
@pytest.mark.parametrize("diameter", SCALES)
def test_quality_and_size_do_not_depend_on_object_size(plugin: str, diameter: float) -> None:
    f1, size1, rgb1 = measured(plugin, 1.0)
    f, size, rgb = measured(plugin, diameter)
    if plugin != "tiny_nerf":  # 30 smoke steps train no surface yet: its images are compared
        assert f1 > 0.15, f"{plugin}: the 1 m reference itself is poor (F {f1:.3f})"
    # the images are the same at every scale, so the renders must be too
    assert float(np.abs(rgb - rgb1).mean()) <= RGB_TOL, (plugin, diameter)
    assert abs(f - f1) <= F_TOL, f"{plugin} at {diameter} m: F {f:.3f} vs {f1:.3f} at 1 m"
    assert size1 / SIZE_FACTOR <= size <= size1 * SIZE_FACTOR, (plugin, diameter, size, size1)


@pytest.mark.slow
def test_octree_default_leaf_count_bounded_on_a_large_object() -> None:
    leaves = []
    for diameter in (1.0, 3.0):
        rep = Octree()  # the defaults, not a profile: 1 % of the bounds' longest side
        rep.build(captures(diameter))
        leaves.append(rep.tree.getNumLeafNodes())
        assert rep.tree.getResolution() == pytest.approx(0.01 * 1.25 * diameter)
    assert leaves[1] <= SIZE_FACTOR * leaves[0], leaves


def test_absolute_lengths_still_win() -> None:
    cap = captures(1.0)
    rep = Octree(Octree.Params(resolution=0.1))
    rep.build(cap)
    assert rep.tree.getResolution() == pytest.approx(0.1)
