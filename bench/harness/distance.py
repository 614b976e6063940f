"""Distance metrics: a map's `distance` against the exact distance to the simulator's mesh.

What a planner asks of a map is "how far is the nearest obstacle?". The ground truth is the
exact unsigned distance from each query point to the ground-truth surface mesh
(`gt.vertices`, `gt.faces`), computed with Open3D's `RaycastingScene.compute_distance`
(closest point on the triangles, float32). It is unsigned because the simulator's mesh is the
union of the object's parts, which may overlap, not one watertight shell, so ray parity cannot
say what is inside; a signed map (`distance_signed`) is compared by its magnitude |d|.

Query points (`distance_points`), seeded: `UNIFORM_FRACTION` (half) uniform in the capture's
scene bounds (free space far and near, and the inside), the rest within `NEAR_M` (10 cm) of
the surface the cameras saw: a visible ground-truth surface sample (`gt.visible_points`;
`gt.surface_points` when the capture does not carry them), chosen uniformly, plus an offset
uniform in the ball of radius `NEAR_M` around it. Those lie within `NEAR_M` of the surface
by construction, where collision checking needs the answer.

Row keys (metres, except where said):
- `distance_mae`: mean of | |d| - d_true | over all query points.
- `distance_p95`: its 95th percentile.
- `distance_mae_near`: the mean over the points whose true distance is < `NEAR_M`.
- `distance_unsafe_free`: of the points whose true distance is < `ROBOT_RADIUS_M` (5 cm: a
  robot of that radius centred there collides), the fraction the map puts at |d| >=
  `ROBOT_RADIUS_M` (an unsafe "free"). A fraction of those points, not of all points, so it
  does not depend on the sampling mix; None when no point is that close.
- `distance_rate`: query points per second of one `distance` call on all of them (after a
  one-point call, timed as `distance_prep_s`, which builds what a map builds lazily, such as
  the voxel maps' distance transform).
- `distance_points`, `distance_near_points`, `distance_collision_points`: the counts behind
  them; `distance_signed`: whether the map's answer is signed.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import InputError
from repbench.core.representation import distance_is_signed

#: a robot (or its bounding sphere) of this radius collides within this distance, metres
ROBOT_RADIUS_M = 0.05
#: "near the surface": what collision checking needs, metres
NEAR_M = 0.10
#: the share of the query points drawn uniformly in the scene bounds (the rest near the surface)
UNIFORM_FRACTION = 0.5


def distance_query_points(
    gt: GroundTruth, bounds: NDArray[np.floating], n: int, seed: int
) -> NDArray[np.float64]:
    """The stated mix of query points (module docstring), seeded.

    Args:
        gt: the ground truth (its visible surface samples, else all surface samples).
        bounds: (2, 3) scene AABB, metres.
        n: how many points. seed: the generator's seed.

    Returns:
        (n, 3) float64 world points: the first round(n * UNIFORM_FRACTION) uniform in the
        bounds, then the near-surface ones.
    """
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(bounds, np.float64)
    n_uniform = round(n * UNIFORM_FRACTION)
    uniform = rng.uniform(lo, hi, size=(n_uniform, 3))
    visible = gt.visible_points
    surface = np.asarray(visible if visible is not None and len(visible) else gt.surface_points, np.float64)
    m = n - n_uniform
    anchors = surface[rng.integers(0, len(surface), m)]
    direction = rng.normal(size=(m, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    radius = NEAR_M * rng.random(m) ** (1.0 / 3.0)  # uniform in the ball's volume
    return np.concatenate([uniform, anchors + direction * radius[:, None]])


def true_distance(gt: GroundTruth, points: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N,) exact unsigned distance, metres, from `points` (N, 3) to the ground-truth mesh
    (Open3D `RaycastingScene.compute_distance`)."""
    import open3d as o3d

    pts = np.ascontiguousarray(points, np.float32)
    if len(pts) == 0:
        return np.zeros(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(gt.vertices, np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(gt.faces, np.uint32)),
    )
    return scene.compute_distance(o3d.core.Tensor.from_numpy(pts)).numpy().astype(np.float64)


def distance_errors(predicted: NDArray[np.floating], truth: NDArray[np.floating]) -> dict[str, Any]:
    """The error keys of the module docstring from a map's answers and the true distances.

    Args:
        predicted: (N,) the map's distances, metres (signed or not: |d| is compared).
        truth: (N,) exact unsigned distances, metres.

    Returns:
        distance_mae, distance_p95, distance_mae_near, distance_unsafe_free (None when no point
        qualifies), distance_points, distance_near_points, distance_collision_points.
    """
    mag = np.abs(np.asarray(predicted, np.float64))
    true = np.asarray(truth, np.float64)
    err = np.abs(mag - true)
    near = true < NEAR_M
    collide = true < ROBOT_RADIUS_M
    return {
        "distance_mae": float(err.mean()) if len(err) else None,
        "distance_p95": float(np.percentile(err, 95)) if len(err) else None,
        "distance_mae_near": float(err[near].mean()) if near.any() else None,
        "distance_unsafe_free": float((mag[collide] >= ROBOT_RADIUS_M).mean()) if collide.any() else None,
        "distance_points": len(err),
        "distance_near_points": int(near.sum()),
        "distance_collision_points": int(collide.sum()),
    }


def score_distance(rep: Any, captures: CaptureSet, n: int, seed: int) -> dict[str, Any]:
    """Query a `Distance` map at `n` points of the stated mix and score it (module docstring).

    Raises:
        ValueError: `distance` returned the wrong shape or a non-finite value (a plugin bug:
            the harness makes it a failed row).
        InputError: the capture carries no ground truth.
    """
    gt = captures.ground_truth
    if gt is None:
        raise InputError("distance metrics need the capture's ground truth (none is stored)")
    pts = distance_query_points(gt, captures.bounds, n, seed)
    truth = true_distance(gt, pts)
    t = time.perf_counter()
    rep.distance(pts[:1])
    prep = time.perf_counter() - t
    t = time.perf_counter()
    pred = np.asarray(rep.distance(pts))
    dt = time.perf_counter() - t
    if pred.shape != (len(pts),):
        raise ValueError(f"distance returned shape {pred.shape}, expected ({len(pts)},)")
    if not np.isfinite(pred).all():
        raise ValueError("distance returned a non-finite value")
    return {
        **distance_errors(pred, truth),
        "distance_signed": distance_is_signed(rep),
        "distance_prep_s": prep,
        "distance_rate": len(pts) / dt if dt > 0 else math.inf,
    }
