"""Visual-hull carving on `Camera.project`, shared by voxel_carving and tiny_nerf.

The rule: a point survives a view when the pixel holding its projection is an object pixel
(pixel (i, j) covers [j, j+1) x [i, i+1), the `Camera` convention). A point projecting
outside the image, or behind the camera, counts as `keep_outside` (False is Open3D's
`keep_voxels_outside_image` default).

`carve_points` is the plain per-point loop over the views; `carve_fast` is the hierarchical
carving of a dense grid with per-view summed-area tables, identical in result to
`carve_reference` (the plain loop on every voxel centre; tested). `silhouette_problem` says
when a capture's masks cannot carve anything meaningful (cameras inside the scene, masks that
cover the whole frame).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.plugins._grid import voxel_centres

#: a point counts as in front of a camera when its depth exceeds this (metres)
FRONT_EPS = 1e-12
Masks = NDArray[np.bool_]
Vec = NDArray[np.float64]
Dims = tuple[int, int, int]
_CORNERS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], np.int64)  # (8, 3) box corners


#: masks that cover at least this share of all train pixels leave (almost) nothing to carve:
#: a room, or a capture without masks (a reader that fills them with True)
FULL_MASK_FRACTION = 0.95


# ------------------------------------------------------------------------------ applicability
def silhouette_problem(captures: CaptureSet) -> str | None:
    """Why the train masks of `captures` cannot carve a visual hull; None when they can.

    A silhouette says "the object lies inside this cone" only for a camera outside the
    object's region and a mask that leaves background around the object. So the rule, free
    of any scale (positions against the bounds, pixel shares):

    - every camera centre must lie outside the scene bounds (a camera inside them carves away
      everything behind it, and sees walls, not an object's outline);
    - the capture must have masks (`metadata["has_masks"]` is not False);
    - the masks must cover less than `FULL_MASK_FRACTION` of all the train pixels, and at
      least one pixel.

    Args:
        captures: the train split (cameras, masks (V, H, W) bool, bounds (2, 3) metres).
    """
    if captures.metadata.get("has_masks") is False:
        # a recorded sequence (TUM, Replica, ScanNet) stores all-True masks in their place
        return "the capture has no object masks (a recorded scene): no silhouette to carve"
    lo, hi = np.asarray(captures.bounds, np.float64)
    centres = np.array([c.origin for c in captures.cameras]).reshape(-1, 3)
    inside = int(((centres > lo) & (centres < hi)).all(1).sum())
    if inside:
        return (
            "silhouette carving needs cameras outside the scene: "
            f"{inside} of {len(centres)} train cameras are inside the scene bounds"
        )
    covered = float(captures.mask.mean()) if captures.mask.size else 0.0
    if covered >= FULL_MASK_FRACTION:
        return (
            f"the object masks cover {covered:.0%} of the train pixels (at least "
            f"{FULL_MASK_FRACTION:.0%}): no background to carve a silhouette from"
        )
    if not captures.mask.any():
        return "no train view has any object (mask) pixel: no silhouette to carve"
    return None


# ------------------------------------------------------------------------------ one view
def pixel_hits(
    camera: Camera, points: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Which pixel each point projects to.

    Args:
        camera: the view. points: (P, 3) world points, metres.

    Returns:
        inside: (P,) bool, in front of the camera and inside the image. rows, cols: (K,)
        int64 pixel of each inside point (K = inside.sum()). depth: (P,) metres in front.
    """
    uv, z = camera.project(points)
    with np.errstate(invalid="ignore"):
        u = np.floor(uv[:, 0])
        v = np.floor(uv[:, 1])
        inside = (z > FRONT_EPS) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return inside, v[inside].astype(np.int64), u[inside].astype(np.int64), z


def pixel_index(
    camera: Camera, points: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.float64]]:
    """`pixel_hits` as flat pixel indices for every point, for lookups in raveled images.

    Returns:
        inside: (P,) bool, as `pixel_hits`. pix: (P,) int64 row * width + column of each
        inside point's pixel, 0 for the others. depth: (P,) metres in front.
    """
    uv, z = camera.project(points)
    with np.errstate(invalid="ignore"):
        u = np.floor(uv[:, 0])
        v = np.floor(uv[:, 1])
        inside = (z > FRONT_EPS) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    # whole numbers below 2^53: exact in float64; 0 where u, v may be inf or NaN
    pix = np.where(inside, v * camera.width + u, 0.0).astype(np.int64)
    return inside, pix, z


