"""Dense voxel-grid kernels shared by the plugins: lookup, ray casting, rendering, surface samples.

Kept apart from any plugin so that one failing to import cannot take the others down. A grid
is an (nx, ny, nz) array with cell (i, j, k) covering origin + [i, i+1) x [j, j+1) x [k, k+1)
voxels; its world centre is origin + (index + 0.5) * voxel.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.errors import InputError
from repbench.core.geometry import array_namespace, slab_intervals


def grid_for_bounds(
    bounds: NDArray[np.float64], resolution: int
) -> tuple[NDArray[np.float64], float, tuple[int, int, int]]:
    """The dense grid over an AABB: `resolution` cubic voxels along its longest side.

    Returns:
        origin: (3,) lower corner, metres. voxel: edge length, metres. dims: voxels per axis
        (round(extent / voxel), as Open3D's `create_dense`, at least 1).
    """
    lo, hi = np.asarray(bounds, np.float64)
    extent = hi - lo
    voxel = float(extent.max() / resolution)
    dims = tuple(int(max(1, round(e / voxel))) for e in extent)
    return lo.copy(), voxel, (dims[0], dims[1], dims[2])


def voxel_centres(idx: NDArray[np.integer], origin: NDArray[np.float64], voxel: float) -> NDArray[np.float64]:
    """(K, 3) world centres of grid cells `idx` (K, 3)."""
    return origin + (idx + 0.5) * voxel


def grid_lookup(grid: Any, coords: Any, outside: Any) -> Any:
    """The value of the cell holding each point, `outside` beyond the grid.

    Each caller turns its points into cell coordinates with its own convention (OctoMap's
    key arithmetic, a TSDF's nearest grid point, a box split into R cells); this is the shared
    floor, bounds check and gather. Out-of-grid indices are clipped before the gather and
    masked after it, so the result keeps the points' shape (no boolean indexing: a torch
    caller on a GPU does not synchronise).

    Args:
        grid: (nx, ny, nz) NumPy array or torch tensor.
        coords: (..., 3) continuous cell coordinates (cell i covers [i, i+1)), or integer
            indices; the same library as `grid` (and device).
        outside: scalar for points outside the grid.

    Returns:
        (...,) values of `grid`'s dtype.
    """
    xp = array_namespace(grid)
    k = xp.floor(coords)
    inside = (k >= 0).all(-1)
    parts = []
    for axis, n in enumerate(grid.shape):
        inside = inside & (k[..., axis] < n)
        ka = xp.clip(k[..., axis], 0, n - 1)
        parts.append(ka.astype(np.int64) if isinstance(ka, np.ndarray) else ka.long())
    return xp.where(inside, grid[parts[0], parts[1], parts[2]], outside)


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
    near, far = slab_intervals(rays_o, rays_d, lo, lo + dims * voxel)
    tmin, tmax = near.max(1), far.min(1)
    with np.errstate(divide="ignore"):
        inv = 1.0 / rays_d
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
    last_axis = np.where(tmin[act] > 0, np.argmax(near[act], axis=1), -1)
    _march(occ, (act, tc, cell, tnext, tdelta, tmax[act], step, last_axis), (hit, t_hit, cell_hit, axis_hit))
    return hit, t_hit, cell_hit, axis_hit


def _march(occ: NDArray[np.bool_], state: tuple[NDArray[Any], ...], out: tuple[NDArray[Any], ...]) -> None:
    """Step every active ray to its next cell until it hits an occupied one or leaves.

    Args:
        occ: the grid. state: per active ray (act index, t of the current cell's entry, cell,
            t of the next boundary per axis, t per cell per axis, t of the grid exit, step
            sign per axis, axis last crossed). out: (hit, t, cell, axis) arrays over all rays,
            written at each hit.
    """
    act, tc, cell, tnext, tdelta, tend, step, last_axis = state
    hit, t_hit, cell_hit, axis_hit = out
    dims = np.array(occ.shape, np.int64)
    flat_occ = occ.reshape(-1)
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
        act, tc, cell, tnext, tdelta, tend, step, last_axis = (
            x[keep] for x in (act, tc, cell, tnext, tdelta, tend, step, last_axis)
        )
        rows = np.arange(len(act))
        ax = np.argmin(tnext, axis=1)
        tc = tnext[rows, ax]
        cell[rows, ax] += step[rows, ax]
        tnext[rows, ax] += tdelta[rows, ax]
        last_axis = ax


def render_grid(
    occ: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    camera: Camera,
    background: NDArray[np.float32],
    colour: Callable[[NDArray[np.int64], NDArray[np.int64]], NDArray[np.float32]],
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Ray-cast a grid from a camera: the first occupied cell's colour, depth at its entry face.

    Args:
        occ, origin, voxel: the grid. camera: the view. background: (3,) colour of misses.
        colour: (cells (K, 3) int64 hit cells, axes (K,) face axis entered, -1 inside) ->
            (K, 3) float32 colours in [0, 1].

    Returns:
        rgb (H, W, 3) float32; depth (H, W) float32 metres (`Camera.rays` scales directions
        so t is depth), NaN where no cell is hit.
    """
    o, d = camera.rays()
    hit, t, cell, axis = grid_raycast(occ, origin, voxel, o, d)
    rgb = np.broadcast_to(background, (len(o), 3)).astype(np.float32)
    if hit.any():
        rgb[hit] = colour(cell[hit], axis[hit])
    depth = np.where(hit, t, np.nan).astype(np.float32)
    h, w = camera.height, camera.width
    return rgb.reshape(h, w, 3), depth.reshape(h, w)


def sample_surface_voxels(
    occ: NDArray[np.bool_], origin: NDArray[np.float64], voxel: float, n: int, what: str, seed: int = 0
) -> NDArray[np.float32]:
    """`n` centres of surface voxels (`surface_mask`), drawn with `seed`, with replacement
    only when there are fewer than `n`.

    Raises:
        InputError: no occupied voxel (`what` names the map).
    """
    idx = np.argwhere(surface_mask(occ))
    if len(idx) == 0:
        raise InputError(f"{what}; no surface to sample")
    pick = np.random.default_rng(seed).choice(len(idx), size=n, replace=len(idx) < n)
    return voxel_centres(idx[pick], origin, voxel).astype(np.float32)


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


def trilinear(grid: NDArray[np.float32], f: NDArray[np.float64]) -> NDArray[np.float32]:
    """Trilinear interpolation of `grid` at fractional indices `f` (N, 3), each in [0, dims - 1].

    Flat gathers of the 8 corners and three lerps (z, then y, then x), in float32: this is
    the hot path of the grid maps' `distance` (1M points): tsdf, the EDT fields of
    voxel_carving and octree and the sampled fields of point_cloud and poisson_mesh
    (`plugins._distance`). Each axis is handled as its own contiguous column and the lerps
    work in place, which is 1.6x the rate of strided (N, 3) arithmetic here, same bits.
    """
    dims = grid.shape
    g = grid.reshape(-1)
    sx, sy = dims[1] * dims[2], dims[2]
    base = np.zeros(len(f), np.int64)
    weights = []
    for axis, stride in ((0, sx), (1, sy), (2, 1)):
        fa = np.ascontiguousarray(f[:, axis])
        ia = fa.astype(np.int64)  # f >= 0, so truncation is floor
        np.minimum(ia, dims[axis] - 2, out=ia)
        weights.append((fa - ia).astype(np.float32))
        ia *= stride
        base += ia
    wx, wy, wz = weights

    def lerp(a: NDArray[np.float32], b: NDArray[np.float32], t: NDArray[np.float32]) -> NDArray[np.float32]:
        b -= a  # b is a fresh gather or lerp result: a + (b - a) * t in place
        b *= t
        b += a
        return b

    def edge(off: int) -> NDArray[np.float32]:
        return lerp(g[base + off], g[base + (off + 1)], wz)

    y0 = lerp(edge(0), edge(sy), wy)
    y1 = lerp(edge(sx), edge(sx + sy), wy)
    return lerp(y0, y1, wx)


def trilinear_reference(grid: NDArray[np.float32], f: NDArray[np.float64]) -> NDArray[np.float64]:
    """The same interpolation as an explicit weighted sum over the 8 corners, in float64."""
    dims = np.array(grid.shape)
    i0 = np.minimum(np.floor(f).astype(np.int64), dims - 2)
    w = f - i0
    out = np.zeros(len(f))
    for corner in range(8):
        bits = np.array([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
        c = i0 + bits
        out += np.prod(np.where(bits, w, 1 - w), axis=1) * grid[c[:, 0], c[:, 1], c[:, 2]]
    return out


#: voxel keys are packed into one int64, 21 bits an axis: |index| < KEY_LIMIT
KEY_LIMIT = 1 << 20


def pack_keys(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """(P, 3) int64 voxel indices, each |index| < KEY_LIMIT, as (P,) int64 (21 bits an axis)."""
    k = keys + KEY_LIMIT
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def unpack_keys(packed: NDArray[np.int64]) -> NDArray[np.int64]:
    """The inverse of `pack_keys`: (P,) int64 to (P, 3) int64 voxel indices."""
    mask = (1 << 21) - 1
    return np.stack([(packed >> 42) & mask, (packed >> 21) & mask, packed & mask], 1) - KEY_LIMIT


#: a `KeySums` box table holds at most this many cells (int32: 64 MiB); larger boxes use the dict
MAX_TABLE_CELLS = 1 << 24


class KeySums:
    """Per-voxel sample counts and value sums of a map that grows one view at a time.

    `add` merges one view's samples, keyed by voxel. A voxel's row is found in a dense int32
    table over `box` (the scene bounds' cells, when it holds at most MAX_TABLE_CELLS), else in a
    dict from packed key to row, so a view costs O(its samples) whatever the map holds; the
    arrays grow by doubling. Rows keep the order voxels were first seen in.
    """

    def __init__(self, channels: int, box: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None) -> None:
        self.channels = channels
        self._rows: dict[int, int] = {}
        self._box: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
        self._table = np.zeros(0, np.int32)
        if box is not None and 0 < int(np.prod(box[1])) <= MAX_TABLE_CELLS:
            self._box = (np.asarray(box[0], np.int64), np.asarray(box[1], np.int64))
            self._table = np.full(int(np.prod(box[1])), -1, np.int32)
        self._keys = np.zeros(0, np.int64)
        self._count = np.zeros(0, np.float64)
        self._sums = np.zeros((0, channels), np.float64)
        self.n = 0

    @staticmethod
    def key_problem(keys: NDArray[np.int64]) -> str | None:
        """Why `keys` (P, 3) cannot be packed (an index of KEY_LIMIT or more), or None."""
        if len(keys) and int(np.abs(keys).max()) >= KEY_LIMIT - 1:
            return f"a point lies {int(np.abs(keys).max())} voxels from the world origin (at most {KEY_LIMIT - 2})"
        return None

    def add(self, keys: NDArray[np.int64] | None, values: NDArray[np.float64]) -> None:
        """Add samples `values` (P, channels) in voxels `keys` (P, 3) int64; None: each sample
        is its own new row (no down-sampling)."""
        if len(values) == 0:
            return
        if keys is None:
            self._append(np.full(len(values), -1, np.int64), np.ones(len(values)), values)
            return
        uniq, inv = np.unique(pack_keys(keys), return_inverse=True)
        inv = inv.reshape(-1)
        count: NDArray[np.float64] = np.bincount(inv, minlength=len(uniq)).astype(np.float64)
        sums: NDArray[np.float64] = np.stack(
            [np.bincount(inv, values[:, a], len(uniq)) for a in range(self.channels)], 1
        )
        rows = np.full(len(uniq), -1, np.int64)
        in_box, flat = self._in_box(uniq)
        rows[in_box] = self._table[flat]
        out = np.flatnonzero(~in_box)
        if len(out):
            get = self._rows.get
            rows[out] = np.fromiter((get(k, -1) for k in uniq[out].tolist()), np.int64, len(out))
        new = np.flatnonzero(rows < 0)
        rows[new] = self.n + np.arange(len(new))
        rows_in = rows[in_box]
        fresh = rows_in >= self.n
        self._table[flat[fresh]] = rows_in[fresh]
        out_new = new[~in_box[new]]
        self._rows.update(zip(uniq[out_new].tolist(), rows[out_new].tolist(), strict=True))
        self._append_rows(rows, new, uniq, count, sums)

    def _in_box(self, packed: NDArray[np.int64]) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
        """Which packed keys lie in the table's box, and their flat table index (those only)."""
        if self._box is None:
            return np.zeros(len(packed), bool), np.zeros(0, np.int64)
        k0, dims = self._box
        rel = unpack_keys(packed) - k0
        inside: NDArray[np.bool_] = np.asarray(((rel >= 0) & (rel < dims)).all(1), bool)
        r = rel[inside]
        flat: NDArray[np.int64] = (r[:, 0] * dims[1] + r[:, 1]) * dims[2] + r[:, 2]
        return inside, flat

    def _append(
        self, keys: NDArray[np.int64], count: NDArray[np.float64], values: NDArray[np.float64]
    ) -> None:
        rows = self.n + np.arange(len(values))
        self._append_rows(rows, np.arange(len(values)), keys, count, values)

    def _append_rows(
        self,
        rows: NDArray[np.int64],
        new: NDArray[np.int64],
        keys: NDArray[np.int64],
        count: NDArray[np.float64],
        sums: NDArray[np.float64],
    ) -> None:
        self._grow(self.n + len(new))
        self._keys[rows[new]] = keys[new]
        self.n += len(new)
        # rows are unique within one call (np.unique), so fancy-index += adds each once
        self._count[rows] += count
        self._sums[rows] += sums

    def _grow(self, n: int) -> None:
        if n <= len(self._count):
            return
        cap = max(n, 2 * len(self._count), 1024)
        keys, count, sums = np.zeros(cap, np.int64), np.zeros(cap), np.zeros((cap, self.channels))
        keys[: self.n], count[: self.n], sums[: self.n] = (
            self._keys[: self.n],
            self._count[: self.n],
            self._sums[: self.n],
        )
        self._keys, self._count, self._sums = keys, count, sums

    def keys(self) -> NDArray[np.int64]:
        """(n, 3) int64 voxel index of every row (meaningless for rows added without keys)."""
        return unpack_keys(self._keys[: self.n])

    def count(self) -> NDArray[np.float64]:
        """(n,) samples per row."""
        return self._count[: self.n]

    def sums(self) -> NDArray[np.float64]:
        """(n, channels) value sums per row."""
        return self._sums[: self.n]
