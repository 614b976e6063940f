"""Ray marching through the occupancy grid and emission-absorption compositing.

Rays march from where they enter the scene bounds (or `near`) to where they leave (or `far`)
in steps of `step` metres; samples in empty occupancy cells are dropped before the field is
evaluated ("packed" samples), and the kept ones are composited in an (N, K) layout with zeros
elsewhere, so a ray's transmittance is an exact per-ray cumulative sum. The ray parameter t
is depth along the optical axis (`Camera.rays()` scales the directions so).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.plugins._volrend import accumulate
from repbench.plugins.hash_nerf.field import HashField, OccupancyGrid


@dataclass
class Scene:
    """What marching needs, on one device.

    Attributes:
        lo, hi: (3,) bounds, metres (the field sees (x - lo) / (hi - lo) in [0, 1]^3).
        near, far: depth range, metres. background: (3,) colour. step: marching step, metres.
        max_samples: samples per ray at most. grid: the occupancy grid.
    """

    lo: torch.Tensor
    hi: torch.Tensor
    near: float
    far: float
    background: torch.Tensor
    step: float
    max_samples: int
    grid: OccupancyGrid

    def normalise(self, pts: torch.Tensor) -> torch.Tensor:
        """World points (..., 3) to the field's [0, 1]^3."""
        return (pts - self.lo) / (self.hi - self.lo)

    def finer(self, factor: int) -> Scene:
        """The same scene marched in steps `factor` times shorter (and as many more samples)."""
        if factor == 1:
            return self
        return dataclasses.replace(self, step=self.step / factor, max_samples=self.max_samples * factor)


