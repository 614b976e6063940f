"""The radiance field (hash encoding, density MLP, colour MLP) and its occupancy grid.

Layout (Instant-NGP's, position only: the captures are diffuse, so no view direction):

    enc(x) (L*F) -> Linear 64, ReLU -> Linear 16 = [raw density, 15 geometry features]
    geometry features (15) -> Linear 64, ReLU -> Linear 64, ReLU -> Linear 3, sigmoid = rgb

sigma = exp(min(raw, 15)) * density_scale, in 1/metre (Instant-NGP's exp activation; the
clamp keeps exp finite). The plugin sets `density_scale` to half the occupancy threshold,
so a fresh field (raw near 0) is a faint fog just under it: the grid starts all occupied,
the first `occ_every` steps raise the density where the images need matter, and the first
update then empties the rest.

`OccupancyGrid` is Instant-NGP's / nerfacc's estimator: a grid over the scene bounds holds a
running maximum of the field's own density per cell (decayed by 0.95 at every update), and a
cell is occupied while its density's opacity over Instant-NGP's finest step (1/1024 of the
bounds' diagonal) is over 0.01 (or the grid's mean, if lower). Samples in empty cells are skipped, so no mask is needed.
"""

from __future__ import annotations

import contextlib
import math

import torch
from torch import nn

from repbench.plugins.hash_nerf.encoding import GridSpec, HashEncoding

HIDDEN = 64
GEO_FEATURES = 15
RAW_CLAMP = 15.0
#: decay of the grid's running density per update, and the opacity that counts as occupied
OCC_DECAY = 0.95
OCC_ALPHA = 0.01
#: the opacity threshold is over Instant-NGP's finest step, 1/1024 of the bounds' diagonal
#: (sqrt(3)/1024 of its unit cube), not over our coarser marching step: 0.01 opacity over a
#: coarse step would keep a faint fog occupied forever
OCC_REFERENCE_STEPS = 1024


