"""`repbench sweep`: a parameter grid over one plugin, or the rate-distortion presets of all.

Exit codes: 0 every run finished (collapsed and diverged runs are results), 1 a run failed
(its row says why), 2 bad input (a non-finite or non-positive --timeout, an unreadable
--memory-limit, an --out that is or lies under a file, another sweep running in the folder),
130 interrupted (the finished runs are kept; the message lists
the runs left, and the same command finishes them).
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from repbench.cli.main import input_errors_exit_2
from repbench.core.errors import EXIT_PLUGIN_FAILED, InputError
from repbench.core.representation import PROFILES

EXIT_INTERRUPTED = 130
DEFAULT_TIMEOUT_S = {"smoke": 300.0, "quick": 900.0, "paper": 86400.0}

# a sweep compares quality across settings; 100k points time the query well enough, and 1M
# through a NeRF costs more than its training on a CPU
SWEEP_QUERY_POINTS = 100_000


_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*$")
_UNITS = {
    "": 1,
    "b": 1,
    "k": 10**3,
    "kb": 10**3,
    "m": 10**6,
    "mb": 10**6,
    "g": 10**9,
    "gb": 10**9,
    "t": 10**12,
    "tb": 10**12,
    "kib": 2**10,
    "mib": 2**20,
    "gib": 2**30,
    "tib": 2**40,
}


def parse_memory_limit(text: str | None) -> int | None:
    """`--memory-limit` text ("8G", "512MiB", "2e9", bytes) as bytes; None when not given.

    Decimal units (k, M, G, T, with or without B) are powers of 1000, KiB/MiB/GiB/TiB of 1024.

    Raises:
        InputError: unreadable text, an unknown unit, or a limit below 1 MB.
    """
    if text is None:
        return None
    m = _SIZE.match(text)
    unit = m.group(2).lower() if m else ""
    if m is None or unit not in _UNITS:
        raise InputError(f"--memory-limit {text!r}: expected a size such as 8G, 512MiB or 2000000000 (bytes)")
    value = float(m.group(1)) * _UNITS[unit]
    if not math.isfinite(value) or value < 1e6:
        raise InputError(f"--memory-limit {text!r}: must be at least 1 MB")
    return int(value)


def check_timeout(timeout: float | None) -> None:
    """`--timeout` must be a finite number of seconds > 0 (nan or inf would turn the limit off).

    Raises:
        InputError: naming the value.
    """
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise InputError(f"--timeout must be a finite number of seconds > 0, got {timeout:g}")


def split_sets(values: Sequence[str], plugins: Sequence[str]) -> dict[str, dict[str, str]]:
    """`--set param=value` (one plugin) or `--set plugin.param=value`, grouped by plugin.

    Raises:
        InputError: malformed text, or a plugin not in this sweep.
    """
    out: dict[str, dict[str, str]] = {p: {} for p in plugins}
    for text in values:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"--set {text!r}: expected param=value or plugin.param=value")
        plugin, dot, name = key.partition(".")
        if not dot:
            if len(plugins) != 1:
                raise InputError(
                    f"--set {text!r}: name the plugin (plugin.param=value) when sweeping several"
                )
            plugin, name = plugins[0], key
        if plugin not in out:
            raise InputError(f"--set {text!r}: plugin {plugin!r} is not in this sweep ({', '.join(plugins)})")
        if not name:
            raise InputError(f"--set {text!r}: the parameter name is empty")
        out[plugin][name] = value
    return out


def _captures_dir(captures: Path | None) -> Path:
    if captures is not None:
        if not captures.exists():
            raise InputError(f"--captures {captures}: no such file or folder")
        return captures.resolve()
    from repbench.datasets.cache import cached_capture_dir

    return cached_capture_dir()


class _Progress:
    """One line per finished run on stderr."""

    def __init__(self, label: str = "") -> None:
        self.label = label

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        from repbench.core.metrics import format_metric

        pre = f"{self.label}: " if self.label else ""
        if kind == "start":
            skipped = len(data["skipped"])
            note = f", {skipped} already finished (skipped)" if skipped else ""
            click.echo(
                f"{pre}sweep folder {data['folder']}: {len(data['todo'])} run(s) to do{note}", err=True
            )
        elif kind == "row":
            row = data["row"]
            status = row["sweep_status"]
            what = f"FAILED: {row.get('error')}" if status == "failed" else status
            psnr = f", PSNR {format_metric(row.get('psnr'), 2)}" if row.get("psnr") is not None else ""
            click.echo(
                f"{pre}[{data['done']}/{data['total']}] {row['run_id']}: {what}{psnr} "
                f"({format_metric(row.get('child_wall_s'), 1)} s)",
                err=True,
            )


@click.command("sweep")
@click.argument("plugins", nargs=-1, metavar="[PLUGIN]...")
@click.option(
    "--grid",
    "grids",
    multiple=True,
    metavar="PARAM=V1,V2,...",
    help="A factor: a build parameter and its values (repeatable; the runs are the product).",
)
@click.option(
    "--paper",
    is_flag=True,
    help="tiny_nerf: the paper's grid, seed {2057,5680,7461} x lr {5e-3,5e-4,5e-5} x L {6,9,10,12}.",
)
@click.option(
    "--rate-distortion",
    "rate_distortion",
    is_flag=True,
    help="Run each plugin's preset grid over its resolution-like parameter (all plugins "
    "that declare one, or those named) and draw size against quality.",
)
@click.option(
    "--captures",
    type=click.Path(path_type=Path),
    default=None,
    help="A capture folder or tiny_nerf_data.npz (default: the cached R2D2 capture).",
)
@click.option(
    "--profile",
    type=click.Choice(PROFILES),
    default=None,
    help="Base params of every run (default quick; paper with --paper).",
)
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="[PLUGIN.]PARAM=VALUE",
    help="A fixed build parameter of every run (repeatable).",
)
@click.option("--timeout", type=float, default=None, help="Seconds each run may take (default by profile).")
@click.option(
    "--memory-limit",
    "memory_limit",
    default=None,
    metavar="SIZE",
    help="Memory each run may use, e.g. 8G or 512MiB; a run over it fails (default: the harness's).",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Sweep folder (default sweeps/<plugin>-<settings hash>); the same folder resumes.",
)
@click.option(
    "--executor",
    type=click.Choice(("local", "ray")),
    default="local",
    show_default=True,
    help="local: a pool on this machine; ray: Ray tasks (pip install 'repbench[ray]').",
)
@click.option("--workers", type=int, default=None, help="Runs at a time (default: the CPU cores).")
@click.option("--address", default=None, help="Ray cluster: auto or HOST:PORT (default: start a local Ray).")
@click.option("--retry-failed", is_flag=True, help="Run again the runs that failed before.")
@click.option("--json", "as_json", is_flag=True, help="Print the tables as JSON on stdout.")
@input_errors_exit_2
def sweep_cmd(
    plugins: tuple[str, ...],
    grids: tuple[str, ...],
    paper: bool,
    rate_distortion: bool,
    captures: Path | None,
    profile: str | None,
    sets: tuple[str, ...],
    timeout: float | None,
    memory_limit: str | None,
    out: Path | None,
    executor: str,
    workers: int | None,
    address: str | None,
    retry_failed: bool,
    as_json: bool,
) -> None:
    """Run PLUGIN over a grid of its build parameters; resumable (finished runs are skipped).

    \b
    Examples:
      repbench sweep voxel_carving --grid resolution=32,64,128
      repbench sweep tiny_nerf --paper --workers 2
      repbench sweep --rate-distortion --out sweeps/rd
    """
    from repbench.bench.harness import MeasureOptions
    from repbench.bench.sweep import make_spec, paper_grid_texts, parse_grid
    from repbench.core.registry import load_registry

    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    check_timeout(timeout)
    memory_limit_bytes = parse_memory_limit(memory_limit)
    if address and executor != "ray":
        raise InputError("--address is for --executor ray")
    if rate_distortion and (grids or paper):
        raise InputError("--rate-distortion runs preset grids; leave out --grid and --paper")
    registry = load_registry()
    if rate_distortion:
        _rate_distortion(
            registry,
            plugins,
            sets,
            captures,
            profile or "quick",
            timeout,
            memory_limit_bytes,
            out,
            executor,
            workers,
            address,
            retry_failed,
            as_json,
        )
        return
    if len(plugins) != 1:
        raise InputError("give exactly one PLUGIN to sweep (or --rate-distortion)")
    name = plugins[0]
    rep_cls = registry.get(name)
    if paper:
        if name != "tiny_nerf":
            raise InputError("--paper is the paper's tiny_nerf grid; it needs PLUGIN tiny_nerf")
        if grids:
            raise InputError("--paper sets the grid; leave out --grid")
        grid = paper_grid_texts()
    else:
        grid = parse_grid(grids)
    profile = profile or ("paper" if paper else "quick")
    spec = make_spec(rep_cls, grid, split_sets(sets, [name])[name], profile)
    options = MeasureOptions(
        timeout_s=timeout if timeout is not None else DEFAULT_TIMEOUT_S[profile],
        query_points=SWEEP_QUERY_POINTS,
    )
    captures_dir = _captures_dir(captures)
    result = _run(
        spec, captures_dir, out, options, memory_limit_bytes, executor, workers, address, retry_failed, ""
    )
    _finish([result.folder], as_json)


def _run(
    spec: Any,
    captures_dir: Path,
    out: Path | None,
    options: Any,
    memory_limit_bytes: int | None,
    executor: str,
    workers: int | None,
    address: str | None,
    retry_failed: bool,
    label: str,
) -> Any:
    from repbench.bench.sweep import SweepInterrupted, run_sweep
    from repbench.bench.sweep_report import write_sweep_report

    try:
        result = run_sweep(
            spec,
            captures_dir,
            out,
            options,
            executor=executor,
            workers=workers,
            address=address,
            retry_failed=retry_failed,
            on_event=_Progress(label),
            memory_limit_bytes=memory_limit_bytes,
        )
    except SweepInterrupted as exc:
        write_sweep_report(exc.folder)
        left = ", ".join(exc.left) if len(exc.left) <= 40 else f"{', '.join(exc.left[:40])}, ..."
        click.echo(
            f"\ninterrupted: finished runs are saved in {exc.folder}; {len(exc.left)} left: {left}\n"
            "run the same command again to finish them",
            err=True,
        )
        sys.exit(EXIT_INTERRUPTED)
    write_sweep_report(result.folder)
    return result


def _finish(folders: list[Path], as_json: bool) -> None:
    """Print the tables (or JSON) and exit 1 when a run failed."""
    from repbench.bench.sweep import SweepFolder
    from repbench.bench.sweep_report import table1, table2
    from repbench.core.atomic import _finite

    docs, failed = [], False
    for root in folders:
        f = SweepFolder(root)
        info = f.read_info()
        t1 = table1(f.read_rows(), info)
        failed |= any(r["status"] == "failed" for r in t1)
        docs.append(
            {
                "plugin": info.get("plugin"),
                "folder": str(root),
                "key": info.get("key"),
                "table1": t1,
                "table2": table2(t1, info),
            }
        )
        if not as_json:
            click.echo(f"## {info.get('plugin')} ({root})\n")
            click.echo((root / "table2.md").read_text())
            click.echo(f"all runs: {root / 'table1.md'}; report: {root / 'report.md'}\n")
    if as_json:
        doc: Any = docs[0] if len(docs) == 1 else {"sweeps": docs}
        click.echo(json.dumps(_finite(doc), indent=2, default=str))
    if failed:
        sys.exit(EXIT_PLUGIN_FAILED)


def _rate_distortion(
    registry: Any,
    plugins: Sequence[str],
    sets: Sequence[str],
    captures: Path | None,
    profile: str,
    timeout: float | None,
    memory_limit_bytes: int | None,
    out: Path | None,
    executor: str,
    workers: int | None,
    address: str | None,
    retry_failed: bool,
    as_json: bool,
) -> None:
    from repbench.bench.harness import MeasureOptions
    from repbench.bench.sweep import check_out_path, format_value, make_spec, rate_distortion_grid
    from repbench.bench.sweep_report import write_rate_distortion
    from repbench.core.errors import ParamError

    names = list(dict.fromkeys(plugins)) or [
        n for n in registry.names() if rate_distortion_grid(registry.get(n))
    ]
    if not names:
        raise InputError("no registered plugin declares a rate-distortion grid")
    fixed = split_sets(sets, names)
    specs = {}
    for n in names:
        cls = registry.get(n)
        preset = rate_distortion_grid(cls)
        if preset is None:
            raise InputError(f"{n} declares no rate-distortion preset (class attribute rate_distortion)")
        grid = {k: [format_value(v) for v in vs] for k, vs in preset.items()}
        try:
            specs[n] = make_spec(cls, grid, fixed[n], profile)
        except ParamError as exc:
            if plugins:
                raise
            # a preset that no longer matches the plugin's params must not stop the others
            click.echo(f"skipping {n}: its rate-distortion preset does not fit its params ({exc})", err=True)
    options = MeasureOptions(
        timeout_s=timeout if timeout is not None else DEFAULT_TIMEOUT_S[profile],
        query_points=SWEEP_QUERY_POINTS,
    )
    captures_dir = _captures_dir(captures)
    root = out if out is not None else Path("sweeps") / f"rate-distortion-{profile}"
    check_out_path(root)
    folders = {
        n: _run(
            s,
            captures_dir,
            root / n,
            options,
            memory_limit_bytes,
            executor,
            workers,
            address,
            retry_failed,
            n,
        ).folder
        for n, s in specs.items()
    }
    paths = write_rate_distortion(root, folders)
    if not as_json:
        click.echo(f"rate-distortion: {paths.get('figure', paths['report'])}", err=True)
    _finish(list(folders.values()), as_json)
