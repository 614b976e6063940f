"""The two trainers: the paper's reference protocol and the default fast one.

Both train the same `TinyNeRF` with Adam on the photometric MSE against
`captures.target_rgb(i)` (object pixels, background elsewhere), composited on the known
background colour.

- `reference`: the original protocol plainly. Each step is one whole train image, `S`
  stratified samples between near and far on every ray, constant learning rate, fp32, no
  gradient clipping, no hull.
- `fast`: the same network. Rays are drawn at random from all train pixels that meet the
  visual hull (the others see the background and need no network); samples lie only inside
  the hull interval of each ray and samples in carved voxels get zero density; small ray
  batches that stay in cache; bf16 autocast where the CPU has bf16 instructions; a
  learning-rate warm-up, an exponential decay and gradient-norm clipping.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.plugins import _neural as N
from repbench.plugins._carving import dilate_masks
from repbench.plugins._neural import loss_psnr
from repbench.plugins.tiny_nerf import rays as R
from repbench.plugins.tiny_nerf.model import TinyNeRF
from repbench.plugins.tiny_nerf.volrend import composite


@dataclass
class Scene:
    """What the network needs to know about the scene, all on `device`.

    Attributes:
        centre, half: points are normalised as (x - centre) / half (half = largest half-extent).
        lo, hi: (3,) bounds. near, far: sampling range (t = depth). background: (3,) colour.
        grid: (R, R, R) bool visual hull, or None (reference mode: sample everywhere).
    """

    centre: torch.Tensor
    half: float
    lo: torch.Tensor
    hi: torch.Tensor
    near: float
    far: float
    background: torch.Tensor
    grid: torch.Tensor | None

    def in_grid(self, pts: torch.Tensor) -> torch.Tensor:
        """(...,) bool: inside the hull (all True without a grid)."""
        if self.grid is None:
            return torch.ones(pts.shape[:-1], dtype=torch.bool, device=pts.device)
        return R.hull_lookup(self.grid, self.lo, self.hi, pts)


@dataclass
class History(N.PsnrHistory):
    """Training log: one entry per logged step (step, seconds, loss, psnr) and the verdict."""

    def log(self, step: int, seconds: float, loss: float) -> None:
        """Append one entry; its PSNR is the loss's (NaN for a non-finite loss)."""
        self.log_loss(step, seconds, loss)


@dataclass
class TrainConfig:
    """Trainer settings (see `TinyNeRFMap.Params` for their meaning)."""

    mode: str
    lr: float
    seed: int
    iterations: int
    rays_per_batch: int
    samples_per_ray: int
    bf16: bool
    warmup_steps: int = 0
    lr_final: float = 1.0
    grad_clip: float = 0.0
    log_every: int = 25
    chunk_points: int = 1 << 62
    max_seconds: float | None = None
    progress: bool = True


# callback(step, train_seconds, model) -> True to stop; its own time is not counted
Callback = Callable[[int, float, TinyNeRF], bool]


def autocast(device: torch.device, bf16: bool) -> contextlib.AbstractContextManager[object]:
    """bf16 autocast on `device` when `bf16`, else nothing."""
    return torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


