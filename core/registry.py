"""The plugin registry: pluggy, entry-point group `repbench`, one registrar hook.

Built-in plugins are registered through the project's own entry points, exactly like third
party ones. Nothing is loaded at import time: call `load_registry()`.
"""

from __future__ import annotations

import importlib.metadata
import traceback
from dataclasses import dataclass, field
from typing import Any

import pluggy

from repbench.core import hookspecs
from repbench.core.errors import InputError
from repbench.core.representation import Representation, contract_problems

ENTRY_POINT_GROUP = "repbench"


@dataclass(frozen=True)
class LoadError:
    """An entry point that could not be imported or registered."""

    entry_point: str
    value: str
    distribution: str
    error: str
    detail: str


class EmptyPluginError(Exception):
    """An entry point loaded but registered no representation (often the wrong module: a
    source folder of the same name imported as an empty namespace package)."""


def _where(module: object) -> str:
    """Where an imported plugin module came from, for a load error's message."""
    file = getattr(module, "__file__", None)
    if file:
        return f"imported from {file}"
    paths = list(getattr(module, "__path__", []))
    if paths:
        return f"imported as a namespace package from {', '.join(map(str, paths))}: no module file"
    return f"{module!r}"


@dataclass
class Registry:
    """Representation classes by name, plus the plugins that failed to load."""

    representations: dict[str, type[Representation[Any]]] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    errors: list[LoadError] = field(default_factory=list)
    #: calls of `add` that succeeded, so a plugin that registers nothing can be told apart
    _adds: int = 0
    _current_source: str = "(direct)"

    def add(self, cls: type[Representation[Any]]) -> None:
        """Register a representation class (called from the registrar hook).

        The class is checked as the conformance suite's `test_metadata` checks it
        (`contract_problems`: snake_case name, one-line description, suffix starting with ".",
        a frozen documented `RepParams` dataclass, valid profiles and preset), with the same
        messages, so a mistake shows in `repbench list` before anything is built.

        Raises:
            TypeError: the class breaks the static contract; the message lists every problem.
            ValueError: the name is taken by another class.
        """
        problems = contract_problems(cls)
        if problems:
            raise TypeError("; ".join(problems))
        old = self.representations.get(cls.name)
        if old is not None and old is not cls:
            raise ValueError(
                f"representation name {cls.name!r} from {self._current_source} is already "
                f"registered by {self.sources[cls.name]}"
            )
        self.representations[cls.name] = cls
        self.sources[cls.name] = self._current_source
        self._adds += 1

    def get(self, name: str) -> type[Representation[Any]]:
        """The class registered as `name`.

        Raises:
            InputError: unknown name; the message lists the available ones.
        """
        try:
            return self.representations[name]
        except KeyError:
            known = ", ".join(sorted(self.representations)) or "(none)"
            raise InputError(f"unknown plugin {name!r}; available: {known}") from None

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self.representations)


def make_plugin_manager() -> pluggy.PluginManager:
    """A fresh plugin manager with repbench's hook specs."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


def load_registry(extra_plugins: list[object] | None = None, *, entry_points: bool = True) -> Registry:
    """Load every plugin and collect its representations.

    Each entry point of the group `repbench` is imported and registered on its own: one that
    fails (import error, misspelled hook, bad class, or no representation registered at all)
    becomes a `LoadError` and the others load.

    Args:
        extra_plugins: plugin objects (modules or instances with hook impls) to add directly,
            for tests and embedding.
        entry_points: whether to load the installed entry points.
    """
    registry = Registry()
    sources: list[tuple[str, object, importlib.metadata.EntryPoint | None]] = []
    if entry_points:
        found = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
        sources.extend((e.name, e.value, e) for e in sorted(found, key=lambda e: e.name))
    for i, plugin in enumerate(extra_plugins or []):
        sources.append((getattr(plugin, "__name__", f"plugin{i}"), plugin, None))

    for name, plugin, entry in sources:
        # one manager per plugin, so a misspelled hook in one cannot hide the others
        pm = make_plugin_manager()
        dist = (entry.dist.name if entry is not None and entry.dist is not None else "") or ""
        try:
            if entry is not None:
                plugin = entry.load()
            pm.register(plugin, name=name)
            pm.check_pending()
            registry._current_source = f"{name} ({dist})" if dist else name
            before = registry._adds
            pm.hook.repbench_register_representations(registry=registry)
            if entry is not None and registry._adds == before:
                raise EmptyPluginError(f"{entry.value} registered no representation ({_where(plugin)})")
        except Exception as exc:
            registry.errors.append(
                LoadError(
                    entry_point=name,
                    value=entry.value if entry is not None else repr(plugin),
                    distribution=dist,
                    error=f"{type(exc).__name__}: {exc}",
                    detail=traceback.format_exc(),
                )
            )
        finally:
            registry._current_source = "(direct)"
    return registry
