"""What `repbench list` prints: every plugin, its parameters and capabilities, and load errors.

A load error names the entry point, its value and distribution, and, for an entry point found
in a group spelt like `repbench` but not `repbench` (never loaded), that group.
"""

from __future__ import annotations

from typing import Any

from repbench.core.registry import ENTRY_POINT_GROUP, LoadError, Registry
from repbench.core.representation import capabilities


def describe_registry(registry: Registry) -> dict[str, Any]:
    """A JSON-ready description of the registry."""
    plugins = []
    for name in registry.names():
        cls = registry.representations[name]
        plugins.append(
            {
                "name": name,
                "description": cls.description,
                "source": registry.sources[name],
                "suffix": cls.suffix,
                "capabilities": ["build", "save", "load", "size", "query", *capabilities(cls)],
                "params": [
                    {
                        "name": p.name,
                        "type": p.type,
                        "default": p.default,
                        "doc": p.doc,
                        "constraint": p.constraint,
                    }
                    for p in cls.Params.describe()
                ],
            }
        )
    errors = [
        {
            "entry_point": e.entry_point,
            "value": e.value,
            "distribution": e.distribution,
            "group": e.group,
            "error": e.error,
        }
        for e in registry.errors
    ]
    return {"plugins": plugins, "errors": errors}


def format_registry(registry: Registry, *, show_errors: bool = True) -> str:
    """Human-readable listing, one block per plugin."""
    desc = describe_registry(registry)
    lines: list[str] = []
    for p in desc["plugins"]:
        extra = [c for c in p["capabilities"] if c in ("render", "surface_points", "distance")]
        lines.append(f"{p['name']}  ({p['source']})")
        lines.append(f"  {p['description']}")
        lines.append(f"  saves: *{p['suffix']}   optional: {', '.join(extra) or 'none'}")
        for q in p["params"]:
            cons = f"  [{q['constraint']}]" if q["constraint"] else ""
            lines.append(f"    {q['name']}: {q['type']} = {q['default']!r}{cons}")
            lines.append(f"        {q['doc']}")
        lines.append("")
    if not desc["plugins"]:
        lines.append("no representations registered")
        lines.append("")
    if show_errors and desc["errors"]:
        lines.append("plugins that failed to load:")
        for e in registry.errors:
            lines.append(f"  {_error_line(e)}")
        lines.append("")
    return "\n".join(lines)


def load_errors_text(registry: Registry) -> str:
    """The stderr line(s) of `repbench list` when plugins failed to load: each error, and the flag.

    Printed even with `--no-errors` or `--json` (whose stdout is for scripts), so the exit
    status 1 never comes without its reason.
    """
    n = len(registry.errors)
    lines = [f"error: {n} plugin{'s' if n != 1 else ''} failed to load (exit 1; --allow-errors to exit 0):"]
    lines += [f"  {_error_line(e)}" for e in registry.errors]
    return "\n".join(lines)


def _error_line(e: LoadError) -> str:
    """`name (value from dist, group 'repbnech'): error`; the group only when it is not repbench."""
    where = [e.value + (f" from {e.distribution}" if e.distribution else "")]
    if e.group != ENTRY_POINT_GROUP:
        where.append(f"group {e.group!r}")
    return f"{e.entry_point} ({', '.join(where)}): {e.error}"
