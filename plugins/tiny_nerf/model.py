"""The paper's NeRF network: positional encoding and an 8-layer ReLU MLP.

Layout (the paper's "tiny NeRF", position only, no view direction):

    gamma(x) (3 + 3*2*L) -> 6 x [Linear 256, ReLU] -> Linear 64, ReLU -> Linear 4

At L = 9 the network has 360,516 parameters (1,442,064 bytes of float32 weights); in general
`num_parameters(L) = 1536 * L + 346692`.

Output activations (and why):
    rgb = sigmoid(raw[..., :3]): bounded in [0, 1] like the targets and never saturating to a
        zero gradient for good, unlike a clipped linear output.
    sigma = softplus(raw[..., 3] + DENSITY_SHIFT) * density_scale, in 1/metre: the paper's
        ReLU on density is the cause of its collapsed runs. Once the density output turns
        negative at every sample (easy early on, when the white background dominates the
        loss and "no density" is the cheapest fit), ReLU passes no gradient and the network
        is stuck at a constant image. Softplus is positive and has a non-zero gradient
        everywhere, so a run can always recover. The negative shift makes a fresh network
        start nearly transparent (empty space starts empty); `density_scale` (1 / the scene's
        half-extent) makes the raw output scale-free, so the same init works for any object size.
"""

from __future__ import annotations

import math

import torch
from torch import nn

WIDTH = 256
DEPTH = 6  # fully connected layers of width 256
NECK = 64
DENSITY_SHIFT = -1.0


def encoded_dim(num_freqs: int) -> int:
    """Input width of the MLP for `num_freqs` = L encoding frequencies: 3 + 3 * 2 * L."""
    return 3 + 3 * 2 * num_freqs


def num_parameters(num_freqs: int) -> int:
    """Parameter count of the network at L = `num_freqs` (360,516 at L = 9)."""
    d = encoded_dim(num_freqs)
    return (
        (d * WIDTH + WIDTH) + (DEPTH - 1) * (WIDTH * WIDTH + WIDTH) + (WIDTH * NECK + NECK) + (NECK * 4 + 4)
    )


def positional_encoding(x: torch.Tensor, num_freqs: int) -> torch.Tensor:
    """gamma(x) = [x, sin(2^k x), cos(2^k x) for k = 0 .. L-1], the identity included.

    Args:
        x: (..., 3) normalised positions (the scene's bounds map into [-1, 1]).
        num_freqs: L.

    Returns:
        (..., 3 + 6 L) encoding, ordered [x, sin(f0 x), cos(f0 x), sin(f1 x), ...].
    """
    freqs = 2.0 ** torch.arange(num_freqs, dtype=x.dtype, device=x.device)
    xf = (x[..., None, :] * freqs[:, None]).flatten(-2)  # (..., L*3)
    s, c = torch.sin(xf), torch.cos(xf)
    # interleave per frequency: [sin f0 (3), cos f0 (3), sin f1 (3), ...]
    sc = torch.stack([s.unflatten(-1, (num_freqs, 3)), c.unflatten(-1, (num_freqs, 3))], dim=-2).flatten(-3)
    return torch.cat([x, sc], dim=-1)


class TinyNeRF(nn.Module):
    """The paper's network. Forward maps normalised points to (rgb, sigma).

    Args:
        num_freqs: L, positional-encoding frequencies.
        density_scale: multiplies the softplus density, 1/metre per unit (1 / half-extent).
    """

    def __init__(self, num_freqs: int, density_scale: float = 1.0) -> None:
        super().__init__()
        self.num_freqs = num_freqs
        self.density_scale = float(density_scale)
        layers: list[nn.Module] = []
        d = encoded_dim(num_freqs)
        for _ in range(DEPTH):
            layers += [nn.Linear(d, WIDTH), nn.ReLU()]
            d = WIDTH
        layers += [nn.Linear(WIDTH, NECK), nn.ReLU(), nn.Linear(NECK, 4)]
        self.mlp = nn.Sequential(*layers)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He (Kaiming) init for the ReLU layers, zero biases, small output layer.

        He init keeps activations from shrinking through eight layers (PyTorch's default
        shrinks them by ~1/sqrt(3) per layer), so fewer ReLUs start dead; a small last layer
        starts every pixel at grey with near-zero density, so the first steps are not spent
        undoing a random, high-contrast field.
        """
        linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
        for lin in linears[:-1]:
            nn.init.kaiming_uniform_(lin.weight, a=0.0, nonlinearity="relu")
            nn.init.zeros_(lin.bias)
        last = linears[-1]
        bound = 0.1 * math.sqrt(6 / NECK)
        nn.init.uniform_(last.weight, -bound, bound)
        nn.init.zeros_(last.bias)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        """(..., 4) pre-activation outputs at normalised points `x` (..., 3)."""
        return self.mlp(positional_encoding(x, self.num_freqs))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour and density at normalised points.

        Args:
            x: (..., 3) normalised positions.

        Returns:
            rgb: (..., 3) in [0, 1]. sigma: (...,) density in 1/metre, > 0.
        """
        raw = self.raw(x).float()  # activations in fp32 even under bf16 autocast
        rgb = torch.sigmoid(raw[..., :3])
        sigma = nn.functional.softplus(raw[..., 3] + DENSITY_SHIFT) * self.density_scale
        return rgb, sigma
