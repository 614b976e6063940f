"""Training: L1 + lambda D-SSIM, Adam per parameter, densification, pruning, opacity reset.

The recipe of 3DGS (Kerbl et al. 2023) as gsplat's `DefaultStrategy` implements it, with its
30 000-step schedule scaled to `iterations`: refine (clone, split, prune) every 100/30000 of
the run from 500/30000 to 15000/30000, opacity reset every 3000/30000, one more SH band every
1000/30000. A Gaussian whose view-space (NDC-scaled) position gradient averages above
`grow_grad2d` is cloned when small (largest scale <= `grow_scale3d` x scene scale) and split
in two (scales / 1.6, positions drawn from itself) when large; Gaussians under
`prune_opacity` are removed, and after the first reset those larger than `prune_scale3d` x
scene scale. The scene scale is 1.1 x the largest camera distance from the cameras' mean
(the Inria code's `cameras_extent`). One train view per step, in seeded random order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from repbench.core.captures import CaptureSet
from repbench.plugins import _neural as N
from repbench.plugins.gaussian_splats import raster
from repbench.plugins.gaussian_splats.gaussians import Gaussians, quat_to_rotmat

#: the 3DGS schedule, in steps of its 30 000
_REF_STEPS = 30000
#: the fewest steps between opacity resets
MIN_RESET_STEPS = 200


@dataclass
class TrainConfig:
    """Trainer settings (see `GaussianSplatsParams` for their meaning)."""

    iterations: int
    seed: int
    sh_degree: int
    lr_means: float
    lr_means_final: float
    lr_scales: float
    lr_quats: float
    lr_opacity: float
    lr_sh: float
    ssim_lambda: float
    densify: bool
    opacity_reset: bool
    max_gaussians: int
    grow_grad2d: float
    grow_scale3d: float
    prune_opacity: float
    prune_scale3d: float
    backend: str = "torch"
    log_every: int = 50
    max_seconds: float | None = None


@dataclass(frozen=True)
class Schedule:
    """Steps (1-based) of the scaled 3DGS schedule."""

    refine_start: int
    refine_stop: int
    refine_every: int
    reset_every: int
    sh_every: int

    @classmethod
    def scaled(cls, iterations: int) -> Schedule:
        f = iterations / _REF_STEPS
        s = lambda x: max(1, round(x * f))  # noqa: E731
        # a reset opacity needs ~130 Adam steps at lr 0.05 to come back (logit -4.6 -> 2), so
        # resets are never closer than MIN_RESET_STEPS: a short run does not reset at all
        return cls(s(500), s(15000), s(100), max(MIN_RESET_STEPS, s(3000)), s(1000))


@dataclass
class History(N.TrainHistory):
    """Training log: one entry per logged step (step, seconds, loss, Gaussians) and the verdict."""

    gaussians: list[int] = field(default_factory=list)

    def log(self, step: int, seconds: float, loss: float, n: int) -> None:
        self.log_loss(step, seconds, loss)
        self.gaussians.append(n)


# callback(step, train_seconds, gaussians) -> True to stop; its own time is not counted
Callback = Callable[[int, float, Gaussians], bool]


def scene_scale(captures: CaptureSet) -> float:
    """1.1 x the largest distance of a camera centre from their mean (metres), as 3DGS."""
    centres = np.stack([c.origin for c in captures.cameras])
    return 1.1 * float(np.linalg.norm(centres - centres.mean(0), axis=1).max()) or 1.0


# ----------------------------------------------------------------------------------- loss
def _ssim_window(device: torch.device) -> torch.Tensor:
    x = torch.arange(11, dtype=torch.float32, device=device) - 5
    g = torch.exp(-(x**2) / (2 * 1.5**2))
    g = g / g.sum()
    return (g[:, None] * g[None, :]).expand(3, 1, 11, 11).contiguous()


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """SSIM of two (H, W, 3) images as the 3DGS loss computes it (Gaussian 11 / 1.5, zero
    padding of 5, mean over the whole map); differentiable."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    w = _ssim_window(a.device)
    f = lambda t: torch.nn.functional.conv2d(t, w, padding=5, groups=3)  # noqa: E731
    mx, my = f(x), f(y)
    sxx, syy, sxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mx * my + c1) * (2 * sxy + c2)
    den = (mx * mx + my * my + c1) * (sxx + syy + c2)
    return (num / den).mean()


def photometric_loss(pred: torch.Tensor, target: torch.Tensor, lam: float) -> torch.Tensor:
    """(1 - lam) L1 + lam (1 - SSIM), the 3DGS loss (lam = 0.2)."""
    l1 = (pred - target).abs().mean()
    return (1 - lam) * l1 + lam * (1 - ssim(pred, target))


