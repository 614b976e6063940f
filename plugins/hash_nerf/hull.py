"""The masks' visual hull on the occupancy grid: the optional `hull` lever.

A cell survives when its centre projects onto the object (a mask dilated by one pixel) in
every train view that sees it; a cell outside a view's image is kept by that view. The
result, grown by one cell, is ANDed into the occupancy grid after every update, so training
never samples space the silhouettes exclude. Off by default: the grid alone needs no masks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet


def _dilate2d(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    m = mask.copy()
    m[1:] |= mask[:-1]
    m[:-1] |= mask[1:]
    m[:, 1:] |= mask[:, :-1]
    m[:, :-1] |= mask[:, 1:]
    return m


def mask_hull(
    captures: CaptureSet, lo: NDArray[np.floating], hi: NDArray[np.floating], res: int
) -> NDArray[np.bool_]:
    """(res, res, res) bool cells of the box [lo, hi] inside every view's silhouette, [ix, iy, iz]."""
    axes = [lo[k] + (np.arange(res) + 0.5) * (hi[k] - lo[k]) / res for k in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    keep = np.ones(len(centres), bool)
    for i, cam in enumerate(captures.cameras):
        uv, z = cam.project(centres)
        u, v = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        seen = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        on = np.ones(len(centres), bool)
        m = _dilate2d(captures.mask[i])
        on[seen] = m[v[seen].astype(np.int64), u[seen].astype(np.int64)]
        keep &= on
    grid = keep.reshape(res, res, res)
    out = grid.copy()
    for ax in range(3):  # one cell of margin: a cell is wider than its centre's pixel
        out |= np.roll(grid, 1, ax) | np.roll(grid, -1, ax)
    return out
