"""The Gaussians: parameters, spherical-harmonics colour, initialisation and density.

Parameters are stored as 3DGS stores them (and writes them to its PLY): positions in metres,
log-scales (metres), unit quaternions (w, x, y, z; normalised when used), opacity as a logit
and colour as spherical-harmonics coefficients whose degree-0 term (`f_dc`) gives
`colour = C0 * f_dc + 0.5` seen from any direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet

# real spherical-harmonics constants, in the order the Inria code and gsplat evaluate them
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)
#: Gaussians are cut off at this many standard deviations (the 3DGS rasterizer's 3 sigma)
SUPPORT_SIGMAS = 3.0


def sh_bases(degree: int) -> int:
    """Number of SH coefficients per colour channel for a degree: (degree + 1)^2."""
    return (degree + 1) ** 2


@dataclass
class Gaussians:
    """N Gaussians' raw parameters (tensors on one device).

    Attributes:
        means: (N, 3) metres, world frame. log_scales: (N, 3) log metres (per local axis).
        quats: (N, 4) w, x, y, z (not necessarily unit). opacity_logits: (N,) sigmoid -> opacity.
        sh_dc: (N, 1, 3) the degree-0 coefficients (f_dc). sh_rest: (N, K - 1, 3) the higher
            bands (f_rest), K = (degree + 1)^2; kept apart because 3DGS trains them with a
            20x smaller learning rate.
    """

    means: torch.Tensor
    log_scales: torch.Tensor
    quats: torch.Tensor
    opacity_logits: torch.Tensor
    sh_dc: torch.Tensor
    sh_rest: torch.Tensor

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh(self) -> torch.Tensor:
        """(N, K, 3) all SH coefficients."""
        return torch.cat([self.sh_dc, self.sh_rest], 1)

    @property
    def degree(self) -> int:
        """The SH degree the coefficients hold."""
        return round(math.sqrt(1 + self.sh_rest.shape[1])) - 1

    def tensors(self) -> dict[str, torch.Tensor]:
        """Name -> tensor, in a fixed order (the optimizer's groups)."""
        return {
            "means": self.means,
            "log_scales": self.log_scales,
            "quats": self.quats,
            "opacity_logits": self.opacity_logits,
            "sh_dc": self.sh_dc,
            "sh_rest": self.sh_rest,
        }

    def detached(self) -> Gaussians:
        """A copy without autograd history (for rendering, saving, querying)."""
        t = {k: v.detach().clone() for k, v in self.tensors().items()}
        return Gaussians(**t)


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) quaternions (w, x, y, z; normalised here) -> (N, 3, 3) rotation matrices."""
    q = torch.nn.functional.normalize(quats, dim=-1)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, -1).reshape(*q.shape[:-1], 3, 3)


def covariances(log_scales: torch.Tensor, quats: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) world covariances R S S^T R^T, metres^2."""
    m = quat_to_rotmat(quats) * torch.exp(log_scales)[..., None, :]
    return m @ m.transpose(-1, -2)


