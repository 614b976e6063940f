"""Multiresolution hash encoding (Instant-NGP, Müller et al. 2022) in plain PyTorch.

Level l has grid resolution `N_l = floor(base * b^l)` with `b = exp((ln finest - ln base) /
(L - 1))`. A point x in [0, 1]^3 is looked up at the 8 corners of its cell at every level; a
corner's features come from that level's table of `F` features, and are blended trilinearly.
A level whose `(N_l + 1)^3` corners fit in `2^T` entries is indexed densely (one entry per
corner, no collisions), as Instant-NGP does for its coarse levels; a finer level hashes the
corner with `(x * 1) xor (y * 2654435761) xor (z * 805459861) mod 2^T`. The tables of all
levels are one (sum of level sizes, F) parameter, so one gather serves every level.

`HashEncoding.forward` is the fast path (every level and corner at once, weights without
autograd); `reference_encode` is the plain per-level, per-corner version it is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

PRIMES = (1, 2654435761, 805459861)
#: initial table values are uniform in +-INIT_SCALE (Instant-NGP's 1e-4)
INIT_SCALE = 1e-4


@dataclass(frozen=True)
class GridSpec:
    """Shape of the encoding.

    Attributes:
        levels: L. features: F per level. log2_table: T, entries per level at most 2^T.
        base_resolution, finest_resolution: N_0 and N_{L-1}, cells per axis of [0, 1].
    """

    levels: int
    features: int
    log2_table: int
    base_resolution: int
    finest_resolution: int

    def resolutions(self) -> list[int]:
        """N_l for each level (cells per axis)."""
        if self.levels == 1:
            return [self.base_resolution]
        b = math.exp((math.log(self.finest_resolution) - math.log(self.base_resolution)) / (self.levels - 1))
        return [math.floor(self.base_resolution * b**level + 1e-6) for level in range(self.levels)]

    def level_sizes(self) -> list[int]:
        """Table entries per level: (N_l + 1)^3 where that fits 2^T (dense), else 2^T (hashed)."""
        cap = 1 << self.log2_table
        return [min((r + 1) ** 3, cap) for r in self.resolutions()]

    def dense(self) -> list[bool]:
        """Whether each level is indexed densely (no hashing)."""
        cap = 1 << self.log2_table
        return [(r + 1) ** 3 <= cap for r in self.resolutions()]

    @property
    def num_entries(self) -> int:
        """Rows of the concatenated table."""
        return sum(self.level_sizes())

    @property
    def out_dim(self) -> int:
        """L * F, the encoding's width."""
        return self.levels * self.features


def _wrap32(v: torch.Tensor) -> torch.Tensor:
    """int64 values to int32 with the same low 32 bits (two's complement wrap)."""
    return (((v + (1 << 31)) % (1 << 32)) - (1 << 31)).to(torch.int32)


