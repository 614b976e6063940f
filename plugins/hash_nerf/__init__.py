"""`hash_nerf` plugin: an Instant-NGP-style hash-grid radiance field (see `plugin.HashNeRFMap`).

Modules: `encoding` (multiresolution hash encoding and its plain reference), `field` (the
MLPs and the occupancy grid), `render` (marching and compositing), `train` (the trainer and
the health verdict), `hull` (the optional mask-hull lever), `plugin` (the Representation).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from repbench.core.hookspecs import hookimpl

if TYPE_CHECKING:
    from repbench.core.registry import Registry


@hookimpl
def repbench_register_representations(registry: Registry) -> None:
    """Register `HashNeRFMap` (imported here, so importing the package stays light)."""
    from repbench.plugins.hash_nerf.plugin import HashNeRFMap

    registry.add(HashNeRFMap)
