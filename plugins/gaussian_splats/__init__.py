"""`gaussian_splats` plugin: 3D Gaussian splatting (see `plugin.GaussianSplatsMap`).

Modules: `gaussians` (the parameters, spherical harmonics, initialisation from depth, the
density `query` answers from), `raster` (projection and alpha compositing: a sorted-pairs
PyTorch rasterizer with a plain per-pixel reference beside it, gsplat's CUDA kernels when
present), `train` (L1 + D-SSIM, densification, pruning, opacity reset), `ply` (the standard
3DGS PLY), `plugin` (the Representation).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from repbench.core.hookspecs import hookimpl

if TYPE_CHECKING:
    from repbench.core.registry import Registry


@hookimpl
def repbench_register_representations(registry: Registry) -> None:
    """Register `GaussianSplatsMap` (imported here, so importing the package stays light)."""
    from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap

    registry.add(GaussianSplatsMap)