# ------------------------------------------------------------------------------ optimizer
def make_params(g: Gaussians) -> Gaussians:
    """Leaf tensors that require grad, one per parameter kind."""
    return Gaussians(**{k: v.detach().clone().requires_grad_(True) for k, v in g.tensors().items()})


def make_optimizer(g: Gaussians, cfg: TrainConfig, scale: float) -> torch.optim.Adam:
    lrs = {
        "means": cfg.lr_means * scale,
        "log_scales": cfg.lr_scales,
        "quats": cfg.lr_quats,
        "opacity_logits": cfg.lr_opacity,
        "sh_dc": cfg.lr_sh,
        "sh_rest": cfg.lr_sh / 20,
    }
    groups = [{"params": [t], "lr": lrs[k], "name": k} for k, t in g.tensors().items()]
    return torch.optim.Adam(groups, eps=1e-15)


def edit_rows(
    opt: torch.optim.Adam, g: Gaussians, keep: torch.Tensor, new: dict[str, torch.Tensor]
) -> Gaussians:
    """Gaussians `keep` (index tensor) followed by `new` rows; Adam's moments follow
    (kept rows keep theirs, new rows start at zero)."""
    out: dict[str, torch.Tensor] = {}
    for group in opt.param_groups:
        name, old = group["name"], group["params"][0]
        data = torch.cat([old.detach()[keep], new[name]]).requires_grad_(True)
        state = opt.state.pop(old, None)
        if state:
            for key in ("exp_avg", "exp_avg_sq"):
                state[key] = torch.cat([state[key][keep], torch.zeros_like(new[name])])
            opt.state[data] = state
        group["params"] = [data]
        out[name] = data
    return Gaussians(**out)


def _rows(g: Gaussians, idx: torch.Tensor) -> dict[str, torch.Tensor]:
    return {k: v.detach()[idx] for k, v in g.tensors().items()}


# ------------------------------------------------------------------------------ strategy
@dataclass
class GradStats:
    """Per-Gaussian sums of the NDC-scaled view-space gradient norm and of visible steps."""

    grad: torch.Tensor
    count: torch.Tensor

    @classmethod
    def zeros(cls, n: int, device: torch.device) -> GradStats:
        return cls(torch.zeros(n, device=device), torch.zeros(n, device=device))

    def add(self, r: raster.Rendered, width: int, height: int) -> None:
        if r.means2d.grad is None:
            return
        gr = r.means2d.grad.detach().reshape(-1, 2).clone()
        gr[:, 0] *= width / 2.0  # pixels -> NDC, the unit grow_grad2d is given in
        gr[:, 1] *= height / 2.0
        vis = r.radii.reshape(-1) > 0
        self.grad[vis] += gr[vis].norm(dim=-1)
        self.count[vis] += 1


def refine(
    opt: torch.optim.Adam,
    g: Gaussians,
    stats: GradStats,
    cfg: TrainConfig,
    scale: float,
    prune_big: bool,
    gen: torch.Generator,
) -> Gaussians:
    """One densify-and-prune round: clone, split, prune (see the module doc)."""
    with torch.no_grad():
        avg = stats.grad / stats.count.clamp_min(1)
        high = avg > cfg.grow_grad2d
        room = max(0, cfg.max_gaussians - len(g))
        if int(high.sum()) > room:  # the budget: grow only the strongest gradients
            cand = torch.nonzero(high).squeeze(1)
            top = cand[torch.argsort(-avg[cand], stable=True)[:room]]
            high = torch.zeros_like(high)
            high[top] = True
        small = torch.exp(g.log_scales).max(-1).values <= cfg.grow_scale3d * scale
        clone = torch.nonzero(high & small).squeeze(1)
        split = torch.nonzero(high & ~small).squeeze(1)
        # split: the parent is replaced by 2 children, so the budget room is one per split
        n_split = min(len(split), max(0, room - len(clone)))
        split = split[:n_split]
        kept = torch.ones(len(g), dtype=torch.bool, device=g.means.device)
        kept[split] = False
        new = {k: torch.cat([v, v]) for k, v in _rows(g, split).items()}
        sc = torch.exp(g.log_scales.detach()[split])
        rot = quat_to_rotmat(g.quats.detach()[split])
        noise = torch.randn((2, len(split), 3), generator=gen).to(sc.device)
        offs = torch.einsum("nij,bnj->bni", rot, sc[None] * noise).reshape(-1, 3)
        new["means"] = new["means"] + offs
        new["log_scales"] = torch.log(sc / 1.6).repeat(2, 1)
        for k, v in _rows(g, clone).items():
            new[k] = torch.cat([new[k], v])
        g = edit_rows(opt, g, torch.nonzero(kept).squeeze(1), new)
        drop = torch.sigmoid(g.opacity_logits.detach()) < cfg.prune_opacity
        if prune_big:
            drop |= torch.exp(g.log_scales.detach()).max(-1).values > cfg.prune_scale3d * scale
        if bool(drop.all()):  # never prune the last Gaussian: an empty map cannot train
            drop[0] = False
        empty = {k: v.detach()[:0] for k, v in g.tensors().items()}
        return edit_rows(opt, g, torch.nonzero(~drop).squeeze(1), empty)


