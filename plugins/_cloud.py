"""The filtered, camera-oriented point cloud that point_cloud and poisson_mesh both build from.

Every train view's depth is lifted to world points (`Camera.unproject`) with pixel colours and
the unit direction to the camera that saw each point. The cloud grows one view at a time
(`CloudAccumulator`): each view's samples are summed per voxel of a grid anchored at the world
origin (voxel (i, j, k) covers [i, i+1) x [j, j+1) x [k, k+1) voxel edges) and merged into the
running per-voxel sums, so the map holds one entry per occupied voxel whatever the number of
views (memory bounded by the surface, not the input). The down-sampled cloud is the per-voxel
mean (centroid, colour, direction to the cameras), then cleaned of statistical outliers by
Open3D; that filtered cloud is derived lazily and kept until the next view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera, rotate_rows
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.incremental import Frame
from repbench.core.params import RepParams, param
from repbench.plugins._grid import KeySums, scene_length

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

    def accumulator(self, bounds: NDArray[np.float64]) -> CloudAccumulator:
        """An empty `CloudAccumulator` with these settings for scene `bounds` (2, 3)."""
        return CloudAccumulator(self.voxel(bounds), self.nb_neighbors, self.std_ratio, bounds)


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


def unproject_depth(
    camera: Camera, depth: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """`Camera.unproject` computed for the valid pixels only (the same float64 points).

    `Camera.unproject` makes the world ray of every pixel first; a frame of a sparse view (an
    object in a corner) pays for all of them. Here only the finite, positive depth pixels are
    lifted, with the same arithmetic (camera-frame direction at depth 1, rotated, times the
    depth, plus the centre), so the points are those of `Camera.unproject`.

    Returns:
        points: (K, 3) float64 world points. valid: (H, W) bool, which pixels gave them.
    """
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth has shape {depth.shape}, camera is {(camera.height, camera.width)}")
    valid = np.isfinite(depth) & (depth > 0)
    vv, uu = np.nonzero(valid)
    dirs = np.empty((len(uu), 3))
    dirs[:, 0] = (uu + 0.5 - camera.cx) / camera.fx
    dirs[:, 1] = -(vv + 0.5 - camera.cy) / camera.fy
    dirs[:, 2] = -1.0
    d = rotate_rows(dirs, camera.c2w[:3, :3].T)
    t = depth[valid].astype(np.float64)
    return camera.origin + d * t[:, None], valid


def view_samples(
    camera: Camera, depth: NDArray[np.floating], rgb: NDArray[np.uint8]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One view's finite, positive depth pixels as world points, colours in [0, 1] and unit
    directions towards the camera (row-major pixel order).

    Args:
        camera: the view. depth: (H, W) metres along the optical axis. rgb: (H, W, 3) uint8.

    Returns:
        points (P, 3) m, colors (P, 3), view_dirs (P, 3), all float64.
    """
    pts, valid = unproject_depth(camera, depth)
    d = camera.origin - pts
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    return pts, rgb[valid].astype(np.float64) / 255.0, d / np.maximum(norm, 1e-300)


class CloudAccumulator:
    """A cloud grown one view at a time, voxel down-sampled as it grows.

    Per occupied voxel (`floor(point / voxel_size)`) it keeps the sample count and the sums of
    position, colour and view direction (`_grid.KeySums`, O(the view's samples) per view).
    With `voxel_size` 0 every sample is its own row (no down-sampling). `cloud()` is the
    per-voxel mean, outlier-filtered and sorted by position, computed when asked and kept
    until the next `add`.
    """

    def __init__(
        self,
        voxel_size: float,
        nb_neighbors: int,
        std_ratio: float,
        bounds: NDArray[np.float64] | None = None,
    ) -> None:
        self.voxel_size, self.nb_neighbors, self.std_ratio = voxel_size, nb_neighbors, std_ratio
        box = None
        if bounds is not None and voxel_size > 0:
            lo = np.floor(np.asarray(bounds[0], np.float64) / voxel_size).astype(np.int64)
            box = (lo, np.floor(np.asarray(bounds[1], np.float64) / voxel_size).astype(np.int64) + 1 - lo)
        self._sums = KeySums(9, box)  # position, colour, direction; rows found by table in bounds
        self._cloud: CloudData | None = None

    @property
    def voxels(self) -> int:
        """Rows held: occupied voxels (every sample with `voxel_size` 0)."""
        return self._sums.n

    def keys(self, points: NDArray[np.float64], where: str) -> NDArray[np.int64] | None:
        """The voxel of each point (P, 3) int64 (None with `voxel_size` 0).

        Raises:
            InputError: a point too far out for the packed keys (names `where`).
        """
        if self.voxel_size <= 0:
            return None
        keys = np.floor(points / self.voxel_size).astype(np.int64)
        problem = KeySums.key_problem(keys)
        if problem is not None:
            raise InputError(f"{where}: {problem} (use a larger voxel_size)")
        return keys

    def add(
        self,
        keys: NDArray[np.int64] | None,
        points: NDArray[np.float64],
        colors: NDArray[np.float64],
        dirs: NDArray[np.float64],
    ) -> None:
        """Merge one view's samples (P, 3) each: voxels from `keys`, world points m, colours
        [0, 1], unit view directions."""
        self._sums.add(keys, np.concatenate([points, colors, dirs], axis=1))
        self._cloud = None

    def add_frame(self, frame: Frame) -> None:
        """Merge one frame's depth samples (`view_samples`); a point beyond the packed keys
        raises `InputError` naming the frame before anything is merged."""
        pts, cols, dirs = view_samples(frame.camera, frame.depth, frame.rgb)
        keys = self.keys(pts, f"frame {frame.index}: depth")
        self.add(keys, pts, cols, dirs)

    def means(self) -> CloudData:
        """The per-voxel means, in the order voxels were first seen (unfiltered)."""
        m = self._sums.sums() / np.maximum(self._sums.count()[:, None], 1.0)
        dirs = m[:, 6:9]
        dirs = dirs / np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
        return CloudData(m[:, :3], np.clip(m[:, 3:6], 0.0, 1.0), dirs)

    def cloud(self) -> CloudData:
        """The per-voxel means with statistical outliers removed, sorted by position (cached)."""
        if self._cloud is None:
            self._cloud = filter_cloud(self.means(), self.nb_neighbors, self.std_ratio)
        return self._cloud