class HashEncoding(nn.Module):
    """x (N, 3) in [0, 1] -> (N, L * F) features, level-major ([level 0 F feats, level 1 ...]).

    Points outside [0, 1] are clamped onto the cube's faces (callers mask them anyway).
    """

    # buffers (not saved: they follow from the spec)
    res: torch.Tensor
    res_i: torch.Tensor
    mult: torch.Tensor
    offsets: torch.Tensor

    def __init__(self, spec: GridSpec) -> None:
        super().__init__()
        self.spec = spec
        sizes = spec.level_sizes()
        self.table = nn.Parameter(torch.empty(spec.num_entries, spec.features))
        offsets = [0]
        for s in sizes[:-1]:
            offsets.append(offsets[-1] + s)
        res = spec.resolutions()
        self.n_dense = sum(spec.dense())  # dense levels come first (resolutions grow)
        self.register_buffer("res", torch.tensor(res, dtype=torch.float32), persistent=False)
        self.register_buffer("res_i", torch.tensor(res, dtype=torch.int64), persistent=False)
        # per level and axis, what a corner coordinate is multiplied by: the dense strides
        # (1, N+1, (N+1)^2) or the hash primes, as int32 (products wrap mod 2^32, which keeps
        # the low T bits of the exact product, and the hash keeps only those)
        mult = [
            [1, r + 1, (r + 1) ** 2] if dense else list(PRIMES)
            for r, dense in zip(res, spec.dense(), strict=True)
        ]
        self.register_buffer("mult", _wrap32(torch.tensor(mult, dtype=torch.int64)), persistent=False)
        self.register_buffer("offsets", torch.tensor(offsets, dtype=torch.int32), persistent=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Tables uniform in +-1e-4: every level starts near zero, as Instant-NGP's."""
        nn.init.uniform_(self.table, -INIT_SCALE, INIT_SCALE)

    @torch.no_grad()
    def corner_indices(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Table rows and trilinear weights of every corner at every level.

        Corner c of a cell is (c & 1, (c >> 1) & 1, (c >> 2) & 1) cells along (x, y, z).
        Computed axis-major, (3, L, N) and then (8, L, N), so every elementwise op runs over
        the N points contiguously (vectorised), and transposed to (N, L, 8) once at the end:
        on the 2-core AMD EPYC, one thread, 14,000 points x 8 levels, 6.5 against 19 CPU ms
        for the former point-major broadcasting over size-2 axes, with the same integers and
        the same float products (x weight times y weight, then times z).

        Args:
            x: (N, 3) float32 in [0, 1].

        Returns:
            idx: (N, L, 8) int32 rows of `table`. w: (N, L, 8) float32 weights (sum 1 per level).
        """
        n, levels = x.shape[0], self.spec.levels
        pos = x.clamp(0, 1).T.contiguous()[:, None, :] * self.res[None, :, None]  # (3, L, N)
        # cell index in [0, N_l - 1], so corners stay in [0, N_l] and frac in [0, 1]
        i0 = torch.minimum(pos.floor(), (self.res - 1)[None, :, None]).clamp_min(0)
        frac = pos - i0
        # each axis's two corner coordinates times that axis's multiplier: (i + 1) * m is
        # i * m + m in int32's wrapping arithmetic
        m = self.mult.T[:, :, None]  # (3, L, 1)
        lo = i0.int() * m
        hi = lo + m
        idx = torch.empty((8, levels, n), dtype=torch.int32, device=x.device)
        mask = (1 << self.spec.log2_table) - 1
        nd = self.n_dense  # dense levels come first: summed strides; hashed ones: xor
        for part, dense in ((slice(0, nd), True), (slice(nd, levels), False)):
            if part.start == part.stop:
                continue
            off = self.offsets[part, None]
            ax = [(lo[k, part], hi[k, part]) for k in range(3)]
            for bz in range(2):
                for by in range(2):
                    yz = ax[1][by] + ax[2][bz] + off if dense else ax[1][by] ^ ax[2][bz]
                    for bx in range(2):
                        dst = idx[bz * 4 + by * 2 + bx, part]
                        if dense:
                            torch.add(ax[0][bx], yz, out=dst)
                        else:
                            torch.bitwise_xor(ax[0][bx], yz, out=dst)
                            dst.bitwise_and_(mask).add_(off)
        wk = [(1 - frac[k], frac[k]) for k in range(3)]
        w = torch.empty((8, levels, n), dtype=x.dtype, device=x.device)
        for bz in range(2):
            for by in range(2):
                for bx in range(2):
                    torch.mul(wk[0][bx] * wk[1][by], wk[2][bz], out=w[bz * 4 + by * 2 + bx])
        return idx.permute(2, 1, 0).contiguous(), w.permute(2, 1, 0).contiguous()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, L * F) features of points x (N, 3) in [0, 1]; differentiable in `table` only."""
        return self.gather(*self.corner_indices(x))

    def gather(self, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """(N, L * F) features from `corner_indices`' idx and w (N, L, 8) (a caller that has
        them already, e.g. for a subset of points it looked up before, need not recompute)."""
        n, levels, _ = idx.shape
        out = _WeightedGather.apply(self.table, idx.reshape(n * levels, 8), w.reshape(n * levels, 8))
        return out.reshape(n, levels * self.spec.features)


class _WeightedGather(torch.autograd.Function):
    """rows (B, F) = sum_c w[b, c] * table[idx[b, c]]: every level's corners in one call.

    Forward is `embedding_bag` (gather and weighted sum fused: no (B, 8, F) tensor); backward
    scatters `w * grad` into a fresh (E, F) gradient with one `scatter_add_`. Measured on the
    shared 2-core Xeon, 8000 points x 8 levels x 8 corners, F = 4, one thread: forward 15 ms
    against 28 ms for index_select + multiply + sum, and the scatter 21 ms against 39 ms for
    index_select's own backward (`index_add_` of 2-D rows); embedding_bag's own backward was
    slower still (91 ms).
    """

    @staticmethod
    def forward(ctx: Any, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(idx, w)
        ctx.rows = table.shape[0]
        return F.embedding_bag(idx, table, per_sample_weights=w, mode="sum")

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        idx, w = ctx.saved_tensors
        feats = grad.shape[1]
        src = (w[..., None] * grad[:, None, :]).reshape(-1, feats)
        index = idx.reshape(-1, 1).long().expand(-1, feats)
        out = torch.zeros(ctx.rows, feats, dtype=grad.dtype, device=grad.device)
        return out.scatter_add_(0, index, src), None, None


def reference_encode(spec: GridSpec, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The encoding written plainly: level by level, corner by corner (the fast path's reference).

    Args:
        spec: the grid. table: (spec.num_entries, F). x: (N, 3) in [0, 1].

    Returns:
        (N, L * F) float32, as `HashEncoding.forward`.
    """
    out = []
    offset = 0
    for res, size, dense in zip(spec.resolutions(), spec.level_sizes(), spec.dense(), strict=True):
        pos = x.clamp(0, 1).float() * res  # the fast path's float32 position, then exact sums
        i0 = pos.floor().long().clamp(0, res - 1)
        frac = (pos - i0).double()
        acc = torch.zeros(x.shape[0], spec.features, dtype=torch.float64)
        for c in range(8):
            bits = [(c >> k) & 1 for k in range(3)]
            corner = [i0[:, k] + bits[k] for k in range(3)]
            if dense:
                row = corner[0] + (res + 1) * (corner[1] + (res + 1) * corner[2])
            else:
                row = (corner[0] * PRIMES[0]) ^ (corner[1] * PRIMES[1]) ^ (corner[2] * PRIMES[2])
                row = row % (1 << spec.log2_table)
            weight = torch.ones(x.shape[0], dtype=torch.float64)
            for k in range(3):
                weight = weight * (frac[:, k] if bits[k] else 1 - frac[:, k])
            acc += weight[:, None] * table[offset + row].double()
        out.append(acc)
        offset += size
    return torch.cat(out, -1).float()