def in_silhouette(
    mask: NDArray[np.bool_], camera: Camera, points: NDArray[np.float64], keep_outside: bool
) -> NDArray[np.bool_]:
    """(P,) bool: the point projects onto an object pixel of `mask` (H, W), or lands outside
    the image / behind the camera and `keep_outside` is set."""
    inside, rows, cols, _ = pixel_hits(camera, points)
    out = np.full(len(points), keep_outside)
    out[inside] = mask[rows, cols]
    return out


def dilate_masks(masks: NDArray[np.bool_], px: int) -> NDArray[np.bool_]:
    """(V, H, W) bool masks grown by `px` pixels (4-neighbourhood steps)."""
    m = masks.copy()
    for _ in range(px):
        g = m.copy()
        g[:, 1:] |= m[:, :-1]
        g[:, :-1] |= m[:, 1:]
        g[:, :, 1:] |= m[:, :, :-1]
        g[:, :, :-1] |= m[:, :, 1:]
        m = g
    return m


# ------------------------------------------------------------------------------ all views
def carve_points(
    masks: NDArray[np.bool_], cameras: Sequence[Camera], points: NDArray[np.float64], keep_outside: bool
) -> NDArray[np.bool_]:
    """(P,) bool: the points inside the visual hull of the silhouettes (every view keeps them).

    Each view tests only the points that survived the views before it.
    """
    keep = np.ones(len(points), bool)
    for mask, cam in zip(masks, cameras, strict=True):
        idx = np.flatnonzero(keep)
        keep[idx[~in_silhouette(mask, cam, points[idx], keep_outside)]] = False
    return keep


def carve_reference(
    masks: Masks, cams: Sequence[Camera], origin: Vec, voxel: float, dims: Dims, keep_outside: bool = False
) -> Masks:
    """Plain carving of a dense grid: `carve_points` on every voxel centre.

    Returns:
        (nx, ny, nz) bool occupancy.
    """
    idx = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
    keep = carve_points(masks, cams, voxel_centres(idx, origin, voxel), keep_outside)
    return keep.reshape(dims)


def carve_fast(
    masks: Masks, cams: Sequence[Camera], origin: Vec, voxel: float, dims: Dims, keep_outside: bool = False
) -> Masks:
    """Hierarchical carving, identical in result to `carve_reference`.

    Blocks of voxels are projected as boxes; with a per-view summed-area table of the mask a
    block whose footprint (the pixel rectangle around its projected centre box) has no
    object pixel is carved whole, one with only object pixels is settled for that view, and
    only mixed (block, view) pairs are split into 8 children.

    Args:
        masks: (V, H, W) bool silhouettes. cams: V cameras. origin, voxel, dims: the grid.
        keep_outside: centres projecting outside an image (or behind the camera) count
            as silhouette (True) or not (False, Open3D's default).

    Returns:
        (nx, ny, nz) bool occupancy.
    """
    level = _Level.top(masks, cams, dims)
    carved_levels: list[tuple[int, NDArray[np.int64]]] = []
    while True:
        carved, mixed = level.test(masks, cams, origin, voxel, keep_outside)
        carved_levels.append((level.size, level.blocks[carved]))
        if level.size == 1 or not mixed.any():
            break
        level = level.children(mixed)
    return _paint_carved(carved_levels, dims)