def filter_cloud(cloud: CloudData, nb_neighbors: int, std_ratio: float) -> CloudData:
    """Drop statistical outliers (Open3D), then sort by position.

    The output is sorted lexicographically by position, so it depends neither on the order
    the views arrived in nor on Open3D's threads.

    Args:
        cloud: the down-sampled cloud.
        nb_neighbors: neighbours for the outlier statistic; 0 disables outlier removal.
        std_ratio: points whose mean neighbour distance exceeds mean + std_ratio * std go.
    """
    pts, cols, dirs = cloud.points, cloud.colors, cloud.view_dirs
    if nb_neighbors > 0 and len(pts) > nb_neighbors:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud()
        pcd.points = o3d.utility.Vector3dVector(pts)
        _, kept = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
        idx = np.asarray(kept, np.int64)
        pts, cols, dirs = pts[idx], cols[idx], dirs[idx]
    order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))
    return CloudData(pts[order], cols[order], dirs[order])


def cloud_from_views(captures: CaptureSet) -> CloudData:
    """Every train view's finite depth as world points, colours and directions to its camera.

    Returns:
        The raw (unfiltered, not down-sampled) cloud, in view order then row-major pixel order.

    Raises:
        InputError: no train view has a finite, positive depth pixel.
    """
    train = captures.train_set()
    if not has_depth(train):
        raise InputError(
            f"the capture has no valid depth pixels in its {train.num_views} train views "
            "(all depth is NaN or <= 0): nothing to build a point cloud from"
        )
    parts = [view_samples(cam, train.depth[i], train.rgb[i]) for i, cam in enumerate(train.cameras)]
    return CloudData(*(np.concatenate([p[a] for p in parts]) for a in range(3)))


def has_depth(captures: CaptureSet) -> bool:
    """Whether some train view has a finite, positive depth pixel.

    Checked view by view on the capture's own arrays: `train_set()` would copy every train
    view (the whole input again, 8 bytes a pixel) and the test on all of them at once would
    hold three (N, H, W) temporaries; a build must not need that much more than its input.
    """
    d = captures.depth
    return any(bool((np.isfinite(d[i]) & (d[i] > 0)).any()) for i in captures.train)


def build_cloud(captures: CaptureSet, voxel_size: float, nb_neighbors: int, std_ratio: float) -> CloudData:
    """Every train view, in stream order, merged into a `CloudAccumulator`: the filtered cloud.

    Raises:
        InputError: no train view has a finite, positive depth pixel.
    """
    from repbench.core.incremental import stream_frames

    if not has_depth(captures):
        train = captures.train_set()
        raise InputError(
            f"the capture has no valid depth pixels in its {train.num_views} train views "
            "(all depth is NaN or <= 0): nothing to build a point cloud from"
        )
    acc = CloudAccumulator(voxel_size, nb_neighbors, std_ratio, captures.bounds)
    for frame in stream_frames(captures):
        pts, cols, dirs = view_samples(frame.camera, frame.depth, frame.rgb)
        acc.add(acc.keys(pts, f"frame {frame.index}: depth"), pts, cols, dirs)
    return acc.cloud()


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
