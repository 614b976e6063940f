"""An analytic room: cameras inside a closed box, looking at its walls (exact, NumPy only).

The scene a silhouette cannot describe: every pixel of every view sees a wall, so the
object mask is the whole image, and every camera stands inside the scene bounds. Tests use it
to check that a plugin either works without masks or says it is not applicable
(`Representation.not_applicable`). Like `analytic`, no simulator: depth, masks and ground
truth are closed-form.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from repbench.core.analytic import cell_centres, render_views
from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.poses import split_views

UP = np.array([0.0, 0.0, 1.0])


def room_captures(
    *,
    size: float = 2.0,
    wall: float = 0.1,
    views: int = 12,
    width: int = 32,
    height: int = 32,
    fov_deg: float = 60.0,
    test_fraction: float = 0.25,
    seed: int = 0,
    grid: int = 32,
) -> CaptureSet:
    """Cameras inside a box room of inner half-extent `size` metres, walls `wall` * size thick.

    The cameras stand on a ring of radius size / 2 at mid height, each looking outwards at a
    point on the wall (so no view sees the others' positions from outside). The bounds are the
    room's outer box; the ground truth is the walls (a shell), exact.
    """
    t = wall * size
    cams = [Camera.from_fov(fov_deg, width, height, p) for p in _inside_poses(views, size, seed)]
    light = np.array([0.3, 0.5, 0.81])

    def colour(p: NDArray[np.float64], normal: NDArray[np.float64]) -> NDArray[np.float64]:
        shade = 0.4 + 0.6 * np.abs(normal @ light)
        return (0.5 + 0.4 * np.sin(2.0 * p / size)) * shade[:, None]

    # every ray leaves the closed room through a wall: the mask is the whole image
    rgb, depth, mask = render_views(cams, lambda o, d: _exit_box(size, o, d), colour)
    train, test = split_views(views, test_fraction, seed)
    bounds = np.array([[-(size + t)] * 3, [size + t] * 3])
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=mask,  # the walls are the "object": every pixel
        cameras=cams,
        near=0.05 * size,
        far=2 * math.sqrt(3) * (size + t),
        bounds=bounds,
        background=np.ones(3, np.float32),
        train=train,
        test=test,
        ground_truth=room_ground_truth(size, t, grid=grid, bounds=bounds),
        metadata={"object": "analytic:room", "size": size, "seed": seed, "simulator": "analytic"},
    )


def _inside_poses(views: int, size: float, seed: int) -> list[NDArray[np.float64]]:
    """`views` camera-to-world poses on a ring of radius size / 2, looking outwards and a little
    up or down (alternating), turned about the up axis by an angle drawn from `seed`."""
    offset = np.random.default_rng(seed).uniform(0, 2 * math.pi)
    poses = []
    for i in range(views):
        a = offset + 2 * math.pi * i / views
        centre = 0.5 * size * np.array([math.cos(a), math.sin(a), 0.0])
        b = a + 0.7  # look sideways of the radial direction, at a wall
        tilt = 0.3 * size * (1 if i % 2 else -1)
        target = centre + size * np.array([math.cos(b), math.sin(b), 0.0]) + tilt * UP
        poses.append(look_at(centre, target, UP))
    return poses


def _exit_box(
    size: float, o: NDArray[np.float64], d: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where rays from inside the box [-size, size]^3 leave it: (R,) t and (R, 3) unit normals
    of the wall hit, pointing back into the room."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (size - o) / d, np.where(d < 0, (-size - o) / d, np.inf))
    axis = t_axes.argmin(1)
    rows = np.arange(len(o))
    normal = np.zeros_like(o)
    normal[rows, axis] = -np.sign(d[rows, axis])
    return t_axes[rows, axis], normal


def room_ground_truth(
    size: float, wall: float, *, grid: int, bounds: NDArray[np.float64], samples: int = 20000
) -> GroundTruth:
    """The room's walls: the inner and outer box surfaces, samples on the inner one (the
    surface the cameras see), and the shell between them as occupancy."""
    import trimesh

    inner = trimesh.creation.box(extents=[2 * size] * 3)
    outer = trimesh.creation.box(extents=[2 * (size + wall)] * 3)
    faces = np.concatenate([inner.faces, outer.faces + len(inner.vertices)])
    vertices = np.concatenate([inner.vertices, outer.vertices])
    pts, _ = trimesh.sample.sample_surface(inner, samples, seed=0)
    c, origin, voxel = cell_centres(bounds, grid)
    shell = (np.abs(c) <= size + wall).all(1) & ~(np.abs(c) < size).all(1)
    return GroundTruth(
        vertices=np.asarray(vertices, np.float64),
        faces=np.asarray(faces, np.int64),
        surface_points=pts.astype(np.float32),
        occupancy=shell.reshape(grid, grid, grid),
        occupancy_origin=origin,
        occupancy_voxel=voxel,
        visible_points=pts.astype(np.float32),
    )
