"""Pure geometry that plugins share: the ray/box slab test, depth views to coloured world
points, and area-weighted surface sampling.

Every function here is a plain function of its arrays (no state, no I/O). `ray_box` also
takes torch tensors (the tiny_nerf trainer keeps its rays on its device); the others are
NumPy. Units: metres; shapes in each docstring.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError


def array_namespace(x: Any) -> Any:
    """`numpy` for NumPy arrays, `torch` for torch tensors (imported only then)."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


# ------------------------------------------------------------------------------ rays and boxes
def slab_intervals(origins: Any, directions: Any, lo: Any, hi: Any) -> tuple[Any, Any]:
    """Per-axis entry and exit parameters of rays `o + t d` with the slabs of the box [lo, hi].

    A ray parallel to a slab (d = 0 on that axis) gets (-inf, inf) when its origin lies in
    the closed slab (also exactly on a face, where IEEE gives 0 * inf = NaN) and an empty
    interval (+-inf, +-inf) otherwise, so no NaN leaves this function.

    Args:
        origins, directions: (..., 3) NumPy arrays or torch tensors; t is measured in units
            of |d|. lo, hi: (3,) box corners, the same library and dtype.

    Returns:
        near, far: (..., 3) per-axis entry and exit t (the dtype of the inputs).
    """
    xp = array_namespace(origins)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / directions
        t0 = (lo - origins) * inv
        t1 = (hi - origins) * inv
    near = xp.minimum(t0, t1)
    far = xp.maximum(t0, t1)
    return xp.where(xp.isnan(near), -np.inf, near), xp.where(xp.isnan(far), np.inf, far)


def ray_box(origins: Any, directions: Any, lo: Any, hi: Any) -> tuple[Any, Any]:
    """The slab test: entry and exit t of rays with the box [lo, hi].

    The ray meets the box where t_enter <= t <= t_exit; it misses it when t_exit < t_enter.
    Callers clip the interval to their own range (t >= 0, near..far, a segment's [0, 1]).

    Args:
        origins, directions: (..., 3) NumPy arrays or torch tensors. lo, hi: (3,) corners.

    Returns:
        t_enter, t_exit: (...,) in the inputs' dtype.
    """
    xp = array_namespace(origins)
    near, far = slab_intervals(origins, directions, lo, hi)
    return xp.amax(near, -1), xp.amin(far, -1)


# ------------------------------------------------------------------------------ depth to points
@dataclass(frozen=True)
class DepthPoints:
    """The finite depth pixels of some views as coloured world points.

    Attributes:
        points: (N, 3) float64 world points, metres, in view order then row-major pixel order.
        colors: (N, 3) uint8 RGB of the pixels they came from.
        views: (N,) int64 index of the view each point came from (sorted, ascending).
        origins: (N, 3) float64 centre of the camera that saw each point.
    """

    points: NDArray[np.float64]
    colors: NDArray[np.uint8]
    views: NDArray[np.int64]
    origins: NDArray[np.float64]

    def view_slices(self, num_views: int) -> list[slice]:
        """The rows of each view 0..num_views-1 (the points are sorted by view)."""
        starts = np.searchsorted(self.views, np.arange(num_views + 1))
        return [slice(int(a), int(b)) for a, b in itertools.pairwise(starts)]


def unproject_views(captures: CaptureSet) -> DepthPoints:
    """Every view's finite, positive depth pixels lifted through its camera (`Camera.unproject`).

    All views of `captures` are used: pass `captures.train_set()` for a build.

    Args:
        captures: depth (V, H, W) metres along the optical axis, NaN where nothing was hit.

    Returns:
        The points with their pixel colours, views and camera centres (empty when no pixel
        has depth).
    """
    pts, cols, views, origins = [], [], [], []
    for i, cam in enumerate(captures.cameras):
        p, valid = cam.unproject(captures.depth[i])
        pts.append(p)
        cols.append(captures.rgb[i][valid])
        views.append(np.full(len(p), i, np.int64))
        origins.append(np.broadcast_to(cam.origin, p.shape))
    if not pts:
        return DepthPoints(
            np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int64), np.zeros((0, 3))
        )
    return DepthPoints(
        np.concatenate(pts),
        np.concatenate(cols).astype(np.uint8),
        np.concatenate(views),
        np.concatenate(origins),
    )


# ------------------------------------------------------------------------------ surface samples
def sample_surface(
    vertices: NDArray[np.floating],
    faces: NDArray[np.integer],
    n: int,
    seed: int | np.random.Generator,
    what: str = "the mesh",
) -> NDArray[np.float64]:
    """`n` area-weighted uniform samples on a triangle mesh (`trimesh.sample.sample_surface`).

    Args:
        vertices: (V, 3) metres. faces: (F, 3) vertex indices.
        n: how many samples. seed: an int, or a Generator to draw from (one stream can then
            serve several calls, as the ground truth's parts share one).
        what: names the mesh in the error.

    Returns:
        (n, 3) float64 world points.

    Raises:
        InputError: the mesh has no triangle with area.
    """
    import trimesh
    import trimesh.sample

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise InputError(f"{what} has no triangles with area: no surface points to sample")
    points, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(points, np.float64)
