"""How far a capture's depth lies from its ground-truth mesh, in pixel footprints."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet
from repbench.core.geometry import unproject_views


def footprint_distances(cs: CaptureSet) -> dict[int, NDArray[np.float64]]:
    """Per view with depth: the distance of each unprojected depth pixel to the ground-truth
    mesh (Open3D), in pixel footprints (the width one pixel covers at that view's mean depth:
    the tolerance of a rasteriser). Views that see nothing are left out."""
    import open3d as o3d

    gt = cs.ground_truth
    assert gt is not None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(gt.vertices.astype(np.float32)), o3d.core.Tensor(gt.faces.astype(np.uint32))
    )
    pts = unproject_views(cs)
    dist = scene.compute_distance(o3d.core.Tensor(pts.points.astype(np.float32))).numpy()
    out = {}
    for i, sl in enumerate(pts.view_slices(cs.num_views)):
        if sl.stop > sl.start:
            footprint = float(np.nanmean(cs.depth[i])) / cs.cameras[i].fx
            out[i] = dist[sl].astype(np.float64) / footprint
    return out
