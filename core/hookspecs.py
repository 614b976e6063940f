"""The one pluggy hook of repbench, and its markers.

A plugin module (named by an entry point in the group `repbench`) defines:

    from repbench.core import Registry, hookimpl

    @hookimpl
    def repbench_register_representations(registry: Registry) -> None:
        registry.add(MyRepresentation)

An entry point whose module registers nothing is a load error (`repbench list` shows it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from repbench.core.registry import Registry

PROJECT = "repbench"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)  #: decorator to mark repbench plugin hooks


@hookspec
def repbench_register_representations(registry: Registry) -> None:
    """Add `Representation` subclasses with `registry.add(cls)`."""
