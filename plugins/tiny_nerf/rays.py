"""Rays, the visual-hull occupancy grid and sample placement.

Two ways to place samples along a ray:

- `stratified_near_far`: the paper's protocol, `S` stratified samples between the capture's
  near and far distances (the reference trainer).
- `hull_intervals` + `stratified_interval`: the fast trainer. A voxel grid of the scene
  bounds is carved from the train masks (the visual hull: a voxel survives when it projects
  onto the object in every train view that sees it). Each ray is sampled only between the
  first and last hull voxel it crosses, and a ray that crosses none is skipped: it sees the
  background, which the renderer composites without evaluating the network.

Ray parameter t is depth along the optical axis (the directions of `Camera.rays()` are
scaled so), so sample spacing in metres is `dt * |d|`.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.geometry import ray_box
from repbench.plugins._carving import carve_points, dilate_masks
from repbench.plugins._grid import grid_lookup


def camera_rays(camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(H*W, 3) float32 origins and directions (t = depth) of every pixel, row-major."""
    o, d = camera.rays()
    return o.astype(np.float32), d.astype(np.float32)


def carve_visual_hull(captures: CaptureSet, resolution: int, dilate: int = 1) -> NDArray[np.bool_]:
    """The visual hull of the masks on a `resolution`^3 grid over `captures.bounds`.

    A voxel is kept unless some view sees its centre on a background pixel. Masks are
    dilated by one pixel and the result by `dilate` voxels, so the hull errs on the side of
    keeping a thin part (a voxel is wider than its centre's pixel).

    Returns:
        (R, R, R) bool, indexed [ix, iy, iz] like `GroundTruth.occupancy`.
    """
    lo, hi = captures.bounds
    r = resolution
    axes = [lo[k] + (np.arange(r) + 0.5) * (hi[k] - lo[k]) / r for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    # outside a view's image nothing is known, so such a voxel is kept
    keep = carve_points(dilate_masks(captures.mask, 1), captures.cameras, centres, keep_outside=True)
    grid = keep.reshape(r, r, r)
    for _ in range(dilate):
        g = grid.copy()
        for ax in range(3):
            g |= np.roll(grid, 1, ax) | np.roll(grid, -1, ax)
        grid = g
    return grid


def hull_lookup(grid: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Whether world points `pts` (..., 3) fall in an occupied cell of `grid` (R, R, R) bool,
    the box [lo, hi] split into R cells per axis (`_grid.grid_lookup`).

    Points outside the bounds are unoccupied.
    """
    r = torch.tensor(grid.shape, device=pts.device)
    return grid_lookup(grid, (pts - lo) / (hi - lo) * r, False)


@torch.no_grad()
def hull_intervals(
    o: torch.Tensor,
    d: torch.Tensor,
    near: float,
    far: float,
    grid: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    probes: int = 128,
    chunk: int = 8192,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The t interval of each ray between its first and last hull voxel.

    Probes `probes` evenly spaced points between near and far (clipped to the bounds) and
    pads the interval by one probe step each side, so a hull voxel is not cut.

    Returns:
        t0, t1: (N,) float32 interval ends. hit: (N,) bool, whether the ray meets the hull.
    """
    n = o.shape[0]
    t0 = torch.zeros(n, device=o.device)
    t1 = torch.zeros(n, device=o.device)
    hit = torch.zeros(n, dtype=torch.bool, device=o.device)
    for s in range(0, n, chunk):
        oc, dc = o[s : s + chunk], d[s : s + chunk]
        a, b = ray_box(oc, dc, lo, hi)
        a = a.clamp(min=near)
        b = b.clamp(max=far)
        u = (torch.arange(probes, device=o.device, dtype=torch.float32) + 0.5) / probes
        t = a[:, None] + (b - a)[:, None] * u  # (C, P)
        occ = hull_lookup(grid, lo, hi, oc[:, None] + dc[:, None] * t[..., None])
        occ &= (b > a)[:, None]
        any_ = occ.any(-1)
        first = torch.argmax(occ.int(), -1)
        last = probes - 1 - torch.argmax(occ.flip(-1).int(), -1)
        step = (b - a) / probes
        rows = torch.arange(len(oc), device=o.device)
        t0[s : s + chunk] = torch.maximum(t[rows, first] - step, a)
        t1[s : s + chunk] = torch.minimum(t[rows, last] + step, b)
        hit[s : s + chunk] = any_
    return t0, t1, hit


def stratified_interval(
    t0: torch.Tensor, t1: torch.Tensor, samples: int, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """`samples` stratified depths per ray in [t0, t1]; bin midpoints when `generator` is None.

    Returns:
        t: (N, S) sample depths. dt: (N, S) bin widths (the volume-rendering deltas in t).
    """
    n = t0.shape[0]
    edges = torch.arange(samples, device=t0.device, dtype=torch.float32) / samples
    if generator is None:
        u = torch.full((n, samples), 0.5, device=t0.device)
    else:
        u = torch.rand((n, samples), generator=generator, device=t0.device)
    width = (t1 - t0)[:, None]
    t = t0[:, None] + width * (edges + u / samples)
    return t, (width / samples).expand(n, samples)


def stratified_near_far(
    n: int, near: float, far: float, samples: int, generator: torch.Generator | None, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's sampling: `samples` stratified depths between near and far for `n` rays."""
    t0 = torch.full((n,), near, device=device)
    t1 = torch.full((n,), far, device=device)
    return stratified_interval(t0, t1, samples, generator)
