"""Emission-absorption volume rendering (NeRF's quadrature), composited on a known background."""

from __future__ import annotations

import contextlib

import torch

from repbench.plugins._volrend import accumulate
from repbench.plugins.tiny_nerf.model import TinyNeRF


def composite(
    rgb: torch.Tensor, sigma: torch.Tensor, t: torch.Tensor, dist: torch.Tensor, background: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Alpha-composite samples front to back onto `background`.

    Args:
        rgb: (N, S, 3) sample colours. sigma: (N, S) densities, 1/metre.
        t: (N, S) sample depths. dist: (N, S) sample spacing in metres.
        background: (3,) colour seen where the ray's transmittance remains.

    Returns:
        colour (N, 3), expected depth (N,) (the weights' mean of t, undefined where acc = 0),
        acc (N,) opacity in [0, 1].

    The remaining transmittance shows the background, so empty space is learned as empty
    rather than as white matter (the paper's constant-output collapse lives there).
    """
    alpha = 1.0 - torch.exp(-sigma * dist)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], -1), -1)[:, :-1]
    return accumulate(alpha, trans, rgb, t, background)


def render_rays(
    model: TinyNeRF,
    o: torch.Tensor,
    d: torch.Tensor,
    t: torch.Tensor,
    dt: torch.Tensor,
    centre: torch.Tensor,
    half: float,
    background: torch.Tensor,
    bf16: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Render rays (N, 3) at sample depths t (N, S) with t-spacing dt (N, S).

    Points are normalised as (x - centre) / half before the network. Returns as `composite`.
    """
    pts = o[:, None] + d[:, None] * t[..., None]
    dev = o.device.type
    ctx = torch.autocast(dev, dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    with ctx:
        rgb, sigma = model((pts - centre) / half)
    dist = dt * d.norm(dim=-1, keepdim=True)
    return composite(rgb.float(), sigma.float(), t, dist, background)
