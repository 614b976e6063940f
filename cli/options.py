"""What `repbench run` and `repbench sweep` share: their options, and the checks behind them.

One `--set` grammar (`group_sets`), one timeout check (`check_timeout`), one memory-size
parser (`parse_memory_size`, binary units as the harness's messages use), one capture
resolution (`resolve_captures`), and the click options both commands take, each declared once.
Bad input leaves as a message and exit code 2: click's own for a bad option value, an
`InputError`'s through `input_errors_exit_2` for everything checked later.
"""

from __future__ import annotations

import errno
import functools
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar, cast

import click

from repbench.core.errors import EXIT_BAD_INPUT, InputError
from repbench.core.registry import Registry
from repbench.core.representation import PROFILES

F = TypeVar("F", bound=Callable[..., Any])

# the exit code of a command stopped by Ctrl-C (128 + SIGINT, as shells use)
EXIT_INTERRUPTED = 130
# how `--scene S` reaches a command's `obj` (and how a scene capture names its subject)
SCENE_PREFIX = "scene:"


# the OS errors of writing where nothing can be written: the user's to fix (exit 2), not a bug
_NO_ROOM = (errno.ENOSPC, errno.EROFS, errno.EDQUOT)


def input_errors_exit_2(func: F) -> F:
    """Turn an `InputError`, or a full or read-only filesystem met while writing, into its
    message on stderr and exit code 2. What was written atomically stays whole (run folders and
    sweeps keep their finished rows; a capture writes nothing)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except InputError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except OSError as exc:
            if exc.errno not in _NO_ROOM:
                raise
            where = exc.filename or "the output folder"
            click.echo(
                f"error: {where}: cannot write ({exc.strerror}); what finished is kept whole: free "
                "some space (or choose a writable --out) and run the same command again",
                err=True,
            )
            sys.exit(EXIT_BAD_INPUT)

    return wrapper  # type: ignore[return-value]


# ----------------------------------------------------------------------------- values
_SIZE = re.compile(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(i?[bB])?\s*")
_SIZE_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
# a limit below this cannot hold a Python process at all: a unit left out, not a limit
MIN_MEMORY_BYTES = 2**20


def parse_memory_size(text: str) -> int:
    """Bytes from "8589934592", "8G", "512M", "1.5GB", "512MiB", "64k", "2e9".

    Units are binary (K = 2**10, M = 2**20, G = 2**30, T = 2**40), with or without "B" or
    "iB": the unit the harness's memory messages use ("memory limit of 8 GiB exceeded").

    Raises:
        InputError: not a size, or less than 1 MiB.
    """
    m = _SIZE.fullmatch(text)
    if m is None:
        raise InputError(f"--memory-limit {text!r}: expected bytes or a size such as 8G, 512MiB")
    value = float(m.group(1)) * _SIZE_UNITS[m.group(2).upper()]
    if not math.isfinite(value) or value < MIN_MEMORY_BYTES:
        raise InputError(f"--memory-limit {text!r}: must be at least 1 MiB")
    return int(value)


def check_timeout(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """click callback of `--timeout`: a finite number of seconds > 0 (nan or inf would turn it off)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"must be a finite number of seconds > 0, got {value!r}")
    return value


