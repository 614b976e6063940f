"""Online training: the field learns frame by frame from a bounded keyframe buffer (iSDF's way).

Each integrated frame becomes a ray set (the pixels whose ray meets the bounds within
near..far, their target colours) in a `KeyframeBuffer` (every k-th frame plus the latest,
capped, thinned evenly when full), its view frustum marks occupancy cells as observed, and
then a fixed number of Adam steps run. A step draws `recent_fraction` of its rays from the
latest frame and the rest uniformly from every ray of the buffer (the latest frame included):
the newest view is what the field knows least, and the uniform part keeps the older views
from being forgotten (iSDF samples the latest frame and a few keyframes each step; a share
of the rays is the same rule for a ray-batch trainer).

The learning rate is the batch schedule's (`train.lr_factor`: warm-up, then an exponential
decay reaching `lr_final` at `iterations` steps), held at `lr_final` past `iterations`: an
online mapper does not know how many steps it will get. The occupancy grid is refreshed on
the batch trainer's step rule, except that the updates visit every cell only during the
first `OCC_WARMUP` steps (at most `occ_warmup`), and that cells no frame has looked at stay
occupied (`OccupancyGrid.unknown`), so a later frame can still put matter there.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from repbench.core.camera import Camera
from repbench.core.incremental import Frame
from repbench.plugins import _neural as N
from repbench.plugins.hash_nerf import train as T
from repbench.plugins.hash_nerf.field import HashField
from repbench.plugins.hash_nerf.render import Scene, ray_box, render_rays

#: steps during which a grid update visits every cell (the batch default is 64): a full update
#: costs about 0.35 CPU s on 48^3 cells, a quarter one 0.09, and a mapper on a per-frame budget
#: spends those seconds on steps instead (on the mobile path at 10 Hz: 140 steps by the last
#: frame and 25.9 dB against about 100 and 23.4-26.8 dB with 64; benchmarks/neural_online.py)
OCC_WARMUP = 16


@dataclass(frozen=True)
class FrameRays:
    """One buffered frame: its camera and the rays of it that meet the bounds.

    Attributes:
        camera: the frame's camera. dirs: (R, 3) float32 directions (t = depth).
        colours: (R, 3) float32 targets in [0, 1]. origin: (3,) float32 camera centre.
    """

    camera: Camera
    origin: torch.Tensor
    dirs: torch.Tensor
    colours: torch.Tensor

    @property
    def nbytes(self) -> int:
        return int(self.dirs.numel() * 4 + self.colours.numel() * 4 + 12)


def frame_rays(frame: Frame, scene: Scene, background: np.ndarray) -> FrameRays:
    """The rays of `frame` that meet the scene bounds within near..far (all of them if none
    does: then every ray shows the background, still a constraint)."""
    dev = scene.lo.device
    o, d = frame.camera.rays()
    target = N.frame_target(frame.rgb, frame.mask, background).reshape(-1, 3)
    d_t = torch.from_numpy(d.astype(np.float32)).to(dev)
    c_t = torch.from_numpy(target).to(dev)
    o_t = torch.from_numpy(o[0].astype(np.float32)).to(dev)
    a, b = ray_box(o_t.expand_as(d_t), d_t, scene.lo, scene.hi)
    hit = torch.nonzero(torch.minimum(b, torch.tensor(scene.far)) > torch.clamp(a, min=scene.near)).squeeze(1)
    if hit.numel() > 0:
        d_t, c_t = d_t[hit].contiguous(), c_t[hit].contiguous()
    return FrameRays(frame.camera, o_t, d_t, c_t)


def frustum_cells(camera: Camera, centres: np.ndarray, near: float, far: float) -> torch.Tensor:
    """(R^3,) bool: the cells whose centre (R^3, 3) metres projects into `camera`'s image at a
    depth within near..far (what this frame can say anything about)."""
    uv, z = camera.project(centres)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    return torch.from_numpy(inside & (z >= near) & (z <= far))


@dataclass
class OnlineConfig:
    """The online trainer's settings (see `HashNeRFParams`' online_* fields)."""

    steps_per_frame: int
    rays_per_batch: int
    recent_fraction: float
    keyframe_every: int
    keyframes: int


class OnlineTrainer:
    """Trains `field` and `scene.grid` in place on the frames given to `add` (module doc).

    Args:
        field, scene: the map being grown (its grid's `unknown` cells are set here).
        cfg: the batch trainer's settings (learning rate, schedule, grid rule, seed).
        online: the per-frame budget and the buffer's policy.
    """

    def __init__(self, field: HashField, scene: Scene, cfg: T.TrainConfig, online: OnlineConfig) -> None:
        self.field, self.scene, self.cfg, self.online = field, scene, cfg, online
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.opt = T.optimizer(field, cfg)
        self.buffer: N.KeyframeBuffer[FrameRays] = N.KeyframeBuffer(online.keyframe_every, online.keyframes)
        self.history = T.History()
        self.steps = 0
        self.train_s = 0.0
        grid = scene.grid
        grid.unknown = torch.ones((grid.res,) * 3, dtype=torch.bool, device=scene.lo.device)
        self._centres = grid.centres().cpu().numpy().astype(np.float64)
        self._pool: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def add(self, frame: Frame, background: np.ndarray) -> None:
        """Buffer `frame`, mark what it sees as observed and run `steps_per_frame` steps."""
        self.buffer.add(frame_rays(frame, self.scene, background))
        self.scene.grid.observe(frustum_cells(frame.camera, self._centres, self.scene.near, self.scene.far))
        self._pool = None
        self.run(self.online.steps_per_frame)

    def cameras(self) -> list[Camera]:
        """The buffered frames' cameras (keyframes, then the latest), for `surface_points`."""
        return [f.camera for f in self.buffer.items()]

    def buffer_bytes(self) -> int:
        """Bytes the buffer's rays hold (bounded by the keyframe cap)."""
        return sum(f.nbytes for f in self.buffer.items())

    def _rays(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every buffered ray: (R, 3) origins, directions, colours (rebuilt when the buffer changes)."""
        if self._pool is None:
            items = self.buffer.items()
            o = torch.cat([f.origin.expand(len(f.dirs), 3) for f in items])
            self._pool = (o, torch.cat([f.dirs for f in items]), torch.cat([f.colours for f in items]))
        return self._pool

    def _batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step's rays: `recent_fraction` of them from the latest frame, the rest from the pool."""
        n = self.online.rays_per_batch
        latest = self.buffer.latest
        assert latest is not None
        n_new = round(n * self.online.recent_fraction)
        o_all, d_all, c_all = self._rays()
        i_all = torch.randint(len(d_all), (n - n_new,), generator=self.gen).to(d_all.device)
        i_new = torch.randint(len(latest.dirs), (n_new,), generator=self.gen).to(d_all.device)
        o = torch.cat([latest.origin.expand(n_new, 3), o_all[i_all]])
        return (
            o,
            torch.cat([latest.dirs[i_new], d_all[i_all]]),
            torch.cat([latest.colours[i_new], c_all[i_all]]),
        )

    def run(self, steps: int) -> None:
        """`steps` Adam steps on the buffer (none before the first frame)."""
        if self.buffer.latest is None:
            return
        cfg = self.cfg
        self.field.train()
        for _ in range(steps):
            t0 = time.perf_counter()
            self.steps += 1
            i = self.steps
            if i % cfg.occ_every == 0:
                full = i <= min(cfg.occ_warmup, OCC_WARMUP)
                self.scene.grid.update(self.field, self.gen, 1.0 if full else 0.25)
            factor = T.lr_factor(min(i, cfg.iterations), cfg)
            for g in self.opt.param_groups:
                g["lr"] = cfg.lr * factor
            o, d, c = self._batch()
            colour, _, _, samples = render_rays(
                self.field, self.scene, o, d, self.gen, cfg.bf16, cfg.early_stop
            )
            loss = torch.mean((colour - c) ** 2)
            self.opt.zero_grad(set_to_none=True)
            if loss.requires_grad:  # no sample at all (an empty grid): nothing to step
                loss.backward()
                self.opt.step()
            lv = float(loss.detach())
            self.train_s += time.perf_counter() - t0
            if i % cfg.log_every == 0 or not math.isfinite(lv):
                self.history.log(i, self.train_s, lv, samples)
            if not math.isfinite(lv):
                self.history.status = "diverged"
                return
