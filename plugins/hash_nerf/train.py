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

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from repbench.core import progress
from repbench.core.captures import CaptureSet
from repbench.core.metrics import constant_baselines, is_collapsed, psnr
from repbench.plugins.hash_nerf.field import HashField
from repbench.plugins.hash_nerf.render import Scene, ray_box, render_rays

#: seconds of training between progress reports
PROGRESS_SECONDS = 1.0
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
    lr_final: float = 0.1
    weight_decay: float = 1e-6
    occ_every: int = 16
    occ_warmup: int = 256
    early_stop: float = 1e-3
    log_every: int = 25
    max_seconds: float | None = None
    progress: bool = True


@dataclass
class History:
    """Training log, one entry per logged step; `status` is "ok", "collapsed" or "diverged"."""

    step: list[int] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    psnr: list[float] = field(default_factory=list)
    samples: list[int] = field(default_factory=list)
    status: str = "ok"
    train_psnr: float = math.nan
    baselines: dict[str, float] = field(default_factory=dict)

    def log(self, step: int, seconds: float, loss: float, samples: int) -> None:
        self.step.append(step)
        self.seconds.append(seconds)
        self.loss.append(loss)
        self.psnr.append(-10 * math.log10(max(loss, 1e-12)) if math.isfinite(loss) else math.nan)
        self.samples.append(samples)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> History:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def classify_run(test_psnr: float, baselines: dict[str, float], losses: list[float]) -> str:
    """ "diverged" (a non-finite loss, or a NaN PSNR), "collapsed" (`core.metrics.is_collapsed`)
    or "ok"."""
    if any(not math.isfinite(float(x)) for x in losses) or math.isnan(test_psnr):
        return "diverged"
    return "collapsed" if is_collapsed(test_psnr, baselines) else "ok"


def health(
    preds: np.ndarray, targets: np.ndarray, background: np.ndarray, losses: list[float]
) -> tuple[str, float, dict[str, float]]:
    """(status, PSNR dB, constant baselines) of renders `preds` against `targets` (V, H, W, 3)."""
    value = psnr(preds, targets)
    base = constant_baselines(targets, background)
    return classify_run(value, base, losses), value, base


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
    """Linear warm-up from 10 % over `warmup_steps`, then exponential decay to `lr_final`."""
    warm = min(1.0, 0.1 + 0.9 * step / cfg.warmup_steps) if cfg.warmup_steps > 0 else 1.0
    return warm * cfg.lr_final ** (step / max(1, cfg.iterations))


def _optimizer(model: HashField, cfg: TrainConfig) -> torch.optim.Adam:
    # weight decay on the MLPs only: decaying hash entries would erase rarely visited cells
    groups = [
        {"params": [model.encoding.table], "weight_decay": 0.0},
        {"params": model.mlp_parameters(), "weight_decay": cfg.weight_decay},
    ]
    return torch.optim.Adam(groups, lr=cfg.lr, betas=BETAS, eps=EPS)


def train(
    model: HashField, captures: CaptureSet, scene: Scene, cfg: TrainConfig, callback: Callback | None = None
) -> History:
    """Train `model` (and `scene.grid`) in place on the train split `captures`.

    Stops early on a non-finite loss (status "diverged"), when `callback` returns True, or
    once `cfg.max_seconds` of training time (callback time excluded) have passed.
    """
    from tqdm import tqdm  # imported late: no work at import time

    gen = torch.Generator().manual_seed(cfg.seed)
    t_setup = time.perf_counter()
    o_all, d_all, c_all = train_rays(captures, scene)
    opt = _optimizer(model, cfg)
    hist = History()
    bar = tqdm(total=cfg.iterations, desc="hash_nerf", disable=not (cfg.progress and sys.stderr.isatty()))
    train_s = time.perf_counter() - t_setup
    last_report = -math.inf
    model.train()
    try:
        for step in range(1, cfg.iterations + 1):
            t_start = time.perf_counter()
            # the first update waits `occ_every` steps: a fresh field's density says nothing yet
            if step % cfg.occ_every == 0:
                scene.grid.update(model, gen, 1.0 if step <= cfg.occ_warmup else 0.25)
            for g in opt.param_groups:
                g["lr"] = cfg.lr * lr_factor(step, cfg)
            idx = torch.randint(len(o_all), (cfg.rays_per_batch,), generator=gen).to(o_all.device)
            colour, _, _, samples = render_rays(
                model, scene, o_all[idx], d_all[idx], gen, cfg.bf16, cfg.early_stop
            )
            loss = torch.mean((colour - c_all[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            if loss.requires_grad:  # no sample at all (an empty grid): nothing to step
                loss.backward()
                opt.step()
            lv = float(loss.detach())
            train_s += time.perf_counter() - t_start
            if not math.isfinite(lv):
                hist.log(step, train_s, lv, samples)
                hist.status = "diverged"
                break
            bar.update(1)
            if train_s - last_report >= PROGRESS_SECONDS or step == cfg.iterations:
                # the harness forwards this to the parent's progress line (a no-op otherwise)
                progress.report(step, cfg.iterations, loss=lv, psnr=-10 * math.log10(max(lv, 1e-12)))
                last_report = train_s
            logged = step % cfg.log_every == 0 or step == cfg.iterations
            if logged:
                hist.log(step, train_s, lv, samples)
                bar.set_postfix(loss=f"{lv:.4f}", samples=samples)
                if callback is not None and callback(step, train_s, model):
                    break
            if cfg.max_seconds is not None and train_s >= cfg.max_seconds:
                if not logged:
                    hist.log(step, train_s, lv, samples)
                break
    finally:
        bar.close()
    return hist
