"""The part of the ground-truth surface that at least one camera of a capture sees.

Geometry metrics against the whole simulator mesh punish every map for surfaces no camera
could see (under the object, inside folds). At capture time we keep the surface samples that
some camera sees: in front of it, inside its image, and not occluded, meaning the first hit of
the ray from the camera centre towards the sample (Open3D `RaycastingScene` on the
ground-truth mesh, plus the ground plane when the scene has one) is the sample itself, within
a small tolerance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera

# a sample counts as seen when the ray's first hit is at most this far before it: a fraction
# of the mesh's bounding-box diagonal plus a fraction of the ray's length (float32 ray casting
# errs by about 1e-7 of it); real occluders are farther, and samples lie on the mesh's triangles
VISIBILITY_TOLERANCE = 1e-4
RAY_TOLERANCE = 1e-5
# half-size of the ground quad, in multiples of the farthest camera distance: large enough
# that no ray from a camera to the object leaves it
GROUND_EXTENT = 10.0


def _scene(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], ground_z: float | None, extent: float
) -> Any:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, np.uint32)),
    )
    if ground_z is not None:
        e = extent
        quad = np.array([[-e, -e, ground_z], [e, -e, ground_z], [e, e, ground_z], [-e, e, ground_z]])
        scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(quad, np.float32)),
            o3d.core.Tensor.from_numpy(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)),
        )
    return scene


def _in_image(cam: Camera, points: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(N,) whether each point is in front of `cam` and projects inside its image."""
    uv, z = cam.project(points)
    with np.errstate(invalid="ignore"):
        return (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)


def _unoccluded(
    scene: Any, origin: NDArray[np.float64], points: NDArray[np.float64], tol: float
) -> NDArray[np.bool_]:
    """(N,) whether the ray from `origin` first hits the scene no nearer than `points` minus `tol`."""
    import open3d as o3d

    offset = points - origin
    dist = np.linalg.norm(offset, axis=1)
    dirs = offset / np.maximum(dist, 1e-12)[:, None]
    rays = np.concatenate([np.broadcast_to(origin, points.shape), dirs], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
    return np.asarray(t_hit >= dist * (1 - RAY_TOLERANCE) - tol)  # inf (no hit) is seen too


def visible_mask(
    points: NDArray[np.floating],
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    cameras: Sequence[Camera],
    *,
    ground_z: float | None = None,
    tolerance: float = VISIBILITY_TOLERANCE,
) -> NDArray[np.bool_]:
    """Which surface samples at least one camera sees.

    Args:
        points: (N, 3) samples on the mesh's surface, world frame, metres.
        vertices: (V, 3) ground-truth mesh vertices, metres. faces: (F, 3) triangle indices.
        cameras: every camera of the capture (train and test views alike).
        ground_z: height of the ground plane (a large quad, an occluder for cameras below it),
            or None if the scene has no ground. Samples on the ground (within the tolerance),
            such as the face an object stands on, are hidden by it from every camera.
        tolerance: allowed gap between the first hit and the sample, as a fraction of the
            mesh's bounding-box diagonal.

    Returns:
        (N,) bool, True where some camera has the sample in its image, in front, unoccluded.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    if not len(pts) or not len(cameras):
        return seen
    v = np.asarray(vertices, np.float64)
    tol = tolerance * float(np.linalg.norm(v.max(0) - v.min(0)))
    # a contact face coincides with the ground: ray casting cannot tell which one it hits
    hidden = np.zeros(len(pts), bool) if ground_z is None else pts[:, 2] <= ground_z + tol
    far = max(float(np.linalg.norm(c.origin - pts.mean(0))) for c in cameras)
    scene = _scene(v, np.asarray(faces, np.int64), ground_z, GROUND_EXTENT * max(far, 1.0))
    for cam in cameras:
        todo = np.flatnonzero(~seen & ~hidden)  # samples already seen need no more rays
        if not todo.size:
            break
        cand = todo[_in_image(cam, pts[todo])]
        if cand.size:
            seen[cand[_unoccluded(scene, cam.origin, pts[cand], tol)]] = True
    return seen


def visible_points(
    points: NDArray[np.floating],
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    cameras: Sequence[Camera],
    *,
    ground_z: float | None = None,
) -> NDArray[np.float32]:
    """(K, 3) float32: the samples of `points` that `visible_mask` keeps, in their order."""
    keep = visible_mask(points, vertices, faces, cameras, ground_z=ground_z)
    return np.asarray(points, np.float32).reshape(-1, 3)[keep]