def sample_depths(
    scene: Scene, o: torch.Tensor, d: torch.Tensor, samples: int, gen: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample depths for rays: inside the hull interval with a grid, else near..far.

    Returns:
        t, dt: (N, S). hit: (N,) bool, False for rays that miss the hull (not to be evaluated).
    """
    if scene.grid is None:
        t, dt = R.stratified_near_far(o.shape[0], scene.near, scene.far, samples, gen, o.device)
        return t, dt, torch.ones(o.shape[0], dtype=torch.bool, device=o.device)
    t0, t1, hit = R.hull_intervals(o, d, scene.near, scene.far, scene.grid, scene.lo, scene.hi)
    t, dt = R.stratified_interval(t0, t1, samples, gen)
    return t, dt, hit


def render_batch(
    model: TinyNeRF,
    scene: Scene,
    o: torch.Tensor,
    d: torch.Tensor,
    t: torch.Tensor,
    dt: torch.Tensor,
    bf16: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Colour (N, 3), depth (N,) and opacity (N,) of rays with given sample depths."""
    pts = o[:, None] + d[:, None] * t[..., None]
    with autocast(o.device, bf16):
        rgb, sigma = model((pts - scene.centre) / scene.half)
    sigma = sigma.float()
    if scene.grid is not None:
        sigma = sigma * scene.in_grid(pts)  # carved space is empty by construction
    dist = dt * d.norm(dim=-1, keepdim=True)
    return composite(rgb.float(), sigma, t, dist, scene.background)


@torch.inference_mode()
def render_camera(
    model: TinyNeRF, scene: Scene, camera: Camera, samples: int, bf16: bool, chunk: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    """Full image in chunks of `chunk` rays, bin-midpoint samples (deterministic).

    Returns:
        rgb (H, W, 3) float32 in [0, 1]; depth (H, W) float32, NaN where opacity < 0.5.
    """
    dev = scene.centre.device
    on, dn = R.camera_rays(camera)
    o_all, d_all = torch.from_numpy(on).to(dev), torch.from_numpy(dn).to(dev)
    n = o_all.shape[0]
    rgb = scene.background.expand(n, 3).clone()
    depth = torch.full((n,), math.nan, device=dev)
    was = model.training
    model.eval()
    for s in range(0, n, chunk):
        o, d = o_all[s : s + chunk], d_all[s : s + chunk]
        t, dt, hit = sample_depths(scene, o, d, samples, None)
        if not bool(hit.any()):
            continue
        idx = torch.nonzero(hit).squeeze(1)
        c, z, acc = render_batch(model, scene, o[idx], d[idx], t[idx], dt[idx], bf16)
        rgb[s + idx] = c
        depth[s + idx] = torch.where(acc >= 0.5, z, torch.full_like(z, math.nan))
    model.train(was)
    img = rgb.clamp(0, 1).reshape(camera.height, camera.width, 3).cpu().numpy().astype(np.float32)
    return img, depth.reshape(camera.height, camera.width).cpu().numpy().astype(np.float32)


def _train_pixels(captures: CaptureSet, dev: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(N*H*W, 3) origins, directions and target colours of every train pixel."""
    os_, ds, cs = [], [], []
    for i, cam in enumerate(captures.cameras):
        o, d = R.camera_rays(cam)
        os_.append(o)
        ds.append(d)
        cs.append(captures.target_rgb(i).reshape(-1, 3))
    cat = lambda xs: torch.from_numpy(np.concatenate(xs)).to(dev)  # noqa: E731
    return cat(os_), cat(ds), cat(cs)


def _lr_factor(step: int, cfg: TrainConfig) -> float:
    """The learning-rate factor of `step` (`repbench.plugins._neural.lr_factor`)."""
    return N.lr_factor(step, cfg.iterations, cfg.warmup_steps, cfg.lr_final)


def _reference_batches(
    captures: CaptureSet, scene: Scene, cfg: TrainConfig, gen: torch.Generator
) -> Iterator[tuple[torch.Tensor, ...]]:
    dev = scene.centre.device
    o_all, d_all, c_all = _train_pixels(captures, dev)
    hw = captures.image_size[0] * captures.image_size[1]
    n_img = captures.num_views
    while True:
        i = int(torch.randint(n_img, (1,), generator=gen))
        sl = slice(i * hw, (i + 1) * hw)
        o, d = o_all[sl], d_all[sl]
        t, dt, _ = sample_depths(scene, o, d, cfg.samples_per_ray, gen)
        yield o, d, t, dt, c_all[sl]


def _fast_batches(
    captures: CaptureSet, scene: Scene, cfg: TrainConfig, gen: torch.Generator
) -> Iterator[tuple[torch.Tensor, ...]]:
    dev = scene.centre.device
    o_all, d_all, c_all = _train_pixels(captures, dev)
    if scene.grid is None:  # the no-hull lever: random rays from every pixel, near..far
        while True:
            idx = torch.randint(o_all.shape[0], (cfg.rays_per_batch,), generator=gen).to(dev)
            t, dt = R.stratified_near_far(len(idx), scene.near, scene.far, cfg.samples_per_ray, gen, dev)
            yield o_all[idx], d_all[idx], t, dt, c_all[idx]
    # a ray through a pixel far from its view's mask cannot meet the hull (that view carved
    # it), so only pixels within 2 px of the mask are probed: a 4x cheaper setup
    near_mask = torch.from_numpy(dilate_masks(captures.mask, 2).reshape(-1)).to(dev)
    cand = torch.nonzero(near_mask).squeeze(1)
    o_all, d_all, c_all = o_all[cand], d_all[cand], c_all[cand]
    t0, t1, hit = R.hull_intervals(o_all, d_all, scene.near, scene.far, scene.grid, scene.lo, scene.hi)
    keep = torch.nonzero(hit).squeeze(1)
    if keep.numel() == 0:  # nothing in the hull: train on everything (a degenerate capture)
        keep = torch.arange(o_all.shape[0], device=dev)
    o_all, d_all, c_all, t0, t1 = o_all[keep], d_all[keep], c_all[keep], t0[keep], t1[keep]
    n = o_all.shape[0]
    while True:
        idx = torch.randint(n, (cfg.rays_per_batch,), generator=gen).to(dev)
        t, dt = R.stratified_interval(t0[idx], t1[idx], cfg.samples_per_ray, gen)
        yield o_all[idx], d_all[idx], t, dt, c_all[idx]


def train(
    model: TinyNeRF, captures: CaptureSet, scene: Scene, cfg: TrainConfig, callback: Callback | None = None
) -> History:
    """Train `model` in place on the train split `captures`; returns the history.

    Stops early on a non-finite loss (status "diverged"), when `callback` returns True, or
    once `cfg.max_seconds` of training time (callback time excluded) have passed.
    """
    gen = torch.Generator().manual_seed(cfg.seed)
    batches = (
        _reference_batches(captures, scene, cfg, gen)
        if cfg.mode == "reference"
        else _fast_batches(captures, scene, cfg, gen)
    )
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    hist = History()
    model.train()
    N.train_loop(
        hist,
        cfg.iterations,
        lambda step: _step(model, scene, opt, batches, step, cfg),
        hist.log,
        log_every=cfg.log_every,
        max_seconds=cfg.max_seconds,
        report=lambda _, lv: {"loss": lv, "psnr": loss_psnr(lv)},
        callback=None if callback is None else lambda step, s: callback(step, s, model),
        bar=f"tiny_nerf[{cfg.mode}]" if cfg.progress else None,
        postfix=lambda lv: {"loss": f"{lv:.4f}", "psnr": f"{hist.psnr[-1]:.2f}"},
    )
    return hist


def _step(
    model: TinyNeRF,
    scene: Scene,
    opt: torch.optim.Optimizer,
    batches: Iterator[tuple[torch.Tensor, ...]],
    step: int,
    cfg: TrainConfig,
) -> float:
    """One optimiser step (learning rate, next batch, chunked forward/backward, clip, Adam); the loss.

    Forward/backward run in chunks of ~chunk_points samples with the gradients accumulated:
    the same step as one big batch, but the activations stay in cache.
    """
    for g in opt.param_groups:
        g["lr"] = cfg.lr * _lr_factor(step, cfg)
    o, d, t, dt, target = next(batches)
    opt.zero_grad(set_to_none=True)
    n = o.shape[0]
    per = max(1, cfg.chunk_points // t.shape[1])
    loss_sum = torch.zeros(())
    for s in range(0, n, per):
        sl = slice(s, s + per)
        colour, _, _ = render_batch(model, scene, o[sl], d[sl], t[sl], dt[sl], cfg.bf16)
        part = torch.sum((colour - target[sl]) ** 2) / (3 * n)
        part.backward()
        loss_sum += part.detach()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt.step()
    return float(loss_sum.detach())