def check_memory_limit(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    """click callback of `--memory-limit`: bytes, or the harness's default when not given.

    The default is `harness.default_memory_limit_bytes()` (a share of this machine's RAM; None
    where the total is unknown, and then there is no limit).
    """
    if value is None:
        from repbench.bench.harness.parent import default_memory_limit_bytes

        return default_memory_limit_bytes()
    try:
        return parse_memory_size(value)
    except InputError as exc:
        raise click.BadParameter(str(exc).split(": ", 1)[-1]) from None


def group_sets(
    values: Sequence[str], selected: Sequence[str], registry: Registry, scope: str
) -> dict[str, dict[str, str]]:
    """`--set plugin.param=value` texts grouped by plugin: {plugin: {param: value text}}.

    `--set param=value` (no plugin) is allowed when one plugin is selected. The values stay
    text; the plugin's `Params.from_strings` reads them and names the field on a bad one.

    Args:
        values: the `--set` texts.
        selected: the plugins of this command (every one gets an entry, {} when not set).
        registry: names an unknown plugin's alternatives.
        scope: "run" or "sweep", for the messages.

    Raises:
        InputError: malformed text, an unknown plugin, or a plugin not selected.
    """
    out: dict[str, dict[str, str]] = {p: {} for p in selected}
    for text in values:
        plugin, name, value = _split_set(text, selected, scope)
        if plugin not in out:
            registry.get(plugin)  # an unknown plugin lists the available ones
            raise InputError(
                f"--set {text!r}: plugin {plugin!r} is not in this {scope} ({', '.join(selected)})"
            )
        out[plugin][name] = value
    return out


def _split_set(text: str, selected: Sequence[str], scope: str) -> tuple[str, str, str]:
    """(plugin, param, value) of one `--set` text."""
    key, sep, value = text.partition("=")
    key = key.strip()
    plugin, dot, name = key.partition(".")
    if not sep or not key or (dot and not (plugin and name)):
        raise InputError(f"--set {text!r}: expected plugin.param=value (or param=value with one plugin)")
    if dot:
        return plugin, name, value
    if len(selected) != 1:
        raise InputError(f"--set {text!r}: name the plugin (plugin.param=value) when the {scope} has several")
    return selected[0], key, value


def resolve_captures(captures: Path | None, obj: str | None) -> Path:
    """The capture folder: `--captures`, else the cached capture of `--object` or `--scene`
    (rendered if absent; `capture_options` passes `--scene S` as obj = "scene:S").

    Raises:
        InputError: both given, a `--captures` path that does not exist, a bad scene.
    """
    if captures is not None and obj is not None:
        raise InputError("give --captures or --object/--scene, not both")
    if captures is not None:
        if not captures.exists():
            raise InputError(f"--captures {captures}: no such file or folder")
        return captures.resolve()
    from repbench.datasets.cache import cached_capture_dir

    if obj is not None and obj.startswith(SCENE_PREFIX):
        return cached_capture_dir(scene=obj[len(SCENE_PREFIX) :])
    return cached_capture_dir(obj or "r2d2.urdf")


# ----------------------------------------------------------------------------- options
class _MemoryLimitOption(click.Option):
    """`--memory-limit`, whose help shows this machine's default (computed only for --help)."""

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        record = super().get_help_record(ctx)
        if record is None:
            return None
        from repbench.bench.harness.parent import DEFAULT_MEMORY_FRACTION, default_memory_limit_bytes

        limit = default_memory_limit_bytes()
        here = f"{limit / 1024**3:.1f}G here" if limit else "no limit here: the total is unknown"
        return record[0], f"{record[1]}  [default: {DEFAULT_MEMORY_FRACTION:.0%} of RAM, {here}]"


def _apply(func: F, *decorators: Callable[[F], F]) -> F:
    """`func` under `decorators`, the first outermost (as when written above it)."""
    for decorator in reversed(decorators):
        func = decorator(func)
    return func


def capture_layout_options(func: F) -> F:
    """`--format LAYOUT` and `--split FILE`: how to read a recorded capture (`load_captures`)."""
    from repbench.datasets.formats import FORMATS

    return _apply(
        func,
        click.option(
            "--format",
            "capture_format",
            type=click.Choice(FORMATS),
            default=None,
            help="Layout of --captures (default: recognised from its files).",
        ),
        click.option(
            "--split",
            "capture_split",
            type=click.Path(path_type=Path, dir_okay=False, exists=True),
            default=None,
            help="Split file of a TUM, Replica or ScanNet sequence (default: its repbench_split.json, "
            "else every k-th frame held out).",
        ),
    )


def capture_options(func: F) -> F:
    """`--captures PATH`, `--object NAME` or `--scene NAME_OR_FILE` (one of them; `resolve_captures`).

    The command takes no `scene` parameter: `--scene S` reaches it as obj = "scene:S" (the
    `metadata["object"]` of a scene capture), so every command with these options gets
    `--scene` without a change of its own.
    """

    @functools.wraps(func)
    def with_scene(*args: Any, scene: str | None = None, **kwargs: Any) -> Any:
        if scene is not None:
            if kwargs.get("obj") is not None:
                # a usage error (exit 2): this wrapper runs outside the command's InputError guard
                raise click.UsageError(f"--scene {scene!r} and --object {kwargs['obj']!r}: give one of them")
            kwargs["obj"] = SCENE_PREFIX + scene
        return func(*args, **kwargs)

    return _apply(
        cast(F, with_scene),
        click.option(
            "--captures",
            "captures",
            type=click.Path(path_type=Path),
            default=None,
            help="A capture folder (transforms.json, Blender, TUM RGB-D, Replica, ScanNet export) or tiny_nerf_data.npz.",
        ),
        click.option(
            "--object",
            "obj",
            default=None,
            help="A pybullet_data name or object file to capture (cached); default r2d2.urdf.",
        ),
        click.option(
            "--scene",
            "scene",
            default=None,
            help="A scene preset (tabletop, room, r2d2) or a .json/.toml scene file to capture (cached).",
        ),
    )


def profile_option(default: str | None, help: str) -> Callable[[F], F]:
    """`--profile smoke|quick|paper`: the plugins' base params."""
    return click.option(
        "--profile", type=click.Choice(PROFILES), default=default, show_default=default is not None, help=help
    )


def set_option(func: F) -> F:
    """`--set [PLUGIN.]PARAM=VALUE`, repeatable (`group_sets`)."""
    return click.option(
        "--set",
        "sets",
        multiple=True,
        metavar="[PLUGIN.]PARAM=VALUE",
        help="Override a build parameter (repeatable; PLUGIN. may be left out when there is one plugin).",
    )(func)


def timeout_help(what: str) -> str:
    """The `--timeout` help of each `what`: both time limits, with the harness's numbers."""
    from repbench.bench.harness.job import DEFAULT_TIMEOUT_S, EXPECTED_COST_FACTOR, WALL_BACKSTOP_FACTOR

    defaults = ", ".join(f"{v:g} {k}" for k, v in DEFAULT_TIMEOUT_S.items())
    return (
        f"CPU seconds each {what} may use, per thread it may use (its threads param when above 0, "
        f"else its resources.cpus), so a loaded machine does not kill it; default: {defaults}, or "
        f"{EXPECTED_COST_FACTOR:g}x the plugin's declared expected_cpu_s per thread when more. A "
        f"wall-clock backstop of {WALL_BACKSTOP_FACTOR:g}x this limit ends a {what} that sleeps or "
        "hangs. Over either, the row fails and says which."
    )


def limit_options(what: str) -> Callable[[F], F]:
    """`--timeout SECONDS` and `--memory-limit SIZE` of each `what` ("plugin", "run")."""

    def decorate(func: F) -> F:
        return _apply(
            func,
            click.option(
                "--timeout",
                "timeout",
                type=float,
                default=None,
                metavar="SECONDS",
                callback=check_timeout,
                help=timeout_help(what),
            ),
            click.option(
                "--memory-limit",
                "memory_limit",
                cls=_MemoryLimitOption,
                default=None,
                metavar="SIZE",
                callback=check_memory_limit,
                help=f"Resident memory each {what} may use, bytes or e.g. 8G, 512MiB; over it the {what} fails.",
            ),
        )

    return decorate


def out_option(help: str) -> Callable[[F], F]:
    """`--out FOLDER`."""
    return click.option("--out", "out", type=click.Path(path_type=Path), default=None, help=help)


def json_option(help: str) -> Callable[[F], F]:
    """`--json`: machine-readable output on stdout."""
    return click.option("--json", "as_json", is_flag=True, help=help)
