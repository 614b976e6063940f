"""Projection and alpha compositing of 3D Gaussians (EWA splatting, as 3DGS and gsplat do).

Cameras: `repbench.core.camera.Camera` is OpenGL (x right, y up, looking down -z); here it
becomes the OpenCV view matrix gsplat takes (x right, y down, z forward), so that pixel
u = fx x / z + cx, v = fy y / z + cy with pixel centres at (j + 0.5, i + 0.5).

Projection: the 2D covariance is J W Sigma W^T J^T + 0.3 I (the 0.3 px^2 low-pass filter of
3DGS), with the Jacobian's x/z and y/z clamped to 1.3 times the half field of view, the
radius `ceil(3 sqrt(largest eigenvalue))` pixels, Gaussians nearer than 0.01 m culled.

Compositing (the 3DGS rule, which gsplat's CUDA kernels follow): front to back by view depth,
alpha = min(0.99, opacity exp(-1/2 d^T conic d)) over the pixels whose centres lie in the
square of that radius; pairs with alpha < 1/255 are skipped; a pixel stops before the first
Gaussian that would take its transmittance below 1e-4.

Two CPU implementations of that rule, tested to agree: `rasterize` (sorted (pixel, Gaussian)
pairs, segmented log-transmittance sums, an analytic backward; the training path) and
`rasterize_reference` (a plain loop per pixel). `rasterize_autograd` is `rasterize`'s forward
differentiated by autograd, the reference its backward is tested against. On CUDA with gsplat
installed, `render_gsplat` uses gsplat's fused kernels instead.

The pairs are exact boxes per Gaussian (the ellipse's alpha >= 1/255 box inside its radius
square) rather than 3DGS's 16x16 tiles: on ~100-pixel images most Gaussians cover a few
pixels, and a tile list would make every pixel of a tile evaluate every Gaussian touching it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from repbench.core.camera import Camera
from repbench.plugins.gaussian_splats.gaussians import Gaussians, covariances, eval_sh_split

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4
EPS2D = 0.3
NEAR_PLANE = 0.01
#: the OpenGL -> OpenCV camera axes flip (y and z reversed)
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class View:
    """One camera as the rasterizer needs it.

    Attributes:
        viewmat: (4, 4) float32 world -> camera, OpenCV axes. origin: (3,) float32 camera centre.
        fx, fy, cx, cy: pixels. width, height: image size.
    """

    viewmat: torch.Tensor
    origin: torch.Tensor
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def of(cls, camera: Camera, device: torch.device | str = "cpu") -> View:
        w2c = _GL_TO_CV @ np.linalg.inv(camera.c2w)
        return cls(
            torch.tensor(w2c, dtype=torch.float32, device=device),
            torch.tensor(camera.origin, dtype=torch.float32, device=device),
            float(camera.fx),
            float(camera.fy),
            float(camera.cx),
            float(camera.cy),
            int(camera.width),
            int(camera.height),
        )

    @property
    def K(self) -> torch.Tensor:
        """(3, 3) intrinsics."""
        k = [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
        return torch.tensor(k, dtype=torch.float32, device=self.viewmat.device)


@dataclass
class Projected:
    """The Gaussians in one view.

    Attributes:
        means2d: (N, 2) pixels (u, v). conics: (N, 3) inverse 2D covariance (a, b, c):
            the exponent is 1/2 (a dx^2 + c dy^2) + b dx dy. depths: (N,) metres along the
            optical axis. radii: (N,) int64 pixels, 0 where culled. colors: (N, 3).
        opacities: (N,) in (0, 1). extents: (N, 2) float pixels (no grad), the half-sides of
            the box outside which the Gaussian's alpha is below 1/255 (where the pair loop
            may stop looking; it changes no pixel, see `_pairs`).
    """

    means2d: torch.Tensor
    conics: torch.Tensor
    depths: torch.Tensor
    radii: torch.Tensor
    colors: torch.Tensor
    opacities: torch.Tensor
    extents: torch.Tensor


def project(g: Gaussians, view: View, degree: int) -> Projected:
    """Project the Gaussians into `view` (EWA, see the module doc); SH evaluated to `degree`."""
    rot, t = view.viewmat[:3, :3], view.viewmat[:3, 3]
    mc = g.means @ rot.T + t
    cov_c = rot @ covariances(g.log_scales, g.quats) @ rot.T
    tx, ty, tz = mc.unbind(-1)
    # the clamp to the field of view widened by 30 % keeps Gaussians far off-screen from
    # getting huge Jacobians (3DGS, gsplat)
    mx, my = 0.3 * 0.5 * view.width / view.fx, 0.3 * 0.5 * view.height / view.fy
    zs = tz.clamp_min(1e-6)
    cx_ = zs * torch.clamp(tx / zs, -(view.cx / view.fx + mx), (view.width - view.cx) / view.fx + mx)
    cy_ = zs * torch.clamp(ty / zs, -(view.cy / view.fy + my), (view.height - view.cy) / view.fy + my)
    zero = torch.zeros_like(zs)
    jac = torch.stack(
        [view.fx / zs, zero, -view.fx * cx_ / zs**2, zero, view.fy / zs, -view.fy * cy_ / zs**2], -1
    ).reshape(-1, 2, 3)
    cov2 = jac @ cov_c @ jac.transpose(-1, -2) + EPS2D * torch.eye(2, device=mc.device)
    a, b, c = cov2[:, 0, 0], 0.5 * (cov2[:, 0, 1] + cov2[:, 1, 0]), cov2[:, 1, 1]
    det = (a * c - b * b).clamp_min(1e-10)
    conics = torch.stack([c / det, -b / det, a / det], -1)
    u = view.fx * tx / zs + view.cx
    v = view.fy * ty / zs + view.cy
    means2d = torch.stack([u, v], -1)
    with torch.no_grad():
        half = 0.5 * (a + c)
        lam = half + torch.sqrt((half * half - det).clamp_min(0.01))
        radii = torch.ceil(3.0 * torch.sqrt(lam))
        ok = (tz > NEAR_PLANE) & (a * c - b * b > 0)
        ok &= (u + radii > 0) & (u - radii < view.width) & (v + radii > 0) & (v - radii < view.height)
        radii = torch.where(ok, radii, torch.zeros_like(radii)).long()
        opac = torch.sigmoid(g.opacity_logits.detach())
        # alpha >= 1/255 needs exponent <= ln(255 o): an ellipse whose bounding box has these
        # half-sides (none when 255 o <= 1)
        level = 2 * torch.log((opac / ALPHA_MIN).clamp_min(1.0))
        extents = torch.stack([torch.sqrt(level * a.detach()), torch.sqrt(level * c.detach())], -1)
    dirs = torch.nn.functional.normalize(g.means - view.origin, dim=-1)
    colors = (eval_sh_split(degree, g.sh_dc, g.sh_rest, dirs) + 0.5).clamp_min(0.0)
    return Projected(means2d, conics, tz, radii, colors, torch.sigmoid(g.opacity_logits), extents)


@dataclass
class Rendered:
    """One rendered view: rgb (H, W, 3), depth (H, W) metres (expected depth, NaN where the
    opacity is below 0.5), alpha (H, W) accumulated opacity; means2d (N, 2) pixels (its
    `.grad` after backward is densification's view-space gradient); radii (N,) int64.
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    alpha: torch.Tensor
    means2d: torch.Tensor
    radii: torch.Tensor


@torch.no_grad()
def _pairs(
    p: Projected, width: int, height: int, order: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Candidate (gaussian, pixel x, pixel y) int64 triples, Gaussian by Gaussian in `order`
    (an (N,) permutation; default 0..N-1), each Gaussian's pixels row by row.

    A pixel is a candidate of a Gaussian when its centre lies in the Gaussian's radius square
    (the 3DGS support) and in the box of `extents` (outside it alpha < 1/255, so the pair
    would be skipped anyway: the box only saves work).
    """
    r = p.radii.to(p.means2d.dtype)
    ex = torch.minimum(r, p.extents[:, 0])
    ey = torch.minimum(r, p.extents[:, 1])
    u, v = p.means2d[:, 0].detach(), p.means2d[:, 1].detach()
    x0 = torch.ceil(u - ex - 0.5).clamp(0, width - 1).long()
    x1 = torch.floor(u + ex - 0.5).clamp(-1, width - 1).long()
    y0 = torch.ceil(v - ey - 0.5).clamp(0, height - 1).long()
    y1 = torch.floor(v + ey - 0.5).clamp(-1, height - 1).long()
    nx, ny = (x1 - x0 + 1).clamp_min(0), (y1 - y0 + 1).clamp_min(0)
    counts = torch.where(p.radii > 0, nx * ny, torch.zeros_like(nx))
    ids = torch.arange(len(counts), device=counts.device) if order is None else order
    counts = counts.index_select(0, ids)
    keep = counts > 0
    ids, counts = ids[keep], counts[keep]
    slot = torch.repeat_interleave(torch.arange(len(ids), device=counts.device), counts)
    gid = ids.index_select(0, slot)
    starts = torch.cumsum(counts, 0) - counts
    local = (torch.arange(len(gid), device=counts.device) - starts.index_select(0, slot)).double()
    # float64 division is exact here (counts < 2^53) and much faster than int64 division
    w = nx.index_select(0, gid).double()
    row = torch.floor(local / w)
    px = x0.index_select(0, gid) + (local - row * w).long()
    py = y0.index_select(0, gid) + row.long()
    return gid, px, py


def _pair_alpha(feat: torch.Tensor, px: torch.Tensor, py: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Alpha and exponent of pairs from gathered features (u, v, a, b, c, opacity, ...)."""
    dx = px.to(feat.dtype) + 0.5 - feat[:, 0]
    dy = py.to(feat.dtype) + 0.5 - feat[:, 1]
    power = 0.5 * (feat[:, 2] * dx * dx + feat[:, 4] * dy * dy) + feat[:, 3] * dx * dy
    return (feat[:, 5] * torch.exp(-power)).clamp_max(ALPHA_MAX), power


def _sorted_pairs(
    p: Projected, feat: torch.Tensor, width: int, height: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pairs with alpha >= 1/255, sorted by pixel and then by depth (no autograd).

    The pairs are enumerated Gaussian by Gaussian in depth order, so one stable sort by pixel
    leaves each pixel's list front to back (equal depths in index order, as before).

    Returns (gid, px, py, pix) int64, pix = py * width + px non-decreasing.
    """
    with torch.no_grad():
        by_depth = torch.argsort(p.depths.detach(), stable=True)
        gid, px, py = _pairs(p, width, height, by_depth)
        # the 6 columns alpha needs (u, v, a, b, c, opacity), not all 10
        a0, pw0 = _pair_alpha(feat.detach()[:, :6].contiguous().index_select(0, gid), px, py)
        keep = torch.nonzero((a0 >= ALPHA_MIN) & (pw0 >= 0)).squeeze(1)
        gid, px, py = gid.index_select(0, keep), px.index_select(0, keep), py.index_select(0, keep)
        pix = py * width + px
        # int32 keys sort faster; width * height < 2^31 for any image this renders
        order = torch.argsort(pix.int(), stable=True)
        return tuple(t.index_select(0, order) for t in (gid, px, py, pix))  # type: ignore[return-value]


def _scatter_columns(cols: list[torch.Tensor], index: torch.Tensor, n: int) -> torch.Tensor:
    """(len(cols), n): row k is cols[k] (M,) summed at `index` (M,) int64.

    One 1-D index_add per column: on the CPU it is several times faster than one index_add
    of an (M, k) block, which adds row slices one pair at a time.
    """
    out = torch.zeros(len(cols), n, device=index.device, dtype=cols[0].dtype)
    for row, col in zip(out, cols, strict=True):
        row.index_add_(0, index, col)
    return out


class _Composite(torch.autograd.Function):
    """Front-to-back compositing of sorted pairs with an analytic backward.

    forward(feat (N, 10) = (u, v, a, b, c, opacity, depth, r, g, b), gid, px, py, pix (M,)
    int64 sorted by pixel then depth, n_pix) -> (sums (P, 4): weighted (r, g, b, depth) per
    pixel, t_final (P,): transmittance left behind the last live pair).

    With T_k the transmittance in front of pair k of a pixel and w_k = alpha_k T_k, the
    backward is, for the pixel's upstream gradients g (4,) and g_T:
    dL/dalpha_k = T_k g.f_k - (sum_{j>k} w_j g.f_j + g_T T_final) / (1 - alpha_k),
    dL/df_k = w_k g; then through alpha = min(0.99, o exp(-power)) to u, v, a, b, c and o,
    and the pairs' 10 gradient columns summed onto their Gaussians. Pairs past a pixel's stop
    (not live) get none, as in the forward they add nothing. Not twice differentiable.
    """

    @staticmethod
    def forward(
        ctx: Any,
        feat: torch.Tensor,
        gid: torch.Tensor,
        px: torch.Tensor,
        py: torch.Tensor,
        pix: torch.Tensor,
        n_pix: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        f = feat.index_select(0, gid)
        dx = px.to(f.dtype) + 0.5 - f[:, 0]
        dy = py.to(f.dtype) + 0.5 - f[:, 1]
        power = 0.5 * (f[:, 2] * dx * dx + f[:, 4] * dy * dy) + f[:, 3] * dx * dy
        gauss = torch.exp(-power)
        raw = f[:, 5] * gauss
        alpha = raw.clamp_max(ALPHA_MAX)
        log_t = torch.log1p(-alpha.double())
        incl = torch.cumsum(log_t, 0)
        counts = torch.bincount(pix, minlength=n_pix)
        ends = torch.cumsum(counts, 0)
        first = (ends - counts).index_select(0, pix)
        seg_incl = incl - (incl.index_select(0, first) - log_t.index_select(0, first))
        # 3DGS stops a pixel before the Gaussian that would take T below T_MIN; the inclusive
        # transmittance only falls along a segment, so this keeps a prefix of each pixel's list
        live = seg_incl >= math.log(T_MIN)
        t_front = torch.exp(seg_incl - log_t)
        w = (alpha.double() * t_front).float() * live
        sums = _scatter_columns([w * f[:, k] for k in (7, 8, 9, 6)], pix, n_pix).T
        log_final = torch.zeros(n_pix, device=f.device, dtype=torch.float64).index_add_(0, pix, log_t * live)
        t_final = torch.exp(log_final).float()
        ctx.save_for_backward(f, gid, pix, dx, dy, gauss, raw, alpha, t_front.float(), w, live, ends, t_final)
        ctx.n = feat.shape[0]
        return sums, t_final

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g_sums: torch.Tensor, g_t: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        f, gid, pix, dx, dy, gauss, raw, alpha, t_front, w, live, ends, t_final = ctx.saved_tensors
        gp = g_sums.index_select(0, pix)
        gf = (gp * f[:, (7, 8, 9, 6)]).sum(1)
        # the weighted colour behind each pair: a segmented suffix sum (float64: it is a
        # difference of running sums over the whole image)
        cq = torch.cumsum((w * gf).double(), 0)
        behind = (cq.index_select(0, (ends - 1).index_select(0, pix)) - cq).float()
        g_alpha = (t_front * gf - (behind + (g_t * t_final).index_select(0, pix)) / (1 - alpha)) * live
        g_alpha = g_alpha * (raw < ALPHA_MAX)
        g_power = -g_alpha * raw
        a, b, c = f[:, 2], f[:, 3], f[:, 4]
        grads = [
            g_power * -(a * dx + b * dy),
            g_power * -(c * dy + b * dx),
            g_power * 0.5 * dx * dx,
            g_power * dx * dy,
            g_power * 0.5 * dy * dy,
            g_alpha * gauss,
            w * gp[:, 3],
            w * gp[:, 0],
            w * gp[:, 1],
            w * gp[:, 2],
        ]
        g_feat = _scatter_columns(grads, gid, ctx.n).T
        return g_feat, None, None, None, None, None


def _finish(
    p: Projected, sums: torch.Tensor, t_final: torch.Tensor, width: int, height: int, background: torch.Tensor
) -> Rendered:
    rgb = sums[:, :3] + t_final[:, None] * background
    acc = 1.0 - t_final
    dep = sums[:, 3]
    depth = torch.where(acc >= 0.5, dep / acc.clamp_min(1e-10), torch.full_like(dep, math.nan))
    return Rendered(
        rgb.reshape(height, width, 3),
        depth.reshape(height, width),
        acc.reshape(height, width),
        p.means2d,
        p.radii,
    )


def _features(p: Projected) -> torch.Tensor:
    """(N, 10) u, v, a, b, c, opacity, depth, r, g, b: one gather for every pair."""
    return torch.cat([p.means2d, p.conics, p.opacities[:, None], p.depths[:, None], p.colors], 1)


def rasterize(p: Projected, width: int, height: int, background: torch.Tensor) -> Rendered:
    """Composite projected Gaussians (the 3DGS rule of the module doc), differentiably.

    Candidate pairs are filtered (alpha >= 1/255) and sorted by pixel and depth without
    autograd; the transmittance in front of each pair is exp of a segmented cumulative sum of
    log(1 - alpha) (float64, so long segments keep their precision); the backward is
    analytic (`_Composite`), tested against autograd through the same ops
    (`rasterize_autograd`).

    Args:
        p: the projection. width, height: pixels. background: (3,) colour behind everything.
    """
    feat = _features(p)
    gid, px, py, pix = _sorted_pairs(p, feat, width, height)
    sums, t_final = _Composite.apply(feat, gid, px, py, pix, width * height)
    return _finish(p, sums, t_final, width, height, background)


def rasterize_autograd(p: Projected, width: int, height: int, background: torch.Tensor) -> Rendered:
    """`rasterize` differentiated by autograd through its ops (the reference for its
    analytic backward, and the former training path)."""
    dev = p.means2d.device
    feat = _features(p)
    gid, px, py, pix = _sorted_pairs(p, feat, width, height)
    f = feat[gid]
    alpha, _ = _pair_alpha(f, px, py)
    log_t = torch.log1p(-alpha.double())
    incl = torch.cumsum(log_t, 0)
    with torch.no_grad():
        first = torch.searchsorted(pix, pix)
    seg_incl = incl - (incl[first] - log_t[first])
    with torch.no_grad():
        live = seg_incl >= math.log(T_MIN)
    w = (alpha.double() * torch.exp(seg_incl - log_t)).float() * live
    n_pix = width * height
    vals = w[:, None] * torch.cat([f[:, 7:10], f[:, 6:7]], 1)
    sums = torch.zeros(n_pix, 4, device=dev, dtype=vals.dtype).index_add(0, pix, vals)
    log_final = torch.zeros(n_pix, device=dev, dtype=torch.float64).index_add(0, pix, log_t * live)
    return _finish(p, sums, torch.exp(log_final).float(), width, height, background)


@torch.no_grad()
def rasterize_reference(
    p: Projected, width: int, height: int, background: torch.Tensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same compositing as a plain float64 loop over pixels and depth-sorted Gaussians.

    Returns:
        rgb (H, W, 3), depth (H, W) (NaN where opacity < 0.5), alpha (H, W); float64 NumPy.
    """
    uv = p.means2d.double().cpu().numpy()
    con = p.conics.double().cpu().numpy()
    opa = p.opacities.double().cpu().numpy()
    col = p.colors.double().cpu().numpy()
    z = p.depths.double().cpu().numpy()
    radii = p.radii.cpu().numpy()
    bg = background.double().cpu().numpy()
    order = [i for i in np.argsort(z, kind="stable") if radii[i] > 0]
    rgb = np.zeros((height, width, 3))
    depth = np.full((height, width), np.nan)
    alpha_img = np.zeros((height, width))
    for row in range(height):
        for colm in range(width):
            x, y = colm + 0.5, row + 0.5
            t, c, d = 1.0, np.zeros(3), 0.0
            for i in order:
                if abs(x - uv[i, 0]) > radii[i] or abs(y - uv[i, 1]) > radii[i]:
                    continue
                dx, dy = x - uv[i, 0], y - uv[i, 1]
                power = 0.5 * (con[i, 0] * dx * dx + con[i, 2] * dy * dy) + con[i, 1] * dx * dy
                a = min(ALPHA_MAX, opa[i] * math.exp(-power))
                if a < ALPHA_MIN or power < 0:
                    continue
                if t * (1 - a) < T_MIN:
                    break
                c += a * t * col[i]
                d += a * t * z[i]
                t *= 1 - a
            rgb[row, colm] = c + t * bg
            alpha_img[row, colm] = 1 - t
            if 1 - t >= 0.5:
                depth[row, colm] = d / (1 - t)
    return rgb, depth, alpha_img


def render(g: Gaussians, view: View, degree: int, background: torch.Tensor) -> Rendered:
    """Render with the PyTorch rasterizer (any device)."""
    p = project(g, view, degree)
    if p.means2d.requires_grad:
        p.means2d.retain_grad()
    return rasterize(p, view.width, view.height, background)


def gsplat_available() -> bool:
    """Whether gsplat can be imported (its CUDA kernels are compiled on first use)."""
    try:
        import gsplat  # noqa: F401
    except Exception:  # an install without a CUDA toolchain may fail on import
        return False
    return True


def render_gsplat(g: Gaussians, view: View, degree: int, background: torch.Tensor) -> Rendered:
    """Render with gsplat's fused CUDA kernels (`gsplat.rasterization`, RGB + expected depth).

    Same conventions as `render`: OpenCV view matrix, activated scales and opacities, SH
    colour + 0.5 clamped at 0 (gsplat does this itself), the 3DGS compositing rule.
    """
    import gsplat

    colors, alphas, info = gsplat.rasterization(
        means=g.means,
        quats=g.quats,
        scales=torch.exp(g.log_scales),
        opacities=torch.sigmoid(g.opacity_logits),
        colors=g.sh,
        viewmats=view.viewmat[None],
        Ks=view.K[None],
        width=view.width,
        height=view.height,
        sh_degree=degree,
        backgrounds=background[None],
        render_mode="RGB+ED",
        packed=False,
    )
    means2d = info["means2d"]
    if means2d.requires_grad:
        means2d.retain_grad()
    radii = info["radii"][0]
    if radii.dim() == 2:  # gsplat >= 1.5 gives a radius per image axis
        radii = radii.max(-1).values
    acc = alphas[0, ..., 0]
    depth = torch.where(acc >= 0.5, colors[0, ..., 3], torch.full_like(acc, math.nan))
    return Rendered(colors[0, ..., :3], depth, acc, means2d, radii.long())