def reset_opacity(opt: torch.optim.Adam, g: Gaussians, cfg: TrainConfig) -> None:
    """Clamp every opacity to 2 x prune_opacity (gsplat's value) and zero its Adam moments."""
    cap = 2 * cfg.prune_opacity
    with torch.no_grad():
        g.opacity_logits.clamp_(max=math.log(cap / (1 - cap)))
    state = opt.state.get(g.opacity_logits)
    if state:
        state["exp_avg"].zero_()
        state["exp_avg_sq"].zero_()


# ----------------------------------------------------------------------------------- loop
def render_view(
    g: Gaussians, view: raster.View, degree: int, bg: torch.Tensor, backend: str
) -> raster.Rendered:
    """Render with the chosen backend ("torch" or "gsplat")."""
    if backend == "gsplat":
        return raster.render_gsplat(g, view, degree, bg)
    return raster.render(g, view, degree, bg)


def _densify_at(
    i: int,
    sched: Schedule,
    opt: torch.optim.Adam,
    g: Gaussians,
    stats: GradStats,
    cfg: TrainConfig,
    scale: float,
    gen: torch.Generator,
) -> tuple[Gaussians, GradStats]:
    """Step `i`'s part of the schedule's refinement: densify and prune every `refine_every`
    steps (new gradient statistics after), reset the opacities every `reset_every`."""
    if i > sched.refine_start and i % sched.refine_every == 0:
        prune_big = cfg.opacity_reset and i > sched.reset_every
        g = refine(opt, g, stats, cfg, scale, prune_big, gen)
        stats = GradStats.zeros(len(g), g.means.device)
    if cfg.opacity_reset and i % sched.reset_every == 0:
        reset_opacity(opt, g, cfg)
    return g, stats


def train(
    init: Gaussians,
    captures: CaptureSet,
    background: torch.Tensor,
    cfg: TrainConfig,
    callback: Callback | None = None,
) -> tuple[Gaussians, History]:
    """Train from `init` on the train split `captures`; returns the Gaussians and history.

    Stops on a non-finite loss (status "diverged"), when `callback` returns True, or after
    `cfg.max_seconds` of training time (callback time excluded).
    """
    dev = init.means.device
    gen = torch.Generator().manual_seed(cfg.seed)
    views = [raster.View.of(c, dev) for c in captures.cameras]
    targets = [torch.from_numpy(captures.target_rgb(i)).to(dev) for i in range(captures.num_views)]
    sched = Schedule.scaled(cfg.iterations)
    scale = scene_scale(captures)
    g = make_params(init)
    opt = make_optimizer(g, cfg, scale)
    stats = GradStats.zeros(len(g), dev)
    hist = History()
    order: list[int] = []

    def step(i: int) -> float:
        nonlocal g, stats, order
        frac = (i - 1) / max(1, cfg.iterations - 1)
        opt.param_groups[0]["lr"] = cfg.lr_means * scale * (cfg.lr_means_final / cfg.lr_means) ** frac
        if not order:
            order = torch.randperm(len(views), generator=gen).tolist()
        v = order.pop()
        degree = min(cfg.sh_degree, (i - 1) // sched.sh_every)
        out = render_view(g, views[v], degree, background, cfg.backend)
        loss = photometric_loss(out.rgb, targets[v], cfg.ssim_lambda)
        loss.backward()
        lv = float(loss.detach())
        if not math.isfinite(lv):  # the loop logs it and stops: no step on a NaN gradient
            return lv
        if cfg.densify and i < sched.refine_stop:
            stats.add(out, views[v].width, views[v].height)
        opt.step()
        opt.zero_grad(set_to_none=True)
        if cfg.densify and i < sched.refine_stop:
            g, stats = _densify_at(i, sched, opt, g, stats, cfg, scale, gen)
        return lv

    N.train_loop(
        hist,
        cfg.iterations,
        step,
        lambda i, s, lv: hist.log(i, s, lv, len(g)),
        log_every=cfg.log_every,
        max_seconds=cfg.max_seconds,
        report=lambda _, lv: {"loss": lv, "gaussians": len(g)},
        callback=None if callback is None else lambda i, s: callback(i, s, g.detached()),
    )
    return g.detached(), hist
