"""Online training: Gaussians seeded and fitted frame by frame (SplaTAM's mapping, simplified).

Each integrated frame:
1. seeds new Gaussians where the map is empty: the current splats are rendered from the
   frame's camera, and pixels whose accumulated opacity (the silhouette) is below
   `SILHOUETTE` and whose depth is finite and inside the bounds are unprojected, up to
   `seed_points` of them drawn at random (seeded), within the `max_gaussians` budget. Each
   new Gaussian is isotropic with a radius of its pixel's footprint (depth / fx) times the
   spacing of the drawn pixels, opacity `SEED_OPACITY` and the pixel's colour (SplaTAM:
   silhouette < 0.5, radius depth / focal, opacity 0.5);
2. enters a `KeyframeBuffer` (every k-th frame plus the latest, capped, thinned evenly) as
   its camera and photometric target;
3. then `steps_per_frame` Adam steps run, each on one buffered view: the latest frame with
   probability `recent_fraction`, else a keyframe drawn uniformly (SplaTAM maps on the
   current frame and keyframes; recent frames favoured as iSDF does).

Where the map is not empty but wrong, the batch recipe's clone and split grow it: every
`REFINE_EVERY` steps (3DGS's 100), when `densify` is on, a Gaussian whose mean view-space
gradient is over `grow_grad2d` is cloned or split (`train.refine`, within the budget; no
opacity reset, which would blank the map a robot is using). Gaussians whose opacity falls
below `prune_opacity` are pruned at each frame, before seeding, and at each refinement. Learning rates are the batch
recipe's, the position rate decaying on the batch schedule and held at its final value past
`iterations`; one more SH band every 1/30 of `iterations` steps, as in the batch schedule.
The scene scale (3DGS's camera extent, which scales the position learning rate) is half the
bounds' diagonal: the cameras are not known in advance.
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
from repbench.plugins.gaussian_splats import raster
from repbench.plugins.gaussian_splats import train as T
from repbench.plugins.gaussian_splats.gaussians import SH_C0, Gaussians, sh_bases

#: pixels whose rendered opacity is below this are empty map: new Gaussians go there
SILHOUETTE = 0.5
#: the opacity of a seeded Gaussian (SplaTAM's)
SEED_OPACITY = 0.5
#: steps between clone/split rounds (3DGS's interval)
REFINE_EVERY = 100


@dataclass(frozen=True)
class BufferedView:
    """One buffered frame: its camera, rasterizer view and (H, W, 3) float32 target."""

    camera: Camera
    view: raster.View
    target: torch.Tensor

    @property
    def nbytes(self) -> int:
        return int(self.target.numel() * 4)


@dataclass
class OnlineConfig:
    """The online trainer's settings (see `GaussianSplatsParams`' online_* fields)."""

    steps_per_frame: int
    recent_fraction: float
    keyframe_every: int
    keyframes: int
    seed_points: int


def _empty(degree: int, device: torch.device) -> Gaussians:
    k = sh_bases(degree)
    z = lambda *s: torch.zeros(*s, device=device)  # noqa: E731
    return Gaussians(z(0, 3), z(0, 3), z(0, 4), z(0), z(0, 1, 3), z(0, k - 1, 3))


class OnlineTrainer:
    """Seeds and trains Gaussians on the frames given to `add` (module doc).

    Args:
        cfg: the batch trainer's settings. online: the per-frame budget, the buffer's policy
            and the seeding cap. bounds: (lo, hi) metres. background: (3,) colour.
        device: where the Gaussians live.
    """

    def __init__(
        self,
        cfg: T.TrainConfig,
        online: OnlineConfig,
        bounds: tuple[np.ndarray, np.ndarray],
        background: torch.Tensor,
        device: torch.device,
    ) -> None:
        self.cfg, self.online, self.background, self.device = cfg, online, background, device
        self.lo, self.hi = (np.asarray(b, np.float64) for b in bounds)
        self.scale = float(np.linalg.norm(self.hi - self.lo)) / 2 or 1.0
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.g = T.make_params(_empty(cfg.sh_degree, device))
        self.opt = T.make_optimizer(self.g, cfg, self.scale)
        self.buffer: N.KeyframeBuffer[BufferedView] = N.KeyframeBuffer(
            online.keyframe_every, online.keyframes
        )
        self.sched = T.Schedule.scaled(cfg.iterations)
        self.stats = T.GradStats.zeros(0, device)
        self.history = T.History()
        self.steps = 0
        self.train_s = 0.0

    def add(self, frame: Frame) -> None:
        """Prune, seed from `frame`'s depth where the map is empty, buffer it, run the steps."""
        t0 = time.perf_counter()
        view = raster.View.of(frame.camera, self.device)
        bg = self.background.cpu().numpy()
        target = torch.from_numpy(N.frame_target(frame.rgb, frame.mask, bg)).to(self.device)
        self._prune()
        self._seed(frame, view)
        self.buffer.add(BufferedView(frame.camera, view, target))
        self.train_s += time.perf_counter() - t0
        self.run(self.online.steps_per_frame)

    def gaussians(self) -> Gaussians:
        """The current Gaussians, detached, on the CPU."""
        return Gaussians(**{k: v.detach().cpu().clone() for k, v in self.g.tensors().items()})

    def cameras(self) -> list[Camera]:
        """The buffered frames' cameras (keyframes, then the latest)."""
        return [b.camera for b in self.buffer.items()]

    def _degree(self) -> int:
        return min(self.cfg.sh_degree, self.steps // self.sched.sh_every)

    @torch.no_grad()
    def _prune(self) -> None:
        if len(self.g) == 0:
            return
        keep = torch.sigmoid(self.g.opacity_logits) >= self.cfg.prune_opacity
        if not bool(keep.all()):
            empty = {k: v.detach()[:0] for k, v in self.g.tensors().items()}
            self.g = T.edit_rows(self.opt, self.g, torch.nonzero(keep).squeeze(1), empty)
            self.stats = T.GradStats.zeros(len(self.g), self.device)

    @torch.no_grad()
    def _seed(self, frame: Frame, view: raster.View) -> None:
        """New Gaussians at the frame's depth points that no splat covers yet (module doc)."""
        room = self.cfg.max_gaussians - len(self.g)
        if room <= 0:
            return
        cam = frame.camera
        pts, valid = cam.unproject(frame.depth)
        if len(pts) == 0:
            return
        if len(self.g):
            acc = T.render_view(self.g, view, self._degree(), self.background, self.cfg.backend).alpha
            empty = (acc.cpu().numpy() < SILHOUETTE)[valid]
        else:
            empty = np.ones(len(pts), bool)
        inside = ((pts >= self.lo) & (pts <= self.hi)).all(1) & empty
        cand = np.nonzero(inside)[0]
        if len(cand) == 0:
            return
        n = min(len(cand), room, self.online.seed_points)
        pick = np.sort(self.rng.choice(cand, size=n, replace=False))
        p = pts[pick]
        cols = frame.rgb[valid][pick].astype(np.float32) / 255.0
        z = frame.depth[valid][pick].astype(np.float64)
        # the drawn pixels are sqrt(candidates / drawn) pixels apart: the radius covers that gap
        radius = np.clip(z / cam.fx * math.sqrt(len(cand) / n), 1e-4, None)
        k = sh_bases(self.cfg.sh_degree)
        logit = math.log(SEED_OPACITY / (1 - SEED_OPACITY))
        dev = self.device
        new = {
            "means": torch.from_numpy(p.astype(np.float32)).to(dev),
            "log_scales": torch.from_numpy(np.log(radius).astype(np.float32))[:, None].repeat(1, 3).to(dev),
            "quats": torch.tensor([[1.0, 0.0, 0.0, 0.0]], device=dev).repeat(n, 1),
            "opacity_logits": torch.full((n,), logit, device=dev),
            "sh_dc": torch.from_numpy((cols - 0.5) / SH_C0)[:, None, :].to(dev),
            "sh_rest": torch.zeros(n, k - 1, 3, device=dev),
        }
        old = len(self.g)
        self.g = T.edit_rows(self.opt, self.g, torch.arange(old, device=dev), new)
        # the new rows start with no gradient history; the old rows keep theirs
        grad, cnt = self.stats.grad, self.stats.count
        self.stats = T.GradStats(
            torch.cat([grad, torch.zeros(n, device=dev)]), torch.cat([cnt, torch.zeros(n, device=dev)])
        )

    def _pick(self) -> BufferedView:
        """The latest frame with probability `recent_fraction`, else a keyframe drawn uniformly."""
        latest = self.buffer.latest
        assert latest is not None
        keys = self.buffer.keyframes
        if not keys or float(torch.rand((), generator=self.gen)) < self.online.recent_fraction:
            return latest
        return keys[int(torch.randint(len(keys), (), generator=self.gen))]

    def run(self, steps: int) -> None:
        """`steps` Adam steps on buffered views (none before a frame or without Gaussians)."""
        cfg = self.cfg
        if self.buffer.latest is None or len(self.g) == 0:
            return
        for _ in range(steps):
            t0 = time.perf_counter()
            self.steps += 1
            i = self.steps
            frac = min(1.0, (i - 1) / max(1, cfg.iterations - 1))
            self.opt.param_groups[0]["lr"] = (
                cfg.lr_means * self.scale * (cfg.lr_means_final / cfg.lr_means) ** frac
            )
            b = self._pick()
            out = T.render_view(self.g, b.view, self._degree(), self.background, cfg.backend)
            loss = T.photometric_loss(out.rgb, b.target, cfg.ssim_lambda)
            loss.backward()
            lv = float(loss.detach())
            if math.isfinite(lv):  # no step on a NaN gradient
                if cfg.densify:
                    self.stats.add(out, b.view.width, b.view.height)
                self.opt.step()
            self.opt.zero_grad(set_to_none=True)
            if cfg.densify and i % REFINE_EVERY == 0:
                self.g = T.refine(self.opt, self.g, self.stats, cfg, self.scale, False, self.gen)
                self.stats = T.GradStats.zeros(len(self.g), self.device)
            self.train_s += time.perf_counter() - t0
            if i % cfg.log_every == 0 or not math.isfinite(lv):
                self.history.log(i, self.train_s, lv, len(self.g))
            if not math.isfinite(lv):
                self.history.status = "diverged"
                return
