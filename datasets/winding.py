"""Generalised winding numbers of triangle soups: the direct sum, and an inside test that gives
the direct sum's labels (w > 0.5) at a fraction of its cost.

`winding_number` sums every triangle's solid angle at every point (Jacobson et al. 2013): exact,
but points x triangles terms. `winding_inside` computes the same function w another way:

- a closed soup (every edge cancelled by an opposite copy with identical coordinates; unmerged
  duplicate vertices do not matter) has an integer w off the surface: 0 at infinity, +-1 at
  each crossing of a triangle's interior. Along the ray from -infinity in +x to a point p,
  w(p) = J(p), the signed count of the triangles the ray crosses, exactly.
- an open soup S is closed by the cone from one apex over its boundary edges (the directed
  edges left after that cancellation): S - cone is closed, so w_S = J(S) - J(cone) + w_cone,
  and w_cone is a direct sum over the E cone triangles only (E is 0 to a few thousand, against
  up to tens of thousands of faces).

A crossing is certain where no rounding error can change it: the ray is not within a rounding
bound of an edge or vertex of the triangle's y-z projection, and the crossing does not lie
within a rounding bound of p. At every point where one is not (on the surface, on an edge, at
rounding distance of either), or where the estimate lies within `_MARGIN` of 0.5, the direct sum
itself is taken. So the labels equal `winding_number(points, tris) > 0.5` at every point, with
no accuracy parameter; the one proviso is a point within about 1e-9 (relative) of an edge where
w is also within 1e-6 of 0.5, where the direct sum's own rounding decides its label.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

# a point is labelled without the full direct sum only where its estimate is at least this far
# from 0.5: far above the direct sum's rounding error (~1e-13) off the surface and its edges
_MARGIN = 1e-6
# relative rounding bound of the edge functions and crossing abscissae (float64 eps is 2.2e-16)
_ROUND = 1e-12
# largest number of candidate point-triangle pairs held at once (~0.5 GB of temporaries)
_PAIRS_PER_CHUNK = 4_000_000


def winding_number(points: NDArray[np.float64], tris: NDArray[np.float64]) -> NDArray[np.float64]:
    """Generalised winding number (Jacobson et al. 2013) of a triangle soup at each point.

    The direct sum over every triangle: the reference the fast inside test reproduces.

    Args:
        points: (P, 3) query points. tris: (F, 3, 3) triangle corners, outward orientation.

    Returns:
        (P,) float64, about 1 inside and 0 outside a closed, outward-oriented surface.
    """
    out = np.zeros(len(points))
    chunk = max(1, 1_000_000 // max(1, len(tris)))  # ~100 MB of temporaries
    for s in range(0, len(points), chunk):
        a = tris[None, :, 0] - points[s : s + chunk, None]
        b = tris[None, :, 1] - points[s : s + chunk, None]
        c = tris[None, :, 2] - points[s : s + chunk, None]
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("pfi,pfi->pf", a, b) * lc
            + np.einsum("pfi,pfi->pf", b, c) * la
            + np.einsum("pfi,pfi->pf", c, a) * lb
        )
        out[s : s + chunk] = np.arctan2(det, den).sum(axis=1) / (2 * math.pi)
    return out


def boundary_edges(tris: NDArray[np.float64]) -> NDArray[np.float64]:
    """The soup's boundary: directed edges left after cancelling opposite copies.

    Edges are matched by their corners' exact coordinates, so a closed surface whose vertices
    are duplicated (unmerged) still has none. An edge left k times appears k times.

    Args:
        tris: (F, 3, 3) triangle corners.

    Returns:
        (E, 2, 3) float64 edges (start, end); E == 0 for a closed soup.
    """
    corners = np.asarray(tris, np.float64).reshape(-1, 3)
    uniq, vid = np.unique(corners, axis=0, return_inverse=True)
    f = vid.reshape(-1, 3).astype(np.int64)
    src = f.ravel()
    dst = f[:, [1, 2, 0]].ravel()
    keep = src != dst  # a degenerate edge has no length and no field
    src, dst = src[keep], dst[keep]
    n = np.int64(len(uniq))
    lo, hi = np.minimum(src, dst), np.maximum(src, dst)
    keys, inv = np.unique(lo * n + hi, return_inverse=True)
    net = np.bincount(inv.ravel(), weights=np.where(src < dst, 1.0, -1.0), minlength=len(keys))
    net = np.rint(net).astype(np.int64)
    rep = np.abs(net)
    a, b = keys // n, keys % n
    start = np.where(net > 0, a, b).repeat(rep)
    end = np.where(net > 0, b, a).repeat(rep)
    return np.stack([uniq[start], uniq[end]], axis=1)


class _TriangleBins:
    """Triangles' y-z boxes binned on a square grid, to find the triangles a point's ray meets.

    Args:
        lo, hi: (F, 2) the triangles' y-z boxes, already padded by the caller.
        qyz: (P, 2) every query point's y-z, so the grid covers them too.
    """

    def __init__(self, lo: NDArray[np.float64], hi: NDArray[np.float64], qyz: NDArray[np.float64]) -> None:
        self.lo, self.hi = lo, hi
        self.org = np.minimum(lo.min(0), qyz.min(0))
        size = np.maximum(np.maximum(hi.max(0), qyz.max(0)) - self.org, 1e-300)
        # about one bin per triangle, but none under half a typical triangle (a cone's are large)
        typical = max(float(np.median((hi - lo).max(axis=1))), 1e-300)
        self.nb = int(np.clip(min(math.sqrt(len(lo)), 2 * float(size.max()) / typical), 1, 256))
        self.width = size / self.nb
        b0, b1 = self.bin(lo), self.bin(hi)
        span = b1 - b0 + 1
        count = span[:, 0] * span[:, 1]
        tri = np.repeat(np.arange(len(lo)), count)
        r = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
        cell = (b0[tri, 0] + r // span[tri, 1]) * self.nb + b0[tri, 1] + r % span[tri, 1]
        self.tris = tri[np.argsort(cell, kind="stable")]
        self.per_bin = np.bincount(cell, minlength=self.nb * self.nb)
        self.first = np.cumsum(self.per_bin) - self.per_bin

    def bin(self, yz: NDArray[np.float64]) -> NDArray[np.int64]:
        """(N, 2) bin indices of (N, 2) y-z points, clipped to the grid."""
        return np.clip(((yz - self.org) / self.width).astype(np.int64), 0, self.nb - 1)

    def cells(self, qyz: NDArray[np.float64]) -> NDArray[np.int64]:
        """(P,) flat bin of each point."""
        qb = self.bin(qyz)
        return np.asarray(qb[:, 0] * self.nb + qb[:, 1])

    def pairs(
        self, qyz: NDArray[np.float64], qcell: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(point, triangle) index pairs whose point lies in the triangle's box."""
        k = self.per_bin[qcell]
        pt = np.repeat(np.arange(len(qyz)), k)
        off = np.arange(len(pt)) - np.repeat(np.cumsum(k) - k, k)
        t = self.tris[np.repeat(self.first[qcell], k) + off]
        inside = ((qyz[pt] >= self.lo[t]) & (qyz[pt] <= self.hi[t])).all(axis=1)
        return pt[inside], t[inside]


