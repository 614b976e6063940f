"""`repbench run` and `repbench report`.

`run` builds every selected plugin on one capture set, each in its own process
(`core.harness`), writes each row to the run folder as it exists (`core.results`), prints a
table and writes the report (`core.report`). Exit codes: 0 all plugins finished, 1 one or more
failed (their rows say why) or the report could not be written (the rows are kept), 2 bad
input (checked before any child starts: options, parameters, CUDA devices, the capture set),
130 interrupted (run.json then says "interrupted": true).
"""

from __future__ import annotations

import functools
import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import click

from repbench.bench.results import check_can_create
from repbench.core.errors import EXIT_PLUGIN_FAILED, InputError, ParamError
from repbench.core.registry import Registry, load_registry
from repbench.core.representation import PROFILES, Representation


def input_errors_exit_2(func: Callable[..., Any]) -> Callable[..., Any]:
    """`repbench.cli.main.input_errors_exit_2`, imported when called.

    cli/main.py imports this module to register the commands, so importing it here at load
    time would be circular.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from repbench.cli.main import input_errors_exit_2 as wrap

        return wrap(func)(*args, **kwargs)

    return wrapper


# per-plugin time limits when --timeout is not given: generous, a hang still ends
DEFAULT_TIMEOUT_S = {"smoke": 300.0, "quick": 900.0, "paper": 86400.0}
# the exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells and `repbench sweep` use)
EXIT_INTERRUPTED = 130

_SIZE_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def parse_memory_size(text: str) -> int:
    """Bytes from "8589934592", "8G", "512M", "1.5GB", "64KiB" (binary units: G = 2**30).

    Raises:
        InputError: not a positive finite size.
    """
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", text)
    if m is None:
        raise InputError(f"--memory-limit {text!r}: expected bytes or a size like 8G, 512M")
    value = float(m.group(1)) * _SIZE_UNITS[m.group(2).upper()]
    if not math.isfinite(value) or value < 1:
        raise InputError(f"--memory-limit {text!r}: must be a positive size")
    return int(value)


def check_timeout(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """click callback of `--timeout`: a finite number of seconds > 0 (nan would disable it)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"must be a finite number of seconds > 0, got {value!r}")
    return value