class HashField(nn.Module):
    """Hash encoding plus the two MLPs. Forward maps [0, 1]^3 points to (rgb, sigma).

    Args:
        spec: the hash grid. density_scale: 1/metre per unit of exp(raw).
    """

    def __init__(self, spec: GridSpec, density_scale: float = 1.0) -> None:
        super().__init__()
        self.spec = spec
        self.density_scale = float(density_scale)
        self.encoding = HashEncoding(spec)
        self.density_mlp = nn.Sequential(
            nn.Linear(spec.out_dim, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1 + GEO_FEATURES)
        )
        self.color_mlp = nn.Sequential(
            nn.Linear(GEO_FEATURES, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, HIDDEN),
            nn.ReLU(),
            nn.Linear(HIDDEN, 3),
        )

    def mlp_parameters(self) -> list[nn.Parameter]:
        """The MLPs' weights and biases (the tables are `encoding.table`)."""
        return [*self.density_mlp.parameters(), *self.color_mlp.parameters()]

    def _sigma(self, raw: torch.Tensor) -> torch.Tensor:
        return torch.exp(raw.float().clamp(max=RAW_CLAMP)) * self.density_scale

    def density(self, x: torch.Tensor, bf16: bool = False) -> torch.Tensor:
        """(N,) sigma in 1/metre at points x (N, 3) in [0, 1]."""
        return self.density_at(*self.encoding.corner_indices(x), bf16)

    def density_at(self, idx: torch.Tensor, w: torch.Tensor, bf16: bool = False) -> torch.Tensor:
        """`density` of the points whose corners (`HashEncoding.corner_indices`) are idx, w."""
        enc = self.encoding.gather(idx, w)
        with _autocast(enc.device, bf16):
            h = self.density_mlp(enc)
        return self._sigma(h[:, 0])

    def forward(self, x: torch.Tensor, bf16: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour (N, 3) in [0, 1] and density (N,) in 1/metre at points x (N, 3) in [0, 1]."""
        return self.forward_at(*self.encoding.corner_indices(x), bf16)

    def forward_at(
        self, idx: torch.Tensor, w: torch.Tensor, bf16: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`forward` of the points whose corners (`HashEncoding.corner_indices`) are idx, w."""
        enc = self.encoding.gather(idx, w)
        with _autocast(enc.device, bf16):
            h = self.density_mlp(enc)
            rgb = torch.sigmoid(self.color_mlp(h[:, 1:]).float())
        return rgb.float(), self._sigma(h[:, 0])


def _autocast(device: torch.device, bf16: bool) -> contextlib.AbstractContextManager[None]:
    """bf16 autocast around the MLPs (the table gather stays fp32) when asked."""
    if bf16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


class OccupancyGrid:
    """Which cells of the scene bounds may hold density (see the module docstring).

    Args:
        lo, hi: (3,) bounds, metres. resolution: cells per axis.
    """

    def __init__(self, lo: torch.Tensor, hi: torch.Tensor, resolution: int) -> None:
        self.lo, self.hi, self.res = lo, hi, int(resolution)
        self.step = float((hi - lo).norm()) / OCC_REFERENCE_STEPS
        n = self.res**3
        # every cell starts occupied; the first update (all cells) sets the real densities
        self.density = torch.zeros((n,), device=lo.device)
        self.bits = torch.ones((self.res,) * 3, dtype=torch.bool, device=lo.device)
        #: (R, R, R) bool cells allowed at all (the optional mask hull), or None
        self.allowed: torch.Tensor | None = None
        #: (R, R, R) bool cells no integrated frame has looked at yet (an online map): every
        #: update keeps them occupied, so a frame that first sees them can still put matter
        #: there; None (a batch build): every cell is known
        self.unknown: torch.Tensor | None = None

    @property
    def threshold_sigma(self) -> float:
        """The density whose opacity over the reference step is OCC_ALPHA, 1/metre."""
        return -math.log(1 - OCC_ALPHA) / self.step

    def lookup(self, pts: torch.Tensor) -> torch.Tensor:
        """(...,) bool: world points `pts` (..., 3) lie in an occupied cell (False outside)."""
        idx = torch.floor((pts - self.lo) / (self.hi - self.lo) * self.res).long()
        inside = ((idx >= 0) & (idx < self.res)).all(-1)
        idx = idx.clamp(0, self.res - 1)
        return self.bits[idx[..., 0], idx[..., 1], idx[..., 2]] & inside

    @torch.no_grad()
    def update(self, field: HashField, gen: torch.Generator, fraction: float, chunk: int = 1 << 16) -> None:
        """Decay every cell, then take the max with the field's density at a jittered point
        of a random `fraction` of the cells (all of them when fraction >= 1); re-threshold.
        """
        n = self.res**3
        dev = self.lo.device
        if fraction >= 1:
            cells = torch.arange(n, device=dev)
        else:
            cells = torch.randperm(n, generator=gen)[: max(1, int(n * fraction))].to(dev)
        ijk = torch.stack(
            [cells // (self.res * self.res), (cells // self.res) % self.res, cells % self.res], -1
        )
        u = (ijk.float() + torch.rand(ijk.shape, generator=gen).to(dev)) / self.res  # [0, 1]^3
        sigma = torch.cat([field.density(u[s : s + chunk]) for s in range(0, len(u), chunk)])
        # a NaN density is not "empty": keep the cell, so the NaN reaches the loss (divergence)
        sigma = torch.nan_to_num(sigma, nan=math.inf)
        self.density *= OCC_DECAY
        self.density[cells] = torch.maximum(self.density[cells], sigma)
        thr = min(self.threshold_sigma, float(self.density.mean()))
        self.bits = (self.density > thr).reshape((self.res,) * 3)
        if self.unknown is not None:
            self.bits |= self.unknown
        if self.allowed is not None:
            self.bits &= self.allowed

    def restrict(self, allowed: torch.Tensor) -> None:
        """Allow only the cells of `allowed` (R, R, R) bool, now and after every update."""
        self.allowed = allowed.to(self.lo.device)
        self.bits &= self.allowed

    def centres(self) -> torch.Tensor:
        """(R^3, 3) world centres of the cells, metres, in the flat order of `bits`."""
        ax = (torch.arange(self.res, device=self.lo.device, dtype=torch.float32) + 0.5) / self.res
        g = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
        return self.lo + g * (self.hi - self.lo)

    def observe(self, seen: torch.Tensor) -> None:
        """Mark the cells `seen` (R^3,) bool as looked at (no longer `unknown`)."""
        if self.unknown is not None:
            self.unknown &= ~seen.reshape((self.res,) * 3).to(self.lo.device)

    def set_bits(self, bits: torch.Tensor) -> None:
        """Replace the occupancy (a loaded map has bits, no running densities)."""
        self.bits = bits.reshape((self.res,) * 3).to(self.lo.device)
