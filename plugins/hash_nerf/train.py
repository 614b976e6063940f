"""The trainer: Adam on random ray batches, the occupancy grid refreshed from the field.

Every step draws `rays_per_batch` rays at random from the train pixels whose ray meets the
scene bounds (a ray that misses the box sees only the background: nothing to learn), marches
them through the occupancy grid with jittered steps, and fits the photometric MSE against
`captures.target_rgb(i)` composited on the known background. The grid starts all occupied
and is refreshed every `occ_every` steps: all cells during the first `occ_warmup` steps,
then a random quarter.
Learning rate: a linear warm-up, then an exponential decay to `lr_final` of the peak.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from repbench.core.captures import CaptureSet
from repbench.plugins import _neural as N
from repbench.plugins.hash_nerf.field import HashField
from repbench.plugins.hash_nerf.render import Scene, ray_box, render_rays

#: Adam's betas and epsilon as Instant-NGP sets them (a tiny eps: hash entries get rare updates)
BETAS = (0.9, 0.99)
EPS = 1e-15

# callback(step, train_seconds, field) -> True to stop; its own time is not counted
Callback = Callable[[int, float, HashField], bool]


@dataclass
class TrainConfig:
    """Trainer settings (see `HashNeRFParams` for their meaning)."""

    lr: float
    seed: int
    iterations: int
    rays_per_batch: int
    bf16: bool
    warmup_steps: int = 50
    lr_final: float = 0.03
    weight_decay: float = 1e-6
    occ_every: int = 16
    occ_warmup: int = 256
    early_stop: float = 1e-3
    log_every: int = 25
    max_seconds: float | None = None
    progress: bool = True


@dataclass
class History(N.PsnrHistory):
    """Training log: one entry per logged step (step, seconds, loss, psnr, field samples) and
    the verdict."""

    samples: list[int] = field(default_factory=list)

    def log(self, step: int, seconds: float, loss: float, samples: int) -> None:
        self.log_loss(step, seconds, loss)
        self.samples.append(samples)


def train_rays(captures: CaptureSet, scene: Scene) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(R, 3) origins, directions and target colours of the train pixels whose ray meets the bounds."""
    os_, ds, cs = [], [], []
    for i, cam in enumerate(captures.cameras):
        o, d = cam.rays()
        os_.append(o.astype(np.float32))
        ds.append(d.astype(np.float32))
        cs.append(captures.target_rgb(i).reshape(-1, 3))
    dev = scene.lo.device
    o_all, d_all, c_all = (torch.from_numpy(np.concatenate(x)).to(dev) for x in (os_, ds, cs))
    a, b = ray_box(o_all, d_all, scene.lo, scene.hi)
    hit = torch.nonzero(torch.minimum(b, torch.tensor(scene.far)) > torch.clamp(a, min=scene.near)).squeeze(1)
    if hit.numel() == 0:  # a degenerate capture: keep every ray (each shows the background)
        return o_all, d_all, c_all
    return o_all[hit], d_all[hit], c_all[hit]


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """The learning-rate factor of `step` (`repbench.plugins._neural.lr_factor`)."""
    return N.lr_factor(step, cfg.iterations, cfg.warmup_steps, cfg.lr_final)


def optimizer(model: HashField, cfg: TrainConfig) -> torch.optim.Adam:
    # weight decay on the MLPs only: decaying hash entries would erase rarely visited cells
    groups = [
        {"params": [model.encoding.table], "weight_decay": 0.0},
        {"params": model.mlp_parameters(), "weight_decay": cfg.weight_decay},
    ]
    # fused: one pass over the table's entries (measured 5.5 ms against foreach's 15 ms for
    # 4M entries on the 2-core Xeon, one thread); the same update rule. torch < 2.4 has no
    # fused Adam on the CPU (pyproject allows torch 2.2): foreach there.
    try:
        return torch.optim.Adam(groups, lr=cfg.lr, betas=BETAS, eps=EPS, fused=True)
    except (RuntimeError, ValueError):
        return torch.optim.Adam(groups, lr=cfg.lr, betas=BETAS, eps=EPS, foreach=True)


def train(
    model: HashField, captures: CaptureSet, scene: Scene, cfg: TrainConfig, callback: Callback | None = None
) -> History:
    """Train `model` (and `scene.grid`) in place on the train split `captures`.

    Stops early on a non-finite loss (status "diverged"), when `callback` returns True, or
    once `cfg.max_seconds` of training time (callback time excluded) have passed.
    """
    gen = torch.Generator().manual_seed(cfg.seed)
    t_setup = time.perf_counter()
    o_all, d_all, c_all = train_rays(captures, scene)
    opt = optimizer(model, cfg)
    hist = History()
    train_s = time.perf_counter() - t_setup
    model.train()
    samples = 0  # field samples of the last step, for the log

    def step(i: int) -> float:
        nonlocal samples
        # the first update waits `occ_every` steps: a fresh field's density says nothing yet
        if i % cfg.occ_every == 0:
            scene.grid.update(model, gen, 1.0 if i <= cfg.occ_warmup else 0.25)
        for g in opt.param_groups:
            g["lr"] = cfg.lr * lr_factor(i, cfg)
        idx = torch.randint(len(o_all), (cfg.rays_per_batch,), generator=gen).to(o_all.device)
        colour, _, _, samples = render_rays(
            model, scene, o_all[idx], d_all[idx], gen, cfg.bf16, cfg.early_stop
        )
        loss = torch.mean((colour - c_all[idx]) ** 2)
        opt.zero_grad(set_to_none=True)
        if loss.requires_grad:  # no sample at all (an empty grid): nothing to step
            loss.backward()
            opt.step()
        return float(loss.detach())

    N.train_loop(
        hist,
        cfg.iterations,
        step,
        lambda i, s, lv: hist.log(i, s, lv, samples),
        log_every=cfg.log_every,
        max_seconds=cfg.max_seconds,
        report=lambda _, lv: {"loss": lv, "psnr": N.loss_psnr(lv)},
        callback=None if callback is None else lambda i, s: callback(i, s, model),
        bar="hash_nerf" if cfg.progress else None,
        postfix=lambda lv: {"loss": f"{lv:.4f}", "samples": samples},
        train_s=train_s,
    )
    return hist