def ray_box(
    o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit t of rays (N, 3) with the box [lo, hi]; exit < entry on a miss."""
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    t0, t1 = (lo - o) * inv, (hi - o) * inv
    return torch.minimum(t0, t1).amax(-1), torch.maximum(t0, t1).amin(-1)


@torch.no_grad()
def march(
    scene: Scene, o: torch.Tensor, d: torch.Tensor, gen: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample depths of rays, their points, and which samples fall in occupied cells.

    Every sample is `scene.step` metres long.

    Args:
        o, d: (N, 3) origins and directions (t = depth). gen: jitter within each step (train),
            or None for step midpoints (render, deterministic).

    Returns:
        t: (N, K) depths. pts: (N, K, 3) world points (computed once: the grid lookup, the
        early-stop pass and the field share them). keep: (N, K) bool.
    """
    a, b = ray_box(o, d, scene.lo, scene.hi)
    a, b = a.clamp(min=scene.near), b.clamp(max=scene.far)
    norm = d.norm(dim=-1)
    step_t = scene.step / norm  # t per marching step
    span = ((b - a) / step_t).clamp_min(0)
    k = int(min(scene.max_samples, math.ceil(float(span.max())) if len(o) else 0))
    if k == 0:
        z = torch.zeros((len(o), 0), device=o.device)
        return z, z[..., None].expand(-1, -1, 3), z.bool()
    ks = torch.arange(k, device=o.device, dtype=torch.float32)
    u = torch.rand((len(o), k), generator=gen).to(o.device) if gen is not None else 0.5
    t = a[:, None] + (ks + u) * step_t[:, None]
    pts = torch.addcmul(o[:, None], d[:, None], t[..., None])
    keep = (t < b[:, None]) & scene.grid.lookup(pts)
    return t, pts, keep


def composite(
    tau: torch.Tensor, rgb: torch.Tensor, t: torch.Tensor, background: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Front-to-back compositing onto `background`.

    Args:
        tau: (N, K) optical thickness sigma * dist of each sample (0 where skipped).
        rgb: (N, K, 3) sample colours. t: (N, K) depths. background: (3,).

    Returns:
        colour (N, 3), expected depth (N,) (undefined where acc = 0), acc (N,) opacity.
    """
    alpha = 1.0 - torch.exp(-tau)
    trans = torch.exp(-(torch.cumsum(tau, -1) - tau))  # exclusive: light reaching the sample
    return accumulate(alpha, trans, rgb, t, background)


def render_rays(
    field: HashField,
    scene: Scene,
    o: torch.Tensor,
    d: torch.Tensor,
    gen: torch.Generator | None,
    bf16: bool,
    early_stop: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Colour (N, 3), depth (N,), opacity (N,) of rays, and the number of field samples.

    `early_stop` > 0 first evaluates the density alone (no gradient) and drops samples whose
    transmittance is below it: they are hidden behind the surface and cannot change the pixel.
    The kept samples' table corners (`HashEncoding.corner_indices`) are looked up once, for
    both passes.
    """
    t, pts, keep = march(scene, o, d, gen)
    n, k = t.shape
    flat = torch.nonzero(keep.reshape(-1)).squeeze(1)
    corners = field.encoding.corner_indices(scene.normalise(pts.reshape(-1, 3)[flat]))
    if early_stop > 0 and flat.numel() > 0:
        with torch.no_grad():
            tau = torch.zeros(n * k, device=o.device)
            tau[flat] = field.density_at(*corners, bf16) * scene.step
            tau = tau.view(n, k)
            # "not below" rather than "above": a NaN transmittance keeps its sample, so a NaN
            # field reaches the loss (divergence) instead of rendering as empty space
            visible = ~(torch.exp(-(torch.cumsum(tau, -1) - tau)) < early_stop)
            sel = torch.nonzero(visible.reshape(-1)[flat]).squeeze(1)
        flat = flat[sel]
        corners = (corners[0][sel], corners[1][sel])
    if flat.numel() == 0:
        bg = scene.background.expand(n, 3)
        return bg.clone(), torch.zeros(n, device=o.device), torch.zeros(n, device=o.device), 0
    rgb_s, sigma = field.forward_at(*corners, bf16)
    tau = torch.zeros(n * k, device=o.device).scatter(0, flat, sigma * scene.step)
    rgb = torch.zeros(n * k, 3, device=o.device).index_copy(0, flat, rgb_s)
    colour, depth, acc = composite(tau.view(n, k), rgb.view(n, k, 3), t, scene.background)
    return colour, depth, acc, int(flat.numel())


@torch.no_grad()
def render_camera(
    field: HashField, scene: Scene, camera: Camera, bf16: bool, chunk: int = 4096, oversample: int = 1
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Full image in chunks of `chunk` rays, step-midpoint samples (deterministic), marched
    in steps `oversample` times shorter than the training's.

    Why finer than training: training's jittered samples fit the field to the continuous
    volume-rendering integral, which midpoints on a finer step approximate more closely than
    midpoints on the training step (+0.33 dB held out at 2 on the default capture,
    docs/neural-training.md).

    Returns:
        rgb (H, W, 3) float32 in [0, 1], the background where empty; depth (H, W) float32
        metres, NaN where the opacity is below 0.5.
    """
    dev = scene.lo.device
    on, dn = camera.rays()
    o_all = torch.from_numpy(on.astype(np.float32)).to(dev)
    d_all = torch.from_numpy(dn.astype(np.float32)).to(dev)
    scene = scene.finer(oversample)
    rgb, depth = [], []
    was = field.training
    field.eval()
    for s in range(0, len(o_all), chunk):
        c, z, acc, _ = render_rays(field, scene, o_all[s : s + chunk], d_all[s : s + chunk], None, bf16)
        rgb.append(c)
        depth.append(torch.where(acc >= 0.5, z, torch.full_like(z, math.nan)))
    field.train(was)
    img = torch.cat(rgb).clamp(0, 1).reshape(camera.height, camera.width, 3)
    dep = torch.cat(depth).reshape(camera.height, camera.width)
    return img.cpu().numpy().astype(np.float32), dep.cpu().numpy().astype(np.float32)
