"""Dense voxel-grid helpers shared by the voxel_carving and octree plugins.

Kept apart from either plugin so that one failing to import cannot take the other down.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def surface_mask(occ: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Occupied voxels with at least one free (or out-of-grid) 6-neighbour."""
    pad = np.pad(occ, 1, constant_values=False)
    interior = np.ones_like(occ)
    for a in range(3):
        for s in (-1, 1):
            interior &= np.roll(pad, s, axis=a)[1:-1, 1:-1, 1:-1]
    return occ & ~interior


def grid_raycast(
    occ: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    rays_o: NDArray[np.float64],
    rays_d: NDArray[np.float64],
) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """First occupied voxel along each ray: a vectorised 3D-DDA (Amanatides-Woo).

    Args:
        occ: (nx, ny, nz) bool grid. origin: (3,) lower corner. voxel: edge, metres.
        rays_o, rays_d: (N, 3) origins and directions (t measured in units of |d|).

    Returns:
        hit (N,) bool; t (N,) entry parameter of the hit voxel (NaN on a miss);
        cell (N, 3) int64 index of the hit voxel; axis (N,) the axis of the face entered
        (-1 when the ray starts inside the hit voxel).
    """
    n = len(rays_o)
    dims = np.array(occ.shape, np.int64)
    lo = np.asarray(origin, np.float64)
    hi = lo + dims * voxel
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rays_d
        t0 = (lo - rays_o) * inv
        t1 = (hi - rays_o) * inv
    tmin = np.nanmax(np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1)), axis=1)
    tmax = np.nanmin(np.where(np.isnan(t1), np.inf, np.maximum(t0, t1)), axis=1)
    tenter = np.maximum(tmin, 0.0)
    ok = tmax > tenter
    hit = np.zeros(n, bool)
    t_hit = np.full(n, np.nan)
    cell_hit = np.zeros((n, 3), np.int64)
    axis_hit = np.full(n, -1, np.int64)
    act = np.flatnonzero(ok)
    if act.size == 0:
        return hit, t_hit, cell_hit, axis_hit
    o, d, inva = rays_o[act], rays_d[act], inv[act]
    tc = tenter[act]
    p = o + d * tc[:, None]
    cell = np.clip(np.floor((p - lo) / voxel).astype(np.int64), 0, dims - 1)
    step = np.sign(d).astype(np.int64)
    with np.errstate(invalid="ignore"):
        tnext = np.where(step != 0, (lo + (cell + (step > 0)) * voxel - o) * inva, np.inf)
        tdelta = np.where(step != 0, voxel * np.abs(inva), np.inf)
    tend = tmax[act]
    last_axis = np.where(tmin[act] > 0, np.argmax(np.minimum(t0[act], t1[act]), axis=1), -1)
    flat_occ = occ.reshape(-1)
    rows = np.arange(len(act))
    while act.size:
        inside = (cell >= 0).all(1) & (cell < dims).all(1) & (tc <= tend)
        flat = np.where(inside, (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2], 0)
        is_hit = inside & flat_occ[flat]
        if is_hit.any():
            gi = act[is_hit]
            hit[gi] = True
            t_hit[gi] = tc[is_hit]
            cell_hit[gi] = cell[is_hit]
            axis_hit[gi] = last_axis[is_hit]
        keep = inside & ~is_hit
        act, o, d, tc, cell, tnext, tdelta, tend, step, last_axis = (
            x[keep] for x in (act, o, d, tc, cell, tnext, tdelta, tend, step, last_axis)
        )
        rows = np.arange(len(act))
        ax = np.argmin(tnext, axis=1)
        tc = tnext[rows, ax]
        cell[rows, ax] += step[rows, ax]
        tnext[rows, ax] += tdelta[rows, ax]
        last_axis = ax
    return hit, t_hit, cell_hit, axis_hit


def scene_length(absolute: float, fraction: float, bounds: NDArray[np.float64]) -> float:
    """A length parameter that fits any object: `absolute` metres when > 0, else `fraction`
    of the longest side of the scene bounds.

    Args:
        absolute: metres; 0 means "relative". fraction: of the longest side, >= 0.
        bounds: (2, 3) AABB lower and upper corners, metres.

    Returns:
        The length in metres (0 only when both are 0).
    """
    if absolute > 0:
        return float(absolute)
    lo, hi = np.asarray(bounds, np.float64)
    return float(fraction * (hi - lo).max())