def sh_basis(degree: int, dirs: torch.Tensor) -> torch.Tensor:
    """The real SH basis functions of bands 1..degree along `dirs` (the degree-0 one is SH_C0).

    Args:
        degree: 0 to 3. dirs: (N, 3) unit view directions (camera to Gaussian).

    Returns:
        (N, (degree + 1)^2 - 1): the weights of the coefficients 1.. of each channel.
    """
    if degree < 1:
        return dirs.new_zeros(len(dirs), 0)
    x, y, z = dirs.unbind(-1)
    cols = [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        cols += [
            SH_C2[0] * xy,
            SH_C2[1] * yz,
            SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * xz,
            SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        cols += [
            SH_C3[0] * y * (3 * xx - yy),
            SH_C3[1] * xy * z,
            SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]
    return torch.stack(cols, -1)


def eval_sh_split(
    degree: int, sh_dc: torch.Tensor, sh_rest: torch.Tensor, dirs: torch.Tensor
) -> torch.Tensor:
    """`eval_sh` on the two coefficient tensors (no concatenation; one batched product for
    the higher bands, so autograd has two ops to go back through rather than 16 per band).

    Args:
        sh_dc: (N, 1, 3). sh_rest: (N, K - 1, 3), K >= (degree + 1)^2. dirs: (N, 3) unit.
    """
    out = SH_C0 * sh_dc[:, 0]
    if degree < 1:
        return out
    basis = sh_basis(degree, dirs)
    rest = sh_rest[:, : basis.shape[1]]
    return out + torch.bmm(basis[:, None, :], rest)[:, 0]


def eval_sh(degree: int, sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Colour of each Gaussian seen along `dirs`, before the +0.5 offset.

    Args:
        degree: the degree to evaluate (<= the coefficients' degree; higher bands ignored).
        sh: (N, K, 3) coefficients. dirs: (N, 3) unit view directions (camera to Gaussian).

    Returns:
        (N, 3) the SH sum (3DGS then adds 0.5 and clamps at 0).
    """
    return eval_sh_split(degree, sh[:, :1], sh[:, 1:], dirs)


def depth_points(captures: CaptureSet) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """Every pixel with a finite depth, unprojected, that lands inside the scene bounds.

    The object masks are not read: on a capture whose depth covers a whole scene (a table, a
    room) the Gaussians start on everything the cameras saw; on the default capture, whose
    depth is NaN off the object, the points are the object's pixels as before.

    Returns:
        (P, 3) float64 world points (metres) and (P, 3) float32 colours in [0, 1].
    """
    lo, hi = (np.asarray(b, np.float64) for b in captures.bounds)
    pts, cols = [], []
    for i, cam in enumerate(captures.cameras):
        p, valid = cam.unproject(captures.depth[i])
        inside = ((p >= lo) & (p <= hi)).all(1)
        pts.append(p[inside])
        cols.append(captures.rgb[i][valid][inside].astype(np.float32) / 255.0)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.float32)
    return np.concatenate(pts), np.concatenate(cols)


def init_from_depth(captures: CaptureSet, n: int, degree: int, opacity: float, seed: int) -> Gaussians:
    """Gaussians at `n` depth points of the train views (drawn without replacement, seeded).

    Each is isotropic with a scale of the mean distance to its 3 nearest neighbours among the
    drawn points (the 3DGS rule), identity rotation, the given opacity and the pixel's colour
    as f_dc. A capture without depth gives `n` points uniform in the bounds, grey.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    pts, cols = depth_points(captures)
    if len(pts) == 0:
        lo, hi = captures.bounds
        pts, cols = rng.uniform(lo, hi, (n, 3)), np.full((n, 3), 0.5, np.float32)
    idx = np.sort(rng.choice(len(pts), size=min(n, len(pts)), replace=False))
    pts, cols = pts[idx], cols[idx]
    k = min(4, len(pts))
    dist, _ = cKDTree(pts).query(pts, k=k)
    dist = np.asarray(dist).reshape(len(pts), k)[:, 1:]
    scale = dist.mean(1) if k > 1 else np.full(len(pts), 0.01)
    scale = np.clip(scale, 1e-4, None)
    m = len(pts)
    sh_dc = torch.from_numpy((cols - 0.5) / SH_C0)[:, None, :]
    return Gaussians(
        means=torch.from_numpy(pts.astype(np.float32)),
        log_scales=torch.from_numpy(np.log(scale).astype(np.float32))[:, None].repeat(1, 3),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(m, 1),
        opacity_logits=torch.full((m,), math.log(opacity / (1 - opacity))),
        sh_dc=sh_dc,
        sh_rest=torch.zeros(m, sh_bases(degree) - 1, 3),
    )


# ------------------------------------------------------------------------------- density
#: at most this many (cell, Gaussian) pairs in the query grid before its cells are coarsened
MAX_GRID_PAIRS = 1 << 22
#: points evaluated per chunk of the density sum
QUERY_CHUNK = 1 << 13


@dataclass
class DensityGrid:
    """A uniform grid over the Gaussians' 3-sigma boxes: for each cell, the Gaussians reaching it.

    Attributes:
        origin: (3,) metres. cell: edge in metres. dims: (3,) cells per axis.
        cell_ids: (M,) int64 sorted flat cell index of each pair; gauss_ids: (M,) the Gaussian.
        means (N, 3), precisions (N, 3, 3) inverse covariances, opacities (N,): float64.
    """

    origin: NDArray[np.float64]
    cell: float
    dims: NDArray[np.int64]
    cell_ids: NDArray[np.int64]
    gauss_ids: NDArray[np.int64]
    means: NDArray[np.float64]
    precisions: NDArray[np.float64]
    opacities: NDArray[np.float64]


def build_density_grid(g: Gaussians) -> DensityGrid:
    """The grid `density` looks Gaussians up in (cells about the median 3-sigma half-extent)."""
    means = g.means.detach().double().cpu().numpy()
    cov = covariances(g.log_scales.detach().double(), g.quats.detach().double()).cpu().numpy()
    opac = torch.sigmoid(g.opacity_logits.detach().double()).cpu().numpy()
    half = SUPPORT_SIGMAS * np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0, None))  # (N, 3)
    prec = np.linalg.inv(cov + np.eye(3) * 1e-18).astype(np.float64)
    if len(means) == 0:
        e = np.zeros(0, np.int64)
        return DensityGrid(np.zeros(3), 1.0, np.ones(3, np.int64), e, e, means, prec, opac)
    lo, hi = (means - half).min(0), (means + half).max(0)
    cell = max(float(np.median(half.max(1))), float(np.prod(hi - lo + 1e-9)) ** (1 / 3) / 128, 1e-9)
    while True:
        cmin = np.floor((means - half - lo) / cell).astype(np.int64)
        cmax = np.floor((means + half - lo) / cell).astype(np.int64)
        span = cmax - cmin + 1
        if int(span.prod(1).sum()) <= MAX_GRID_PAIRS:
            break
        cell *= 2  # a few huge Gaussians would make too many pairs: coarser cells
    dims = np.floor((hi - lo) / cell).astype(np.int64) + 1
    counts = span.prod(1)
    gid = np.repeat(np.arange(len(means)), counts)
    local = np.arange(len(gid)) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = span[gid, 0], span[gid, 1]
    cx = cmin[gid, 0] + local % sx
    cy = cmin[gid, 1] + (local // sx) % sy
    cz = cmin[gid, 2] + local // (sx * sy)
    flat = (cx * dims[1] + cy) * dims[2] + cz
    order = np.argsort(flat, kind="stable")
    return DensityGrid(lo, cell, dims, flat[order], gid[order], means, prec, opac)


def density(grid: DensityGrid, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum of opacity-weighted Gaussians at each point: sum_i o_i exp(-1/2 d_i^T P_i d_i).

    Each Gaussian counts within SUPPORT_SIGMAS Mahalanobis distance (as the rasterizer cuts it).

    Args:
        points: (Q, 3) float64 world points, metres.

    Returns:
        (Q,) float64 density, >= 0 (may exceed 1 where Gaussians overlap).
    """
    out = np.zeros(len(points))
    if len(grid.cell_ids) == 0:
        return out
    for s in range(0, len(points), QUERY_CHUNK):
        p = points[s : s + QUERY_CHUNK]
        c = np.floor((p - grid.origin) / grid.cell).astype(np.int64)
        inside = ((c >= 0) & (c < grid.dims)).all(1)
        qi = np.nonzero(inside)[0]
        if len(qi) == 0:
            continue
        flat = (c[qi, 0] * grid.dims[1] + c[qi, 1]) * grid.dims[2] + c[qi, 2]
        start = np.searchsorted(grid.cell_ids, flat, "left")
        end = np.searchsorted(grid.cell_ids, flat, "right")
        n = end - start
        pq = np.repeat(qi, n)
        pair = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + np.repeat(start, n)
        gi = grid.gauss_ids[pair]
        d = p[pq] - grid.means[gi]
        maha = np.einsum("ni,nij,nj->n", d, grid.precisions[gi], d)
        val = np.where(maha <= SUPPORT_SIGMAS**2, grid.opacities[gi] * np.exp(-0.5 * maha), 0.0)
        out[s : s + len(p)] += np.bincount(pq, weights=val, minlength=len(p))
    return out
