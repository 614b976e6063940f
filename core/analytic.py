"""Captures of analytic shapes (a sphere, a box) rendered exactly with NumPy.

No simulator: every pixel is a closed-form ray intersection, so depth, masks and ground truth
are exact. Tests use these as tiny fixtures; they are also a scene "with a known answer" for
checking the plugins' geometry (true volume, centre inside, outside free).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.poses import hemisphere_poses, split_views
from repbench.core.visibility import visible_points

Shape = Literal["sphere", "box"]


def analytic_captures(
    shape: Shape = "sphere",
    *,
    size: float = 0.5,
    views: int = 12,
    width: int = 32,
    height: int = 32,
    fov_deg: float = 30.0,
    radius: float = 3.0,
    test_fraction: float = 0.25,
    seed: int = 0,
    grid: int = 32,
) -> CaptureSet:
    """A capture set of a sphere (radius `size`) or cube (half-edge `size`) at the origin.

    Colour is a smooth function of the surface point (so a NeRF has something to fit),
    Lambert-shaded from a fixed light. Background is white.
    """
    poses = hemisphere_poses(views, radius, np.zeros(3), min_elevation_deg=-30.0, seed=seed)
    cams = [Camera.from_fov(fov_deg, width, height, p) for p in poses]
    light = np.array([0.4, 0.3, 0.87])
    light /= np.linalg.norm(light)

    def colour(p: NDArray[np.float64], normal: NDArray[np.float64]) -> NDArray[np.float64]:
        shade = 0.35 + 0.65 * np.clip(normal @ light, 0, 1)
        return (0.5 + 0.4 * np.sin(3.0 * p / size)) * shade[:, None]

    rgb, depth, mask = render_views(cams, lambda o, d: _intersect(shape, size, o, d), colour)
    train, test = split_views(views, test_fraction, seed)
    half = size
    bounds = np.array([[-half] * 3, [half] * 3]) * 1.25
    gt = analytic_ground_truth(shape, size, grid=grid, bounds=bounds)
    gt.visible_points = visible_points(gt.surface_points, gt.vertices, gt.faces, cams)  # no ground
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=mask,
        cameras=cams,
        near=radius - math.sqrt(3) * size,
        far=radius + math.sqrt(3) * size,
        bounds=bounds,
        background=np.ones(3, np.float32),
        train=train,
        test=test,
        ground_truth=gt,
        metadata={"object": f"analytic:{shape}", "size": size, "seed": seed, "simulator": "analytic"},
    )


def true_volume(shape: Shape, size: float) -> float:
    """The exact volume in cubic metres."""
    return 4 / 3 * math.pi * size**3 if shape == "sphere" else (2 * size) ** 3


def analytic_ground_truth(
    shape: Shape, size: float, *, grid: int, bounds: NDArray[np.float64], samples: int = 20000
) -> GroundTruth:
    """Exact mesh (fine tessellation), surface samples and occupancy of the shape."""
    import trimesh

    mesh = (
        trimesh.creation.icosphere(subdivisions=5, radius=size)
        if shape == "sphere"
        else trimesh.creation.box(extents=[2 * size] * 3)
    )
    rng = np.random.default_rng(0)
    if shape == "sphere":
        v = rng.normal(size=(samples, 3))
        pts = size * v / np.linalg.norm(v, axis=1, keepdims=True)
    else:
        pts, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
    c, origin, voxel = cell_centres(bounds, grid)
    inside = np.linalg.norm(c, axis=1) <= size if shape == "sphere" else (np.abs(c) <= size).all(1)
    return GroundTruth(
        vertices=np.asarray(mesh.vertices, np.float64),
        faces=np.asarray(mesh.faces, np.int64),
        surface_points=pts.astype(np.float32),
        occupancy=inside.reshape(grid, grid, grid),
        occupancy_origin=origin,
        occupancy_voxel=voxel,
    )


#: rays (R, 3) origins and directions -> (R,) first-hit t (NaN on a miss), (R, 3) unit normals
HitFn = Callable[[NDArray[np.float64], NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]
#: (R, 3) hit points and unit normals -> (R, 3) linear colour in [0, 1]
ColourFn = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


def render_views(
    cams: Sequence[Camera], hit: HitFn, colour: ColourFn
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """Exact images of a closed-form scene: rgb (V, H, W, 3) uint8 on a white background,
    depth (V, H, W) float32 metres along the optical axis (NaN on a miss), mask (V, H, W)."""
    h, w = cams[0].height, cams[0].width
    rgb = np.empty((len(cams), h, w, 3), np.uint8)
    depth = np.full((len(cams), h, w), np.nan, np.float32)
    mask = np.zeros((len(cams), h, w), bool)
    for i, cam in enumerate(cams):
        o, d = cam.rays()
        t, normal = hit(o, d)
        ok = np.isfinite(t)
        p = o + d * np.where(ok, t, 0)[:, None]
        col = np.where(ok[:, None], colour(p, normal), 1.0)
        rgb[i] = np.round(np.clip(col, 0, 1) * 255).astype(np.uint8).reshape(h, w, 3)
        depth[i] = np.where(ok, t, np.nan).reshape(h, w)
        mask[i] = ok.reshape(h, w)
    return rgb, depth, mask


def cell_centres(
    bounds: NDArray[np.float64], grid: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Centres (grid^3, 3) of a cubic occupancy grid of `grid` cells on the bounds' longest
    side, C order from the bounds' low corner; with that corner (3,) and the cell size, metres."""
    voxel = float((bounds[1] - bounds[0]).max() / grid)
    origin = bounds[0].astype(np.float64)
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return origin + (idx + 0.5) * voxel, origin, voxel


def _intersect(
    shape: Shape, size: float, o: NDArray[np.float64], d: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First hit t (NaN on a miss; d need not be unit) and the unit normal there."""
    if shape == "sphere":
        a = (d * d).sum(1)
        b = 2 * (o * d).sum(1)
        c = (o * o).sum(1) - size**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        t = np.where((disc >= 0) & (t > 0), t, np.nan)
        p = o + d * np.nan_to_num(t)[:, None]
        n = p / size
        return t, n
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (-size - o) * inv
        t1 = (size - o) * inv
    tmin = np.minimum(t0, t1)
    tnear = tmin.max(1)
    tfar = np.maximum(t0, t1).min(1)
    t = np.where((tnear <= tfar) & (tnear > 0), tnear, np.nan)
    axis = tmin.argmax(1)
    n = np.zeros_like(o)
    n[np.arange(len(o)), axis] = -np.sign(d[np.arange(len(o)), axis])
    return t, n
