"""The plugin registry: pluggy, entry-point group `repbench`, one registrar hook.

Built-in plugins are registered through the project's own entry points, exactly like third
party ones. Nothing is loaded at import time: call `load_registry()`.

The usual slips of a plugin author become load errors that say what to fix: an entry-point
group spelt close to `repbench` (its plugins would vanish silently), a hook function without
`@hookimpl`, and a misspelled hook name (with the name it resembles).
"""

from __future__ import annotations

import difflib
import importlib.metadata
import traceback
from dataclasses import dataclass, field
from typing import Any

import pluggy

from repbench.core import hookspecs
from repbench.core.errors import InputError
from repbench.core.representation import Representation, contract_problems

ENTRY_POINT_GROUP = "repbench"
#: the one hook a plugin implements
HOOK_NAME = "repbench_register_representations"
#: how alike (difflib's ratio) a name must be to be reported as a misspelling
SIMILAR = 0.8


@dataclass(frozen=True)
class LoadError:
    """An entry point that could not be imported or registered.

    `group` is the entry point's group: `repbench`, or a misspelling of it, whose entry points
    are reported rather than loaded.
    """

    entry_point: str
    value: str
    distribution: str
    error: str
    detail: str
    group: str = ENTRY_POINT_GROUP


class EmptyPluginError(Exception):
    """An entry point loaded but registered no representation (often the wrong module: a
    source folder of the same name imported as an empty namespace package)."""


def _similar(name: str, known: list[str]) -> str | None:
    """The name in `known` that `name` most resembles (difflib ratio >= `SIMILAR`), or None."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=SIMILAR)
    return close[0] if close else None


def misspelled_groups() -> list[LoadError]:
    """One `LoadError` per installed entry point in a group that resembles `repbench`.

    A distribution that declares `[project.entry-points.repbnech]` installs fine and its plugin
    is simply never found; naming it in `repbench list` turns that silence into an error.
    Groups are compared case-insensitively, so `Repbench` is reported too (groups are
    case-sensitive).
    """
    out = []
    everything = importlib.metadata.entry_points()
    for group in sorted(everything.groups):
        if group == ENTRY_POINT_GROUP or _similar(group.lower(), [ENTRY_POINT_GROUP]) is None:
            continue
        # a distribution seen twice on sys.path lists its entry points twice
        unique = {(e.name, e.value): e for e in everything.select(group=group)}
        for _, e in sorted(unique.items()):
            dist = (e.dist.name if e.dist is not None else "") or ""
            message = (
                f"MisspelledGroup: entry-point group {group!r} is not {ENTRY_POINT_GROUP!r}, so this "
                f"plugin is not loaded; rename [project.entry-points.{group}] to "
                f"[project.entry-points.{ENTRY_POINT_GROUP}] and reinstall"
            )
            out.append(LoadError(e.name, e.value, dist, message, message, group=group))
    return out


def _hook_hint(plugin: object) -> str:
    """Why a plugin that loaded may have registered nothing: a hook function without
    `@hookimpl`, or one under a name close to `HOOK_NAME` without the marker; else a reminder."""
    marker = f"{hookspecs.PROJECT}_impl"  # the attribute pluggy's HookimplMarker sets
    fn = getattr(plugin, HOOK_NAME, None)
    if callable(fn) and not hasattr(fn, marker):
        return f"{HOOK_NAME} is not decorated with @hookimpl (from repbench.core import hookimpl)"
    names = [n for n in dir(plugin) if callable(getattr(plugin, n, None)) and not n.startswith("__")]
    close = difflib.get_close_matches(HOOK_NAME, names, n=1, cutoff=SIMILAR)
    if close and close[0] != HOOK_NAME:
        return f"it defines {close[0]!r}: is that meant to be the hook {HOOK_NAME!r}, with @hookimpl?"
    if callable(fn):
        return f"its {HOOK_NAME} ran but called registry.add for nothing"
    return f"is its hook function decorated with @hookimpl and named {HOOK_NAME}?"


def _with_hook_suggestion(exc: pluggy.PluginValidationError, plugin: object) -> pluggy.PluginValidationError:
    """pluggy's "unknown hook" error, with the hook's right name when the unknown one is close."""
    marker = f"{hookspecs.PROJECT}_impl"
    unknown = [n for n in dir(plugin) if n != HOOK_NAME and hasattr(getattr(plugin, n, None), marker)]
    if not any(_similar(n, [HOOK_NAME]) for n in unknown):
        return exc
    return pluggy.PluginValidationError(plugin, f"{exc}; did you mean {HOOK_NAME!r}?")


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
    becomes a `LoadError` and the others load. Entry points in a group spelt like `repbench`
    (`misspelled_groups`) are load errors too, not loaded.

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
            try:
                pm.check_pending()
            except pluggy.PluginValidationError as exc:
                raise _with_hook_suggestion(exc, plugin) from None
            registry._current_source = f"{name} ({dist})" if dist else name
            before = registry._adds
            pm.hook.repbench_register_representations(registry=registry)
            if entry is not None and registry._adds == before:
                raise EmptyPluginError(
                    f"{entry.value} registered no representation ({_where(plugin)}): {_hook_hint(plugin)}"
                )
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
    if entry_points:
        registry.errors.extend(misspelled_groups())
    return registry