def check_memory_limit(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    """click callback of `--memory-limit`: bytes, or None for the default."""
    if value is None:
        return None
    try:
        return parse_memory_size(value)
    except InputError as exc:
        raise click.BadParameter(str(exc).split(": ", 1)[-1]) from None


class _MemoryLimitOption(click.Option):
    """`--memory-limit`, whose help shows this machine's default (computed only for --help)."""

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        record = super().get_help_record(ctx)
        if record is None:
            return None
        from repbench.bench.harness import DEFAULT_MEMORY_FRACTION, default_memory_limit_bytes

        limit = default_memory_limit_bytes()
        here = f"{limit / 1024**3:.1f}G here" if limit else "no limit here: the total is unknown"
        return record[0], f"{record[1]}  [default: {DEFAULT_MEMORY_FRACTION:.0%} of RAM, {here}]"


def check_cuda_devices(params: dict[str, Any]) -> None:
    """Refuse a CUDA device when torch sees none, before any child starts.

    Args:
        params: plugin name -> its `RepParams`; any field named `device` whose value starts
            with "cuda" ("cuda", "cuda:1") needs `torch.cuda.is_available()`.

    Raises:
        ParamError: naming the plugin, the value and why.
    """
    wanted = [
        (name, str(value))
        for name, p in params.items()
        if isinstance(value := getattr(p, "device", None), str) and value.strip().lower().startswith("cuda")
    ]
    if not wanted:
        return
    try:
        import torch
    except ImportError:
        reason = "torch is not installed"
    else:
        if torch.cuda.is_available():
            return
        reason = (
            "this torch has no CUDA support"
            if torch.version.cuda is None
            else "torch.cuda.is_available() is False (no CUDA device or driver)"
        )
    name, value = wanted[0]
    raise ParamError(f"{name}.device={value}: CUDA is not available: {reason}; use device=cpu")


def parse_sets(values: Sequence[str], registry: Registry, selected: list[str]) -> dict[str, dict[str, str]]:
    """Group `--set plugin.param=value` options by plugin.

    Raises:
        InputError: malformed text, an unknown plugin, or a plugin not in this run.
    """
    out: dict[str, dict[str, str]] = {}
    for text in values:
        key, sep, value = text.partition("=")
        plugin, dot, name = key.strip().partition(".")
        if not sep or not dot or not plugin or not name:
            raise InputError(f"--set {text!r}: expected plugin.param=value")
        registry.get(plugin)  # an unknown plugin lists the available ones
        if plugin not in selected:
            raise InputError(f"--set {text!r}: plugin {plugin!r} is not in this run ({', '.join(selected)})")
        out.setdefault(plugin, {})[name] = value
    return out


def plugin_params(cls: type[Representation], profile: str, overrides: dict[str, str]) -> Any:
    """The profile's params of `cls` with `--set` overrides applied (validated; errors name the key)."""
    import dataclasses

    base = cls.profile_params(profile)
    if not overrides:
        return base
    parsed = cls.Params.from_strings(overrides, owner=cls.name)
    return dataclasses.replace(base, **{k: getattr(parsed, k) for k in overrides})


def resolve_captures(captures: Path | None, obj: str | None) -> Path:
    """The capture folder: `--captures`, else the cached capture of `--object` (generated if absent)."""
    if captures is not None and obj is not None:
        raise InputError("give --captures or --object, not both")
    if captures is not None:
        if not captures.exists():
            raise InputError(f"--captures {captures}: no such file or folder")
        return captures.resolve()
    from repbench.datasets.cache import cached_capture_dir

    return cached_capture_dir(obj or "r2d2.urdf")


class _Progress:
    """Stage updates on stderr: a live line on a terminal, nothing extra otherwise."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.index = 0
        self.tty = sys.stderr.isatty()

    def start(self, name: str) -> None:
        self.index += 1
        self._line(f"[{self.index}/{self.total}] {name}: starting")

    def __call__(self, name: str, stage: str, elapsed: float) -> None:
        self._line(f"[{self.index}/{self.total}] {name}: {stage} ({elapsed:.0f} s)")

    def done(self, row: dict[str, Any]) -> None:
        from repbench.core.metrics import format_metric

        what = "ok" if row["status"] == "ok" else f"FAILED: {row.get('error')}"
        text = f"[{self.index}/{self.total}] {row['name']}: {what} ({format_metric(row.get('child_wall_s'), 1)} s)"
        if self.tty:
            click.echo("\r\033[K" + text, err=True)
        else:
            click.echo(text, err=True)

    def _line(self, text: str) -> None:
        if self.tty:
            click.echo("\r\033[K" + text, err=True, nl=False)


@click.command("run")
@click.option(
    "--captures",
    "captures",
    type=click.Path(path_type=Path),
    help="A capture folder (transforms.json, Blender layout) or tiny_nerf_data.npz.",
)
@click.option(
    "--object",
    "obj",
    default=None,
    help="A pybullet_data name or object file to capture (cached); default r2d2.urdf.",
)
@click.option(
    "--plugin", "plugins", multiple=True, help="Plugin to run (repeatable); default: all registered."
)
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="PLUGIN.PARAM=VALUE",
    help="Override a build parameter (repeatable).",
)
@click.option(
    "--profile",
    type=click.Choice(PROFILES),
    default="quick",
    show_default=True,
    help="quick: the whole run in minutes on a 2-core CPU; paper: the paper's protocol.",
)
@click.option(
    "--timeout",
    "timeout",
    type=float,
    default=None,
    callback=check_timeout,
    help="Seconds each plugin may take (default: 300 smoke, 900 quick, 86400 paper).",
)
@click.option(
    "--memory-limit",
    "memory_limit",
    cls=_MemoryLimitOption,
    default=None,
    metavar="SIZE",
    callback=check_memory_limit,
    help="Resident memory each plugin may use, bytes or e.g. 8G, 512M; over it the plugin fails.",
)
@click.option(
    "--out",
    "out",
    type=click.Path(path_type=Path),
    default=None,
    help="Run folder (default: runs/<timestamp>).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON on stdout.")
@input_errors_exit_2
def run_cmd(
    captures: Path | None,
    obj: str | None,
    plugins: tuple[str, ...],
    sets: tuple[str, ...],
    profile: str,
    timeout: float | None,
    memory_limit: int | None,
    out: Path | None,
    as_json: bool,
) -> None:
    """Build and measure every registered representation on one capture set."""
    from repbench.bench.harness import MeasureOptions, default_memory_limit_bytes

    registry = load_registry()
    names = list(dict.fromkeys(plugins)) if plugins else registry.names()
    if not names:
        raise InputError("no representations registered; see `repbench list`")
    classes = {n: registry.get(n) for n in names}
    overrides = parse_sets(sets, registry, names)
    params = {n: plugin_params(classes[n], profile, overrides.get(n, {})) for n in names}
    check_cuda_devices(params)
    options = MeasureOptions(timeout_s=timeout if timeout is not None else DEFAULT_TIMEOUT_S[profile])
    limit = memory_limit if memory_limit is not None else default_memory_limit_bytes()

    run_dir = out if out is not None else Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    check_can_create(run_dir)
    try:
        captures_dir = resolve_captures(captures, obj)  # may render the default capture first
        rows = run_benchmark(
            classes, params, captures_dir, run_dir, options, profile=profile, memory_limit_bytes=limit
        )
    except KeyboardInterrupt:
        where = f": the finished rows are in {run_dir}" if (run_dir / "run.json").is_file() else ""
        click.echo(f"\ninterrupted{where}", err=True)
        sys.exit(EXIT_INTERRUPTED)
    report_error = write_report_or_reason(run_dir)
    if as_json:
        click.echo(_results_json(run_dir, rows))
    else:
        from repbench.bench.report import format_table

        click.echo(format_table(rows))
        click.echo(f"\nrun folder: {run_dir}")
        if report_error is None:
            click.echo(f"report: {run_dir / 'report.html'}")
    if report_error is not None:
        click.echo(f"error: the report was not written ({report_error}); the rows are in {run_dir}", err=True)
    if report_error is not None or any(r["status"] != "ok" for r in rows):
        sys.exit(EXIT_PLUGIN_FAILED)


def run_benchmark(
    classes: dict[str, type[Representation]],
    params: dict[str, Any],
    captures_dir: Path,
    run_dir: Path,
    options: Any,
    *,
    profile: str = "quick",
    memory_limit_bytes: int | None = None,
) -> list[dict[str, Any]]:
    """Run the plugins one after another into `run_dir`; returns their rows.

    The capture set is read (and validated) before the run folder is made, so bad input
    leaves nothing behind. The report is the caller's (`write_report_or_reason`). On Ctrl-C
    the run folder is marked interrupted, the report of the finished rows written, and
    `KeyboardInterrupt` raised again.
    """
    from repbench.bench.environment import collect_environment
    from repbench.bench.harness import PluginJob, run_plugin
    from repbench.bench.results import RunFolder
    from repbench.datasets.formats import load_captures

    captures = load_captures(captures_dir)
    folder = RunFolder(run_dir)
    folder.create()
    jobs = [PluginJob.from_class(classes[n], params[n]) for n in classes]
    info = _run_info(captures, captures_dir, jobs, classes, options, profile)
    folder.write_run_info({**info, "memory_limit_bytes": memory_limit_bytes, "interrupted": False})
    folder.write_environment(
        collect_environment(
            seeds={"query_points": options.seed, "captures": captures.metadata.get("seed")},
            extra={"profile": profile},
        )
    )
    _save_ground_truth_views(captures, folder, options.saved_renders)

    progress = _Progress(len(jobs))
    order = [j.name for j in jobs]
    rows: list[dict[str, Any]] = []
    try:
        for job in jobs:
            progress.start(job.name)
            row = run_plugin(
                job, captures_dir, folder.root, options, progress, memory_limit_bytes=memory_limit_bytes
            )
            folder.write_result(row, order)
            rows.append(row)
            progress.done(row)
    except KeyboardInterrupt:
        # what finished is on disk already; say the run is incomplete, report it, give up
        folder.mark_interrupted()
        if rows:
            write_report_or_reason(folder.root)
        raise
    return rows


def write_report_or_reason(run_dir: Path) -> str | None:
    """Write the run's report; None on success, else why not (a full disk, a read-only folder).

    The rows are on disk before the report is written, so a failure here loses nothing else.
    """
    from repbench.bench.report import write_report

    try:
        write_report(run_dir)
    except OSError as exc:
        return _os_reason(exc)
    return None


def _os_reason(exc: OSError) -> str:
    """The OS's words and the file, e.g. "No space left on device (RUN/report.html)"."""
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


def _run_info(
    captures: Any, captures_dir: Path, jobs: list[Any], classes: dict[str, Any], options: Any, profile: str
) -> dict[str, Any]:
    from dataclasses import asdict

    from repbench.core.metrics import constant_baselines

    targets = [captures.target_rgb(i) for i in captures.test.tolist()]
    import numpy as np

    baselines = constant_baselines(np.stack(targets), captures.background) if targets else {}
    return {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "profile": profile,
        "captures": {
            "path": str(captures_dir),
            "views": captures.num_views,
            "image_size": list(captures.image_size),
            "train": captures.train.tolist(),
            "test": captures.test.tolist(),
            "ground_truth": captures.ground_truth is not None,
            "metadata": captures.metadata,
        },
        "plugins": [
            {
                "name": j.name,
                "class": f"{j.module}.{j.qualname}",
                "params": j.params,
                "description": classes[j.name].description,
            }
            for j in jobs
        ],
        "options": asdict(options),
        "baselines": baselines,
        "render_views": captures.test.tolist()[: options.saved_renders],
    }


def _save_ground_truth_views(captures: Any, folder: Any, count: int) -> None:
    import numpy as np
    from PIL import Image

    from repbench.core.atomic import atomic_path

    for i in captures.test.tolist()[:count]:
        path = folder.render_path("ground_truth", i)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            Image.fromarray(np.round(captures.target_rgb(i) * 255).astype(np.uint8)).save(tmp, format="PNG")


def _results_json(run_dir: Path, rows: list[dict[str, Any]]) -> str:
    """The rows as strict JSON (infinite values null and listed under "infinite")."""
    from repbench.bench.results import encode_row
    from repbench.core.atomic import _finite

    doc = {"run_dir": str(run_dir), "results": [encode_row(r) for r in rows]}
    return json.dumps(_finite(doc), indent=2, default=str)


@click.command("report")
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the written paths as JSON on stdout.")
@input_errors_exit_2
def report_cmd(run_dir: Path, as_json: bool) -> None:
    """Write report.md and a self-contained report.html for RUN_DIR."""
    from repbench.bench.report import write_report

    if not (run_dir / "run.json").is_file():
        raise InputError(f"{run_dir}: not a run folder (no run.json)")
    try:
        paths = write_report(run_dir)
    except OSError as exc:
        click.echo(f"error: the report was not written ({_os_reason(exc)})", err=True)
        sys.exit(EXIT_PLUGIN_FAILED)
    if as_json:
        click.echo(json.dumps({k: str(v) for k, v in paths.items()}, indent=2))
    else:
        for p in paths.values():
            click.echo(str(p))
