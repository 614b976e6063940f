"""Front-to-back compositing shared by the NeRF plugins (tiny_nerf, hash_nerf).

Each plugin computes its samples' opacity `alpha` and the transmittance `trans` reaching
them its own way (tiny_nerf: the paper's cumulative product; hash_nerf: the exclusive
cumulative sum of optical thickness, which skipped samples leave at zero); what follows from
those two is the same, and lives here.
"""

from __future__ import annotations

import torch


def accumulate(
    alpha: torch.Tensor, trans: torch.Tensor, rgb: torch.Tensor, t: torch.Tensor, background: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weights `alpha * trans` summed over the samples of each ray.

    Args:
        alpha: (N, K) sample opacities in [0, 1]. trans: (N, K) transmittance reaching each
            sample. rgb: (N, K, 3) sample colours. t: (N, K) depths in metres.
        background: (3,) colour seen where the ray's transmittance remains.

    Returns:
        colour (N, 3), expected depth (N,) in metres (the weights' mean of t, undefined where
        acc = 0), acc (N,) opacity in [0, 1].
    """
    w = alpha * trans
    acc = w.sum(-1)
    colour = (w[..., None] * rgb).sum(-2) + (1.0 - acc)[:, None] * background
    depth = (w * t).sum(-1) / acc.clamp_min(1e-10)
    return colour, depth, acc
