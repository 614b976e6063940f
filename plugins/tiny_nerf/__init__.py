"""`tiny_nerf` plugin: the paper's NeRF network (see `plugin.TinyNeRFMap`).

Modules: `model` (network, positional encoding), `rays` (rays, visual hull, sampling),
`volrend` (compositing), `train` (reference and fast trainers), `plugin` (the
Representation), `health` (collapse/divergence detection, reusable by the harness).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from repbench.core.hookspecs import hookimpl

if TYPE_CHECKING:
    from repbench.core.registry import Registry


@hookimpl
def repbench_register_representations(registry: Registry) -> None:
    """Register `TinyNeRFMap` (imported here, so importing the package stays light)."""
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    registry.add(TinyNeRFMap)
