"""The filtered, camera-oriented point cloud that point_cloud and poisson_mesh both build from.

Every train view's depth is lifted to world points (`repbench.core.geometry.unproject_views`)
with pixel colours and the unit direction to the camera that saw each point; the union is
voxel down-sampled and cleaned of statistical outliers by Open3D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.geometry import unproject_views
from repbench.core.params import RepParams, param
from repbench.plugins._grid import scene_length

#: the seed of every deterministic sample this module draws
SEED = 0

#: the default down-sampling voxel as a fraction of the scene bounds' longest side: R2D2's
#: bounds are 1.02 m along z, so this is its former fixed 1 cm voxel (1.02 cm)
VOXEL_FRACTION = 0.01


@dataclass(frozen=True)
class CloudParams(RepParams):
    """The cloud's build parameters, shared by point_cloud and poisson_mesh (their params
    classes extend this one)."""

    voxel_size: float = param(
        0.0, "Down-sampling voxel edge in metres; 0: voxel_fraction of the bounds' longest side.", ge=0.0
    )
    voxel_fraction: float = param(
        VOXEL_FRACTION,
        "Voxel edge as a fraction of the scene bounds' longest side (when voxel_size is 0); "
        "0 keeps every point.",
        ge=0.0,
        le=1.0,
    )
    nb_neighbors: int = param(20, "Neighbours for statistical outlier removal; 0 disables it.", ge=0)
    std_ratio: float = param(2.0, "Outlier threshold in standard deviations of the mean distance.", gt=0.0)

    def voxel(self, bounds: NDArray[np.float64]) -> float:
        """The down-sampling voxel edge in metres for scene `bounds` (2, 3)."""
        return scene_length(self.voxel_size, self.voxel_fraction, bounds)

    def build_cloud(self, captures: CaptureSet) -> CloudData:
        """`build_cloud` with these settings."""
        return build_cloud(captures, self.voxel(captures.bounds), self.nb_neighbors, self.std_ratio)


@dataclass(frozen=True)
class CloudData:
    """A filtered cloud with, per point, where it was seen from.

    Attributes:
        points: (N, 3) float64 world points, metres.
        colors: (N, 3) float64 colours in [0, 1].
        view_dirs: (N, 3) float64 unit vectors from the point towards the cameras that saw it
            (the mean of the per-sample directions in its voxel, renormalised): the side a
            surface normal must face.
    """

    points: NDArray[np.float64]
    colors: NDArray[np.float64]
    view_dirs: NDArray[np.float64]


def cloud_from_views(captures: CaptureSet) -> CloudData:
    """Every train view's finite depth as world points, colours and directions to its camera.

    Args:
        captures: the capture set; only `captures.train_set()` is read.

    Returns:
        The raw (unfiltered) cloud, in view order then row-major pixel order.

    Raises:
        InputError: no train view has a finite, positive depth pixel.
    """
    train = captures.train_set()
    raw = unproject_views(train)
    if len(raw.points) == 0:
        raise InputError(
            f"the capture has no valid depth pixels in its {train.num_views} train views "
            "(all depth is NaN or <= 0): nothing to build a point cloud from"
        )
    d = raw.origins - raw.points
    return CloudData(
        raw.points, raw.colors.astype(np.float64) / 255.0, d / np.linalg.norm(d, axis=1, keepdims=True)
    )


def filter_cloud(cloud: CloudData, voxel_size: float, nb_neighbors: int, std_ratio: float) -> CloudData:
    """Voxel down-sample, then drop statistical outliers (Open3D).

    Open3D's `voxel_down_sample` averages positions, colours and normals per voxel; the view
    directions ride along in the normals slot, so each voxel keeps the mean direction to the
    cameras that saw its samples. The output is sorted lexicographically by position, so the
    result does not depend on the hash order of Open3D's voxel map.

    Args:
        cloud: the raw cloud.
        voxel_size: voxel edge in metres; 0 keeps every point.
        nb_neighbors: neighbours for the outlier statistic; 0 disables outlier removal.
        std_ratio: points whose mean neighbour distance exceeds mean + std_ratio * std go.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.points)
    pcd.colors = o3d.utility.Vector3dVector(cloud.colors)
    pcd.normals = o3d.utility.Vector3dVector(cloud.view_dirs)
    if voxel_size > 0:
        pcd = pcd.voxel_down_sample(voxel_size)
    if nb_neighbors > 0 and len(pcd.points) > nb_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    pts = np.asarray(pcd.points)
    order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))
    dirs = np.asarray(pcd.normals)[order]
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = dirs / np.maximum(norm, 1e-12)
    return CloudData(pts[order], np.clip(np.asarray(pcd.colors)[order], 0, 1), dirs)


def build_cloud(captures: CaptureSet, voxel_size: float, nb_neighbors: int, std_ratio: float) -> CloudData:
    """`cloud_from_views` then `filter_cloud`: the cloud of point_cloud and poisson_mesh."""
    return filter_cloud(cloud_from_views(captures), voxel_size, nb_neighbors, std_ratio)


def median_spacing(points: NDArray[np.float32]) -> float:
    """Median distance from a point to its nearest other point, metres (exact, deterministic).

    Every point is queried (k=2 on a KD-tree of all points; the first hit is the point
    itself), so the value is a pure function of the stored float32 points.
    """
    from scipy.spatial import cKDTree

    if len(points) < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))