def ray_crossings(
    points: NDArray[np.float64], tris: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Signed count J of the triangles crossed by the ray (-inf, p_x] along +x, at each point.

    Entering a triangle against its outward normal counts +1, leaving counts -1. A pair whose
    classification a rounding error could change (the ray within the rounding bound of an edge
    or vertex of the triangle's y-z projection, or the crossing within one of p) makes the
    point uncertain.

    Args:
        points: (P, 3). tris: (F, 3, 3) corners.

    Returns:
        J: (P,) int64. certain: (P,) bool, False where J may be wrong.
    """
    jump = np.zeros(len(points), np.int64)
    certain = np.ones(len(points), bool)
    if len(points) == 0 or len(tris) == 0:
        return jump, certain
    yz = tris[:, :, 1:]
    scale = np.abs(yz).max(axis=(1, 2)) + np.abs(points[:, 1:]).max()
    extent = (yz.max(axis=1) - yz.min(axis=1)).max(axis=1)
    err = _ROUND * (extent + scale) * (extent + scale)  # bound on an edge function's error
    pad = _ROUND * (extent + scale)
    xmin = tris[:, :, 0].min(axis=1)
    bins = _TriangleBins(yz.min(axis=1) - pad[:, None], yz.max(axis=1) + pad[:, None], points[:, 1:])
    qcell = bins.cells(points[:, 1:])
    load = np.cumsum(bins.per_bin[qcell])
    for s in _chunks(load, _PAIRS_PER_CHUNK):
        pt, t = bins.pairs(points[s, 1:], qcell[s])
        pt += s.start
        near = xmin[t] <= points[pt, 0] + pad[t]  # a triangle wholly beyond p is not crossed
        pt, t = pt[near], t[near]
        sign, unsure = _pair_crossings(points[pt], tris[t], err[t])
        np.add.at(jump, pt, sign)
        certain[pt[unsure]] = False
    return jump, certain


def _chunks(load: NDArray[np.int64], most: int) -> list[slice]:
    """Consecutive slices of the points whose cumulative `load` grows by at most `most` each
    (one point alone may exceed it)."""
    out: list[slice] = []
    start, base = 0, 0
    while start < len(load):
        stop = max(start + 1, int(np.searchsorted(load, base + most, side="right")))
        out.append(slice(start, stop))
        base, start = int(load[stop - 1]), stop
    return out


def _cross2(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """z of the 2D cross product of (..., 2) vectors."""
    return np.asarray(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])


def _pair_crossings(
    p: NDArray[np.float64], tri: NDArray[np.float64], err: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Crossing of each pair's ray (-inf, p_x] with its triangle.

    Args:
        p: (N, 3) points. tri: (N, 3, 3) corners. err: (N,) bound on the edge functions' error.

    Returns:
        sign: (N,) +1 entering, -1 leaving, 0 not crossed. unsure: (N,) rounding could change it.
    """
    q = p[:, 1:]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    # edge functions in y-z: each is the triangle's doubled area times the opposite corner's
    # barycentric coordinate, so they share a sign exactly when the ray meets the interior
    e = np.stack(
        [
            _cross2(b[:, 1:] - a[:, 1:], q - a[:, 1:]),  # weight of c
            _cross2(c[:, 1:] - b[:, 1:], q - b[:, 1:]),  # weight of a
            _cross2(a[:, 1:] - c[:, 1:], q - c[:, 1:]),  # weight of b
        ],
        axis=1,
    )
    pos, neg = e > err[:, None], e < -err[:, None]
    hit = pos.all(axis=1) | neg.all(axis=1)
    miss = pos.any(axis=1) & neg.any(axis=1)
    area = e.sum(axis=1)  # doubled signed area of the projection, the normal's x component
    safe = np.where(hit, area, 1.0)
    xs = tri[:, :, 0]
    x0, x1 = xs.min(axis=1), xs.max(axis=1)
    rel = e[:, 0] * (c[:, 0] - x0) + e[:, 1] * (a[:, 0] - x0) + e[:, 2] * (b[:, 0] - x0)
    xhit = x0 + rel / safe
    xerr = 12 * err / np.abs(safe) * (x1 - x0) + _ROUND * (
        np.abs(x0) + np.abs(x1) + np.abs(p[:, 0]) + x1 - x0
    )
    before = hit & (xhit + xerr < p[:, 0])
    unsure = ~(hit | miss) | (hit & ~before & (xhit - xerr <= p[:, 0]))
    sign = np.where(before, -np.sign(area), 0.0).astype(np.int64)
    return sign, unsure


def cone_winding(
    points: NDArray[np.float64], apex: NDArray[np.float64], edges: NDArray[np.float64]
) -> NDArray[np.float64]:
    """`winding_number` of the cone triangles (apex, start, end) over `edges`, summed directly.

    The same formula, with the apex's and every edge corner's offset from the point computed
    once per point instead of once per triangle, one coordinate array at a time.

    Args:
        points: (P, 3). apex: (3,). edges: (E, 2, 3) directed edges (start, end).

    Returns:
        (P,) float64.
    """
    verts, idx = np.unique(edges.reshape(-1, 3), axis=0, return_inverse=True)
    s, e = idx.reshape(-1, 2).T
    out = np.zeros(len(points))
    chunk = max(1, 1_000_000 // max(1, len(edges)))
    for i in range(0, len(points), chunk):
        p = points[i : i + chunk]
        a = [(apex[k] - p[:, k])[:, None] for k in range(3)]  # (n, 1) each
        d = [verts[None, :, k] - p[:, k, None] for k in range(3)]  # (n, V) each
        la = np.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        ld = np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        ad = a[0] * d[0] + a[1] * d[1] + a[2] * d[2]
        b, c = [x[:, s] for x in d], [x[:, e] for x in d]
        lb, lc = ld[:, s], ld[:, e]
        det = (
            a[0] * (b[1] * c[2] - b[2] * c[1])
            + a[1] * (b[2] * c[0] - b[0] * c[2])
            + a[2] * (b[0] * c[1] - b[1] * c[0])
        )
        bc = b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
        den = la * lb * lc + ad[:, s] * lc + bc * la + ad[:, e] * lb
        out[i : i + chunk] = np.arctan2(det, den).sum(axis=1) / (2 * math.pi)
    return out


def winding_inside(points: NDArray[np.float64], tris: NDArray[np.float64]) -> NDArray[np.bool_]:
    """`winding_number(points, tris) > 0.5` at every point, from ray crossings where certain.

    An open soup S is closed by the cone from one apex over its boundary: S - cone is a closed
    chain, so w_S = J(S) - J(cone) + w_cone, with w_cone summed directly over the E boundary
    edges' cone triangles (E x points terms, not F x points).

    Args:
        points: (P, 3) query points. tris: (F, 3, 3) triangle corners, outward orientation.

    Returns:
        (P,) bool, the direct sum's labels (see the module docstring for why they are equal).
    """
    pts = np.asarray(points, np.float64)
    tri = np.asarray(tris, np.float64)
    edges = boundary_edges(tri)
    if len(edges) >= len(tri):  # a soup of loose triangles: the cone would cost as much
        return np.asarray(winding_number(pts, tri) > 0.5)
    jump, certain = ray_crossings(pts, tri)
    w = jump.astype(np.float64)
    if len(edges):
        apex = edges[:, 0].mean(axis=0)
        # (apex, start, end): the cone's boundary is the soup's
        cone = np.concatenate([np.broadcast_to(apex, (len(edges), 1, 3)), edges], axis=1)
        cone_jump, cone_certain = ray_crossings(pts, cone)
        w += cone_winding(pts, apex, edges) - cone_jump
        certain &= cone_certain & (np.abs(w - 0.5) > _MARGIN)
    out = w > 0.5
    todo = np.flatnonzero(~certain)
    if todo.size:
        out[todo] = winding_number(pts[todo], tri) > 0.5
    return out