class _Level:
    """One level of `carve_fast`: blocks of `size`^3 voxels and the (block, view) pairs still open."""

    def __init__(
        self,
        size: int,
        blocks: NDArray[np.int64],
        pair_block: NDArray[np.int64],
        pair_view: NDArray[np.int64],
        dims: NDArray[np.int64],
        by_rank: NDArray[np.int64],
        sat: NDArray[np.int32],
    ) -> None:
        self.size, self.blocks, self.pair_block, self.pair_view = size, blocks, pair_block, pair_view
        self.dims, self.by_rank, self.sat = dims, by_rank, sat

    @classmethod
    def top(cls, masks: NDArray[np.bool_], cams: Sequence[Camera], dims: tuple[int, int, int]) -> _Level:
        """The coarsest level: blocks of the largest power of two below dims.max() / 8."""
        nv, h, w = masks.shape
        sat = np.zeros((nv, h + 1, w + 1), np.int32)
        for i, m in enumerate(masks):
            # view by view: the whole stack's int32 cast and cumsums were 3 more tables of
            # 4 bytes a pixel at once (a third of the build's peak at 512 px)
            sat[i, 1:, 1:] = m.cumsum(0, dtype=np.int32).cumsum(1)
        dims_a = np.array(dims, np.int64)
        size = 1
        while size * 16 < dims_a.max():
            size *= 2
        nb = -(-dims_a // size)
        blocks = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3) * size
        pair_block = np.repeat(np.arange(len(blocks)), nv)
        pair_view = np.tile(np.arange(nv), len(blocks))
        by_rank = _diverse_order(np.stack([c.origin for c in cams]))
        return cls(size, blocks, pair_block, pair_view, dims_a, by_rank, sat)

    def test(
        self,
        masks: NDArray[np.bool_],
        cams: Sequence[Camera],
        origin: NDArray[np.float64],
        voxel: float,
        keep_outside: bool,
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Test every open pair; returns (carved (blocks,) bool, mixed (pairs,) bool).

        View by view (most diverse first), dropping the pairs of blocks already carved: a
        block outside the hull is usually carved by the first few views.
        """
        nv = len(cams)
        rank = np.empty(nv, np.int64)
        rank[self.by_rank] = np.arange(nv)
        carved = np.zeros(len(self.blocks), bool)
        all_out = np.zeros(len(self.pair_block), bool)
        all_in = np.zeros(len(self.pair_block), bool)
        order = np.argsort(rank[self.pair_view], kind="stable")
        starts = np.searchsorted(rank[self.pair_view][order], np.arange(nv + 1))
        centres = voxel_centres(self.blocks, origin, voxel)
        span = (np.minimum(self.blocks + self.size, self.dims) - 1 - self.blocks).astype(np.float64) * voxel
        for r in range(nv):
            sel = order[starts[r] : starts[r + 1]]
            sel = sel[~carved[self.pair_block[sel]]]
            if sel.size == 0:
                continue
            view = int(self.by_rank[r])
            pb = self.pair_block[sel]
            if self.size == 1:
                inn = in_silhouette(masks[view], cams[view], centres[pb], keep_outside)
                out = ~inn
            else:
                out, inn = _block_test(self.sat[view], cams[view], centres[pb], span[pb], int(keep_outside))
            all_out[sel], all_in[sel] = out, inn
            carved[pb[out]] = True
        return carved, ~all_out & ~all_in & ~carved[self.pair_block]

    def children(self, mixed: NDArray[np.bool_]) -> _Level:
        """The next level: the 8 children (inside the grid) of every block with a mixed pair."""
        ublock, inv = np.unique(self.pair_block[mixed], return_inverse=True)
        half = self.size // 2
        kids = (self.blocks[ublock][:, None, :] + _CORNERS[None] * half).reshape(-1, 3)
        kid_ok = np.asarray((kids < self.dims).all(1), bool)
        kid_id = np.cumsum(kid_ok) - 1
        pb = (inv[:, None] * 8 + np.arange(8)).reshape(-1)
        pv = np.repeat(self.pair_view[mixed], 8)
        keep = kid_ok[pb]
        return _Level(half, kids[kid_ok], kid_id[pb[keep]], pv[keep], self.dims, self.by_rank, self.sat)


def _paint_carved(
    levels: list[tuple[int, NDArray[np.int64]]], dims: tuple[int, int, int]
) -> NDArray[np.bool_]:
    """The occupancy left after removing every level's carved blocks."""
    dims_a = np.array(dims, np.int64)
    occ = np.ones(dims, bool)
    for lsize, cb in levels:
        # mark carved blocks on that level's coarse grid, then expand it to voxels
        coarse = np.zeros(tuple(-(-dims_a // lsize)), bool)
        cb = cb // lsize
        coarse[cb[:, 0], cb[:, 1], cb[:, 2]] = True
        if lsize > 1:
            coarse = coarse.repeat(lsize, 0).repeat(lsize, 1).repeat(lsize, 2)
        occ &= ~coarse[: dims[0], : dims[1], : dims[2]]
    return occ


def _diverse_order(points: NDArray[np.float64]) -> NDArray[np.int64]:
    """Greedy farthest-point order of the camera centres: early views see the object from far apart."""
    order = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(len(points) - 1):
        nxt = int(np.argmax(dist))
        order.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(order, np.int64)


def _block_test(
    sat: NDArray[np.int32],
    camera: Camera,
    c0: NDArray[np.float64],
    span: NDArray[np.float64],
    outside_val: int,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Per block, in one view: (no centre in the silhouette, every centre in it).

    A block's voxel centres fill the box [c0, c0 + span]; its 8 projected corners bound the
    projection of every centre inside (all in front of the camera), so the pixel rectangle
    around them, widened by a hair, is a conservative footprint, counted with the view's
    summed-area table `sat` ((H+1, W+1)). Pixels outside the image count as `outside_val`.
    """
    hp, wp = sat.shape
    h, w = hp - 1, wp - 1
    m = len(c0)
    pts = (c0[:, None, :] + span[:, None, :] * _CORNERS[None]).reshape(-1, 3)
    uv, z = camera.project(pts)
    ok = (z > FRONT_EPS).reshape(m, 8)
    front = ok.all(1)
    # corners behind the camera have no meaningful pixel; their blocks are not settled here
    u = np.where(ok, uv[:, 0].reshape(m, 8), 0.0)
    v = np.where(ok, uv[:, 1].reshape(m, 8), 0.0)
    eps = 1e-7
    j0 = np.clip(np.floor(u.min(1) - eps), -1, w).astype(np.int64)
    j1 = np.clip(np.floor(u.max(1) + eps), -1, w).astype(np.int64)
    i0 = np.clip(np.floor(v.min(1) - eps), -1, h).astype(np.int64)
    i1 = np.clip(np.floor(v.max(1) + eps), -1, h).astype(np.int64)
    cj0, cj1 = np.clip(j0, 0, w - 1), np.clip(j1, 0, w - 1)
    ci0, ci1 = np.clip(i0, 0, h - 1), np.clip(i1, 0, h - 1)
    nonempty = (j1 >= 0) & (j0 <= w - 1) & (i1 >= 0) & (i0 <= h - 1)
    count = (sat[ci1 + 1, cj1 + 1] - sat[ci0, cj1 + 1] - sat[ci1 + 1, cj0] + sat[ci0, cj0]).astype(np.int64)
    count *= nonempty
    area = (j1 - j0 + 1) * (i1 - i0 + 1)
    in_area = (cj1 - cj0 + 1) * (ci1 - ci0 + 1) * nonempty
    eff = count + outside_val * (area - in_area)
    # a block reaching behind the camera is never settled here; its voxels are tested one by one
    return front & (eff == 0), front & (eff == area)
