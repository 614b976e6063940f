"""Ray-cast point cloud: every train view's depth unprojected, filtered, saved as binary PLY.

This is the paper's "point cloud" representation. Each train view's finite depth pixels are
lifted to world points through their camera (`Camera.unproject`) with the pixel colours and
merged, view by view, into per-voxel sums on a grid anchored at the world origin
(`_cloud.CloudAccumulator`: centroid and mean colour per voxel, so memory is bounded by the
occupied voxels, not the input); the down-sampled cloud is cleaned with Open3D's statistical
outlier removal when it is next asked for. The voxel is `voxel_size` metres, or by default
`voxel_fraction` (1 %) of the scene bounds' longest side, so the map fits any object size.

Online (`core.incremental.Incremental`): `begin` starts an empty map, `integrate` adds one
frame's voxel sums (its cost depends on the frame, not on the map), and every capability
answers on the frames so far; `build` is `integrate_all` of the train frames, so the online
map after the last frame is the batch map exactly.
The file is a plain binary little-endian PLY with one `vertex` element of float32 `x y z` and
uchar `red green blue`: any PLY reader opens it, and any PLY with x, y, z loads (`_ply`).

Queries ask how far the nearest point is (a SciPy KD-tree, built lazily); renders are
z-buffered round splats whose world radius is tied to the point spacing.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import Frame, FrameGate, integrate_all
from repbench.core.representation import RateDistortion, Representation, check_points
from repbench.plugins._cloud import (
    SEED,
    CloudAccumulator,
    CloudParams,
    has_depth,
    median_spacing,
)
from repbench.plugins._distance import SampledDistance, cached_field, node_budget, sampled_box
from repbench.plugins._grid import grid_lookup
from repbench.plugins._ply import (
    background_comment,
    parse_background,
    ply_size,
    points_and_colors,
    read_ply,
    vertex_array,
    write_ply,
)

#: the query radius is this many median nearest-neighbour spacings
RADIUS_FACTOR = 1.5
#: a splat's world radius is this many median spacings (a little over half the gap closes holes)
SPLAT_FACTOR = 0.75
#: the largest splat radius in pixels; keeps the (2R+1)^2 candidate fan bounded near the camera
MAX_SPLAT_PX = 8
#: the coarse "near the cloud" grid of `query` has at most this many cells per side
MAX_GRID_CELLS = 256


# ---------------------------------------------------------------------------------- splatting
def splat_render(
    camera: Camera,
    points: NDArray[np.float32],
    colors: NDArray[np.float32],
    world_radius: float,
    background: NDArray[np.float32],
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Z-buffered round splats of constant world radius (vectorised NumPy).

    Each point in front of the camera covers the pixels whose centres lie within
    `fx * world_radius / depth` pixels (at least half a pixel, at most `MAX_SPLAT_PX`) of its
    projection, at its own depth; per pixel the nearest candidate wins.

    Args:
        camera: the view.
        points: (N, 3) float32 world points. colors: (N, 3) float32 in [0, 1].
        world_radius: splat radius in metres.
        background: (3,) colour of pixels no splat covers.

    Returns:
        rgb (H, W, 3) float32, depth (H, W) float32 metres (NaN where nothing is hit).
    """
    h, w = camera.height, camera.width
    rgb = np.broadcast_to(np.asarray(background, np.float32), (h * w, 3)).copy()
    depth = np.full(h * w, np.nan, np.float32)
    uv, z = camera.project(points)
    front = z > 1e-6
    uv, z, idx = uv[front], z[front], np.nonzero(front)[0]
    r_px = np.clip(camera.fx * world_radius / z, 0.5, MAX_SPLAT_PX)
    reach = math.ceil(r_px.max()) if len(z) else 0
    # the pixel that holds the projection, then every offset in the square fan around it
    base_u = np.floor(uv[:, 0]).astype(np.int64)
    base_v = np.floor(uv[:, 1]).astype(np.int64)
    keep = (base_u >= -reach) & (base_u < w + reach) & (base_v >= -reach) & (base_v < h + reach)
    base_u, base_v, uv, z, r_px, idx = base_u[keep], base_v[keep], uv[keep], z[keep], r_px[keep], idx[keep]
    off = np.arange(-reach, reach + 1)
    du, dv = (a.reshape(-1) for a in np.meshgrid(off, off))
    pu = base_u[:, None] + du[None, :]
    pv = base_v[:, None] + dv[None, :]
    dist2 = (pu + 0.5 - uv[:, :1]) ** 2 + (pv + 0.5 - uv[:, 1:]) ** 2
    hit = (dist2 <= r_px[:, None] ** 2) & (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    # the projection's own pixel is always covered, so no point falls between pixel centres
    hit |= (du == 0)[None, :] & (dv == 0)[None, :] & (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
    pix = (pv * w + pu)[hit]
    cand_z = np.broadcast_to(z[:, None], hit.shape)[hit]
    cand_i = np.broadcast_to(idx[:, None], hit.shape)[hit]
    # nearest first (ties by point index, so the result is deterministic), first per pixel wins
    order = np.lexsort((cand_i, cand_z, pix))
    pix, cand_z, cand_i = pix[order], cand_z[order], cand_i[order]
    first = np.ones(len(pix), bool)
    first[1:] = pix[1:] != pix[:-1]
    rgb[pix[first]] = colors[cand_i[first]]
    depth[pix[first]] = cand_z[first]
    return rgb.reshape(h, w, 3), depth.reshape(h, w)


# ---------------------------------------------------------------------------------- plugin
@dataclass(frozen=True)
class PointCloudParams(CloudParams):
    """Build parameters of `PointCloud`: the cloud's (`_cloud.CloudParams`)."""


class PointCloud(Representation[PointCloudParams]):
    """Unprojected depth points with colours, voxel down-sampled and outlier-filtered.

    Query: occupancy falls linearly with the distance `d` to the nearest point,
    `clip(2 - d / r, 0, 1)`: 1 within `r` of a point, 0 beyond `2 r`, where
    `r = RADIUS_FACTOR (1.5) x` the median nearest-neighbour spacing of the stored float32
    points. The spacing is not stored in the file: it is recomputed (exactly, every point
    queried, see `median_spacing`) the first time it is needed, so a loaded cloud answers
    bit-identically to the one that was saved. The cloud is a shell: the inside of a closed
    object is as free as the outside, only the surface is occupied.
    """

    name: ClassVar[str] = "point_cloud"
    description: ClassVar[str] = "Ray-cast depth points with colours (binary PLY), voxel + outlier filtered"
    suffix: ClassVar[str] = ".ply"
    Params = PointCloudParams
    # no `profiles`: every profile uses the defaults (the build takes well under a second)
    #: `repbench sweep --rate-distortion`: the down-sampling voxel, coarse to fine (0 keeps all)
    rate_distortion = RateDistortion("voxel_fraction", (0.02, 0.01, 0.005, 0.0))

    def __init__(self, params: PointCloudParams | None = None) -> None:
        super().__init__(params)
        self._points: NDArray[np.float32] = np.zeros((0, 3), np.float32)
        self._colors: NDArray[np.uint8] = np.zeros((0, 3), np.uint8)
        self.background: NDArray[np.float32] = np.ones(3, np.float32)
        self._spacing: float | None = None
        self._tree: Any = None
        self._near: tuple[NDArray[np.bool_], NDArray[np.float64], float] | None = None
        self._acc: CloudAccumulator | None = None
        self._stale = False  # frames were integrated since `_points` was derived
        self._gate: FrameGate | None = None

    @property
    def points(self) -> NDArray[np.float32]:
        """(N, 3) float32 world points of the map (the filtered cloud of the frames so far)."""
        self._sync()
        return self._points

    @points.setter
    def points(self, points: NDArray[np.float32]) -> None:
        """Replace the points (a new map: the derived spacing, trees and distance field go)."""
        self._sync()
        self._points = points
        self._spacing, self._tree, self._near = None, None, None

    @property
    def colors(self) -> NDArray[np.uint8]:
        """(N, 3) uint8 colours of `points`."""
        self._sync()
        return self._colors

    def build(self, captures: CaptureSet) -> None:
        """Integrate every train view in stream order (see module docstring).

        Raises:
            InputError: no train view has a valid depth pixel.
        """
        if not has_depth(captures):
            raise InputError(
                f"point_cloud: the capture has no valid depth pixels in its {captures.train_set().num_views} "
                "train views (all depth is NaN or <= 0): nothing to build a point cloud from"
            )
        integrate_all(self, captures)
        self._sync()

    def begin(self, header: CaptureSet) -> None:
        """Start an empty cloud over `header.bounds` (its voxel) with `header.background`."""
        self._acc = self.params.accumulator(header.bounds)
        self._gate = FrameGate(header)
        self.background = header.background.astype(np.float32)
        self._set(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))

    def integrate(self, frame: Frame) -> None:
        """Add one frame's depth points to the per-voxel sums.

        Raises:
            InputError: `begin` was not called, or the frame is unusable (names it and the field).
        """
        if self._gate is None or self._acc is None:
            raise InputError("point_cloud: integrate() before begin()")
        self._gate.check(frame)
        self._acc.add_frame(frame)  # raises before any change
        self._stale = True
        self._gate.accept(frame)

    def _sync(self) -> None:
        """Derive the filtered cloud from the running sums when frames came since the last time."""
        if self._stale and self._acc is not None:
            cloud = self._acc.cloud()
            self._set(cloud.points.astype(np.float32), np.round(cloud.colors * 255).astype(np.uint8))

    def _set(self, points: NDArray[np.float32], colors: NDArray[np.uint8]) -> None:
        self._points, self._colors = points, colors
        self._spacing, self._tree, self._near = None, None, None
        self._stale = False

    # --------------------------------------------------------------------- files
    def _elements(self) -> list[tuple[str, NDArray[Any]]]:
        return [("vertex", vertex_array(self.points, self.colors))]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Binary PLY: float32 x, y, z and uchar red, green, blue per point; background in a comment."""
        return write_ply(path, self._elements(), comments=(background_comment(self.background),))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read any PLY whose `vertex` element has x, y, z (colours optional; see `_ply.read_ply`).

        A file Open3D, trimesh or MeshLab re-saved loads; white background if unrecorded.
        """
        ply = read_ply(path)
        rep = cls()
        rep._set(*points_and_colors(ply))
        rep.background = parse_background(ply.name, ply.comments)
        return rep

    def size(self) -> int:
        """The saved file's bytes, computed from the point count."""
        return ply_size(self._elements(), None, (background_comment(self.background),))

    # --------------------------------------------------------------------- queries
    @property
    def spacing(self) -> float:
        """Median nearest-neighbour spacing of the points in metres (lazily computed)."""
        self._sync()
        if self._spacing is None:
            self._spacing = median_spacing(self.points)
        return self._spacing

    @property
    def radius(self) -> float:
        """Query radius `r` in metres: RADIUS_FACTOR x spacing."""
        return RADIUS_FACTOR * self.spacing

    def _kdtree(self) -> Any:
        from scipy.spatial import cKDTree

        self._sync()
        if self._tree is None:
            self._tree = cKDTree(self.points.astype(np.float64))
        return self._tree

    def _near_grid(self) -> tuple[NDArray[np.bool_], NDArray[np.float64], float]:
        """A coarse grid that marks every cell within 2r of some point (built lazily).

        Cells are at least 2r wide (wider when 2r would need more than MAX_GRID_CELLS), and
        each point marks its own cell and the 26 around it, so a point in an unmarked cell is
        farther than 2r from the cloud: its occupancy is exactly 0 without a tree search.
        """
        self._sync()
        if self._near is None:
            lo = self.points.min(0).astype(np.float64) - 2 * self.radius
            extent = float((self.points.max(0) - self.points.min(0)).max()) + 4 * self.radius
            cell = max(2 * self.radius, extent / MAX_GRID_CELLS, 1e-9)
            n = int(extent / cell) + 3
            grid = np.zeros((n, n, n), bool)
            idx = np.floor((self.points - lo) / cell).astype(np.int64)
            for off in np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3):
                j = np.clip(idx + off, 0, n - 1)
                grid[j[:, 0], j[:, 1], j[:, 2]] = True
            self._near = (grid, lo, cell)
        return self._near

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Occupancy `clip(2 - d / r, 0, 1)` from the distance d to the nearest point.

        Points in cells of a coarse grid that no stored point is near are answered 0 at once
        (see `_near_grid`); the others go to the KD-tree, which stops searching at 2r.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 in [0, 1].
        """
        pts = check_points(points)
        if len(pts) == 0 or len(self.points) == 0:
            return np.zeros(len(pts), np.float32)
        r = self.radius if self.radius > 0 else 1e-9
        grid, lo, cell = self._near_grid()
        cand = np.flatnonzero(grid_lookup(grid, (pts - lo) / cell, False))
        occ = np.zeros(len(pts), np.float32)
        # beyond 2r the answer is 0 whatever the distance: the tree may stop looking there
        d, _ = self._kdtree().query(pts[cand], k=1, distance_upper_bound=2 * r, workers=-1)
        occ[cand] = np.nan_to_num(np.clip(2.0 - d / r, 0.0, 1.0), nan=0.0)
        return occ

    def query_reference(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """The same occupancy by brute force (all pairwise distances): the fast path's check."""
        pts = check_points(points)
        if len(pts) == 0 or len(self.points) == 0:
            return np.zeros(len(pts), np.float32)
        cloud = self.points.astype(np.float64)
        d = np.array([np.sqrt(((cloud - q) ** 2).sum(1)).min() for q in pts])
        return np.clip(2.0 - d / self.radius, 0.0, 1.0).astype(np.float32)

    # --------------------------------------------------------------------- capabilities
    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Z-buffered splats of world radius SPLAT_FACTOR x spacing (see `splat_render`)."""
        return splat_render(
            camera,
            self.points,
            self.colors.astype(np.float32) / 255.0,
            SPLAT_FACTOR * self.spacing,
            self.background,
        )

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """`n` of the stored points, drawn with seed 0 (without replacement when n <= N).

        An empty cloud (no frame with depth integrated yet) gives (0, 3).
        """
        if len(self.points) == 0:
            return np.zeros((0, 3), np.float32)
        rng = np.random.default_rng(SEED)
        idx = rng.choice(len(self.points), size=n, replace=n > len(self.points))
        return self.points[idx].astype(np.float32)

    # --------------------------------------------------------------------- distance
    #: a cloud of surface samples has no inside
    distance_signed: ClassVar[bool] = False

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Unsigned distance to the nearest stored point, metres: the fast path.

        `distance_exact` (Open3D's nearest-neighbour search) sampled once on a lattice and
        interpolated (`_distance.SampledDistance`: 96 cells along the longest side of the
        cloud's box grown by a tenth, at most 64 nodes per point; made on the first distance
        query after a build or load). Exact within one cell of the cloud and outside the
        box; in between it overestimates by at most 0.375 cell and underestimates by at most
        0.87 cell (the bound is derived in `SampledDistance`). The points sample the surface every `spacing` metres or so,
        so between samples the answer exceeds the distance to the surface by up to about
        half the spacing.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 metres, >= 0; +inf everywhere while the cloud is empty (no frame with
            depth integrated yet: no obstacle is known).

        Raises:
            InputError: `points` not (N, 3) or not finite.
        """
        pts = check_points(points)
        if len(self.points) == 0:
            return np.full(len(pts), np.inf, np.float32)
        if len(pts) == 0:
            return np.zeros(0, np.float32)
        return self._sampled()(pts)

    def distance_exact(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """The exact distance to the nearest point: Open3D's `NearestNeighborSearch`
        (nanoflann KD-tree, all cores, float32), about 2.5x the rate of the SciPy tree here."""
        pts = check_points(points)
        self._check_cloud()
        return self._sampled().exact(pts)

    def _sampled(self) -> SampledDistance:
        """The cloud's `SampledDistance` (with its search index), kept until the points change."""
        return cached_field(self, (self.points,), self._make_sampled)

    def _make_sampled(self) -> SampledDistance:
        import open3d as o3d

        nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor.from_numpy(self.points.copy()))
        nns.knn_index()

        def exact(pts: NDArray[np.float64]) -> NDArray[np.float32]:
            _, d2 = nns.knn_search(o3d.core.Tensor.from_numpy(np.ascontiguousarray(pts, np.float32)), 1)
            return np.sqrt(d2.numpy().reshape(len(pts))).astype(np.float32)

        lo, hi = sampled_box(self.points)
        return SampledDistance(exact, lo, hi, max_nodes=node_budget(len(self.points)))

    def distance_reference(self, points: NDArray[np.floating]) -> NDArray[np.float64]:
        """The same distance from the SciPy KD-tree of `query`, in float64."""
        pts = check_points(points)
        self._check_cloud()
        d, _ = self._kdtree().query(pts, k=1, workers=-1)
        return np.asarray(d, np.float64).reshape(len(pts))

    def _check_cloud(self) -> None:
        if len(self.points) == 0:
            raise InputError("point_cloud: the cloud is empty; there is no surface to measure a distance to")


@hookimpl
def repbench_register_representations(registry: Any) -> None:
    """Register `PointCloud`."""
    registry.add(PointCloud)
