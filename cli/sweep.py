"""`repbench sweep`: a parameter grid over one plugin, the rate-distortion presets of all, or
(`--scaling`, `bench.sweeps.scaling`) every plugin on captures that grow one factor at a time.

Exit codes: 0 every run finished (collapsed and diverged runs are results), 1 a run failed
(its row says why), 2 bad input (a non-finite or non-positive --timeout, an unreadable
--memory-limit, an --out that is or lies under a file, another sweep running in the folder),
130 interrupted (the finished runs are kept; the message lists
the runs left, and the same command finishes them).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.online import OnlineOptions
from repbench.bench.report.sweep_report import table1, table2, write_rate_distortion, write_sweep_report
from repbench.bench.run import select_plugins
from repbench.bench.sweep_folder import SweepFolder
from repbench.bench.sweeps.grid import (
    SweepSpec,
    check_out_path,
    format_value,
    make_spec,
    paper_grid_texts,
    parse_grid,
    rate_distortion_grid,
    run_sweep,
)
from repbench.bench.sweeps.loop import SweepInterrupted
from repbench.bench.sweeps.scaling import (
    PyBulletSource,
    ScalingPlan,
    run_scaling,
    scaling_config,
    scaling_params,
    scaling_plan,
)
from repbench.cli import options as opts
from repbench.cli.online import online_from_options, online_options
from repbench.cli.progress import ProgressPrinter
from repbench.core import registry as _registry
from repbench.core.atomic import finite_or_none
from repbench.core.errors import EXIT_PLUGIN_FAILED, InputError, ParamError
from repbench.core.registry import Registry

# a sweep compares quality across settings; 100k points time the query well enough, and 1M
# through a NeRF costs more than its training on a CPU
SWEEP_QUERY_POINTS = 100_000


@dataclass(frozen=True)
class SweepSettings:
    """What every sweep of one `repbench sweep` command shares (all but the grid and --out).

    Attributes:
        captures, obj: `--captures` / `--object` (`options.resolve_captures`, once the grid is valid).
        profile: the base params' profile.
        sets: the `--set` texts.
        timeout: CPU seconds (per thread) each run may use; None: the profile's default
            (raised to 3x a plugin's declared cost), each with a wall-clock backstop.
        memory_limit_bytes: each run's memory limit (the harness default when not given).
        executor, workers, address, retry_failed: as `run_sweep` takes them.
        as_json: print JSON instead of the tables.
        online: every run streams its frames (`--online`); None: batch builds.
        capture_format, capture_split: `--format` and `--split` (a recorded capture's layout
            and split file, absolute); None: recognised, the folder's own split.
    """

    captures: Path | None
    obj: str | None
    profile: str
    sets: tuple[str, ...]
    timeout: float | None
    memory_limit_bytes: int | None
    executor: str
    workers: int | None
    address: str | None
    retry_failed: bool
    as_json: bool
    online: OnlineOptions | None = None
    capture_format: str | None = None
    capture_split: str | None = None

    def measure_options(self) -> MeasureOptions:
        return MeasureOptions.for_profile(
            self.profile,
            self.timeout,
            query_points=SWEEP_QUERY_POINTS,
            online=self.online,
            capture_format=self.capture_format,
            capture_split=self.capture_split,
        )

    def run_args(self, label: str, workers: int | None = None) -> dict[str, Any]:
        """The keyword arguments every sweep runner (grid, noise, scaling) takes from these
        settings, with progress printed under `label`; `workers` replaces `--workers`."""
        return {
            "executor": self.executor,
            "workers": self.workers if workers is None else workers,
            "address": self.address,
            "retry_failed": self.retry_failed,
            "on_event": ProgressPrinter(label),
            "memory_limit_bytes": self.memory_limit_bytes,
        }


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
    "--noise",
    "noise",
    multiple=True,
    metavar="LEVELS",
    help="Sweep sensor noise instead of parameters: levels such as none,low,high (models as "
    "`repbench capture --noise` takes them), each a capture of --captures rendered again "
    "(cached); every PLUGIN is built on each.",
)
@click.option(
    "--scaling",
    is_flag=True,
    help="How cost grows with the capture: every plugin (or those named) on captures of "
    "more views and larger images, one factor at a time; log-log figure and fitted exponents.",
)
@click.option(
    "--scaling-views", default=None, metavar="N,N,...", help="--scaling: view counts [25,50,100,200,400]."
)
@click.option(
    "--scaling-sizes", default=None, metavar="PX,PX,...", help="--scaling: image sides [64,128,256,512]."
)
@click.option(
    "--scaling-base",
    default=None,
    metavar="VIEWSxSIZE",
    help="--scaling: the other factor's value [100x128].",
)
@opts.capture_options
@opts.capture_layout_options
@opts.profile_option(None, "Base params of every run (default quick; paper with --paper).")
@opts.set_option
@opts.limit_options("run")
@online_options
@opts.out_option("Sweep folder (default sweeps/<plugin>-<settings hash>); the same folder resumes.")
@click.option(
    "--executor",
    type=click.Choice(("local", "ray")),
    default="local",
    show_default=True,
    help="local: a pool on this machine; ray: one Ray task per run, on a local Ray instance or "
    "the cluster of --address (pip install 'repbench[ray]').",
)
@click.option(
    "--workers",
    type=int,
    default=None,
    help="Runs at a time (default: the CPU cores); with --address Ray places runs by their resources.",
)
@click.option(
    "--address",
    default=None,
    metavar="auto|HOST:PORT|ray://HOST:PORT",
    help="Ray cluster to run on (--executor ray): auto (the cluster this machine is a node of), "
    "HOST:PORT of its head, or ray://HOST:PORT (Ray Client, from outside). Default: start a local Ray.",
)
@click.option("--retry-failed", is_flag=True, help="Run again the runs that failed before.")
@opts.json_option("Print the tables as JSON on stdout.")
@opts.input_errors_exit_2
def sweep_cmd(
    plugins: tuple[str, ...],
    grids: tuple[str, ...],
    paper: bool,
    rate_distortion: bool,
    noise: tuple[str, ...],
    scaling: bool,
    scaling_views: str | None,
    scaling_sizes: str | None,
    scaling_base: str | None,
    out: Path | None,
    **shared: Any,
) -> None:
    """Run PLUGIN over a grid of its build parameters; resumable (finished runs are skipped).

    \b
    Examples:
      repbench sweep voxel_carving --grid resolution=32,64,128
      repbench sweep tiny_nerf --paper --workers 2
      repbench sweep --rate-distortion --out sweeps/rd
      repbench sweep point_cloud tsdf --noise none,low,high --captures captures/small
      repbench sweep --scaling point_cloud tsdf --scaling-views 25,50,100
      repbench sweep --scaling tsdf octree --scaling-views 25,50,100 --online
      repbench sweep tiny_nerf --paper --executor ray --address auto

    \b
    On a Ray cluster (--executor ray --address auto, HOST:PORT or ray://HOST:PORT):
      every node needs the driver's repbench and its dependencies, same versions
      (pip install 'repbench[ray]'; the driver checks each node's repbench version and
      stops, exit 2, on a mismatch) and any third-party plugin installed. No shared
      filesystem is needed: the capture set goes to the tasks through Ray's object
      store and each run's map and renders come back to this folder. Each run asks
      Ray for its plugin's resources (CPUs, or --set threads=N when above 0; a GPU when
      the plugin can use one and the cluster has one, then device=cuda; a memory
      estimate). A lost node fails only its runs; run the command again with
      --retry-failed to redo them.
    """
    settings = _settings(shared, paper)
    kind = _kind(grids, paper, rate_distortion, noise, scaling, (scaling_views, scaling_sizes, scaling_base))
    if kind in ("noise", "scaling") and (settings.capture_format or settings.capture_split):
        # both render the capture again from its simulator recipe: a recording has none
        raise InputError(
            f"--{kind} renders simulated captures again; --format and --split are for a grid sweep"
        )
    if kind == "noise":
        _noise_sweep(plugins, noise, out, settings)
        return
    if kind == "scaling":
        plan = scaling_plan(scaling_views, scaling_sizes, scaling_base)
        _scaling(_registry.load_registry(), plugins, out, settings, plan)
        return
    registry = _registry.load_registry()
    if kind == "rate-distortion":
        _rate_distortion(registry, plugins, out, settings)
        return
    spec = _one_spec(registry, plugins, grids, paper, settings)
    folder = _run(spec, opts.resolve_captures(settings.captures, settings.obj), out, settings, "")
    _finish([folder], settings.as_json)


def _kind(
    grids: Sequence[str],
    paper: bool,
    rate_distortion: bool,
    noise: Sequence[str],
    scaling: bool,
    scaling_options: Sequence[str | None],
) -> str:
    """Which sweep the options ask for: "noise", "scaling", "rate-distortion" or "grid".

    Raises:
        InputError: options of two kinds (--noise with --scaling or a grid, --scaling with a
            grid, --scaling-* without --scaling, --rate-distortion with --grid or --paper).
    """
    if noise and scaling:
        raise InputError("--noise and --scaling are two sweeps; give one of them")
    if noise:
        if grids or paper or rate_distortion:
            raise InputError(
                "--noise sweeps the capture's noise; leave out --grid, --paper and --rate-distortion"
            )
        return "noise"
    if scaling:
        if grids or paper or rate_distortion:
            raise InputError(
                "--scaling runs its own settings; leave out --grid, --paper and --rate-distortion"
            )
        return "scaling"
    if any(scaling_options):
        raise InputError("--scaling-views, --scaling-sizes and --scaling-base need --scaling")
    if rate_distortion and (grids or paper):
        raise InputError("--rate-distortion runs preset grids; leave out --grid and --paper")
    return "rate-distortion" if rate_distortion else "grid"


def _settings(shared: dict[str, Any], paper: bool) -> SweepSettings:
    """The command's shared options, checked.

    Raises:
        InputError: --workers below 1, or --address without --executor ray.
    """
    workers, executor = shared["workers"], shared["executor"]
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if shared["address"] and executor != "ray":
        raise InputError("--address is for --executor ray")
    return SweepSettings(
        captures=shared["captures"],
        obj=shared["obj"],
        profile=shared["profile"] or ("paper" if paper else "quick"),
        sets=shared["sets"],
        timeout=shared["timeout"],
        memory_limit_bytes=shared["memory_limit"],
        executor=executor,
        workers=workers,
        address=shared["address"],
        retry_failed=shared["retry_failed"],
        as_json=shared["as_json"],
        capture_format=shared["capture_format"],
        capture_split=None if shared["capture_split"] is None else str(shared["capture_split"].resolve()),
        online=online_from_options(
            shared["online"],
            shared["clock"],
            shared["fps"],
            shared["checkpoint_every"],
            shared["batch_baseline"],
        ),
    )


def _one_spec(
    registry: Registry, plugins: Sequence[str], grids: Sequence[str], paper: bool, settings: SweepSettings
) -> SweepSpec:
    """The sweep of one PLUGIN over `--grid` factors (or the paper's grid), validated.

    Raises:
        InputError / ParamError: not one plugin, --paper misused, a bad grid or --set.
    """
    if len(plugins) != 1:
        raise InputError("give exactly one PLUGIN to sweep (or --rate-distortion)")
    name = plugins[0]
    rep_cls = registry.get(name)
    if paper:
        if name != "tiny_nerf":
            raise InputError("--paper is the paper's tiny_nerf grid; it needs PLUGIN tiny_nerf")
        if grids:
            raise InputError("--paper sets the grid; leave out --grid")
    grid = paper_grid_texts() if paper else parse_grid(grids)
    fixed = opts.group_sets(settings.sets, [name], registry, "sweep")[name]
    return make_spec(rep_cls, grid, fixed, settings.profile)


def _run(spec: SweepSpec, captures_dir: Path, out: Path | None, settings: SweepSettings, label: str) -> Path:
    """Run one sweep and write its report; returns its folder (exit 130 on Ctrl-C)."""
    try:
        result = run_sweep(
            spec,
            captures_dir,
            out,
            settings.measure_options(),
            **settings.run_args(label),
        )
    except SweepInterrupted as exc:
        write_sweep_report(exc.folder)
        left = ", ".join(exc.left) if len(exc.left) <= 40 else f"{', '.join(exc.left[:40])}, ..."
        click.echo(
            f"\ninterrupted: finished runs are saved in {exc.folder}; {len(exc.left)} left: {left}\n"
            "run the same command again to finish them",
            err=True,
        )
        sys.exit(opts.EXIT_INTERRUPTED)
    write_sweep_report(result.folder)
    return result.folder


def _finish(folders: list[Path], as_json: bool) -> None:
    """Print the tables (or JSON) and exit 1 when a run failed."""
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
        click.echo(json.dumps(finite_or_none(doc), indent=2, default=str))
    if failed:
        sys.exit(EXIT_PLUGIN_FAILED)


def _rate_distortion(
    registry: Registry, plugins: Sequence[str], out: Path | None, settings: SweepSettings
) -> None:
    """Sweep each plugin's preset grid into OUT/<plugin>, then draw them all on one figure."""
    specs = _rate_distortion_specs(registry, plugins, settings)
    root = out if out is not None else Path("sweeps") / f"rate-distortion-{settings.profile}"
    check_out_path(root)
    captures_dir = opts.resolve_captures(settings.captures, settings.obj)
    folders = {n: _run(s, captures_dir, root / n, settings, n) for n, s in specs.items()}
    paths = write_rate_distortion(root, folders)
    if not settings.as_json:
        click.echo(f"rate-distortion: {paths.get('figure', paths['report'])}", err=True)
    _finish(list(folders.values()), settings.as_json)


def _scaling(
    registry: Registry, plugins: Sequence[str], out: Path | None, settings: SweepSettings, plan: ScalingPlan
) -> None:
    """Run the scaling sweep (`bench.sweeps.scaling`) into OUT; print the exponents; exit 1 on a failed run."""
    if settings.captures is not None:
        raise InputError("--scaling makes its own captures (one per setting); use --object, not --captures")
    classes = select_plugins(registry, plugins)
    fixed = opts.group_sets(settings.sets, list(classes), registry, "sweep")
    made = {n: scaling_params(c, settings.profile, fixed[n]) for n, c in classes.items()}
    source = PyBulletSource(settings.obj or "r2d2.urdf")
    options = settings.measure_options()
    config = scaling_config(source.label, plan, options, settings.profile, settings.sets)
    try:
        result = run_scaling(
            classes,
            {n: p for n, (p, _) in made.items()},
            source,
            out if out is not None else Path("sweeps") / f"scaling-{settings.profile}",
            plan,
            options,
            config=config,
            budgeted=[n for n, (_, b) in made.items() if b],
            # one at a time by default: timings must not share the CPU
            **settings.run_args("scaling", workers=settings.workers or 1),
        )
    except SweepInterrupted as exc:
        click.echo(
            f"\ninterrupted: finished runs are saved in {exc.folder}; run the same command to finish",
            err=True,
        )
        sys.exit(opts.EXIT_INTERRUPTED)
    click.echo((result.folder / "exponents.md").read_text())
    click.echo(f"report: {result.folder / 'report.md'}")
    if any(r.get("sweep_status") == "failed" for r in result.rows):
        sys.exit(EXIT_PLUGIN_FAILED)


def _rate_distortion_specs(
    registry: Registry, plugins: Sequence[str], settings: SweepSettings
) -> dict[str, SweepSpec]:
    """The preset sweep of each named plugin (default: every one that declares a preset).

    A preset that no longer fits its plugin's params is skipped with a message when the
    plugins were not named, so it does not stop the others.

    Raises:
        InputError / ParamError: no plugin with a preset, a named plugin without one, a bad
            --set, or (named plugins) a preset that does not fit.
    """
    names = list(dict.fromkeys(plugins)) or [
        n for n in registry.names() if rate_distortion_grid(registry.get(n))
    ]
    if not names:
        raise InputError("no registered plugin declares a rate-distortion grid")
    fixed = opts.group_sets(settings.sets, names, registry, "sweep")
    specs = {}
    for n in names:
        cls = registry.get(n)
        preset = rate_distortion_grid(cls)
        if preset is None:
            raise InputError(f"{n} declares no rate-distortion preset (class attribute rate_distortion)")
        grid = {k: [format_value(v) for v in vs] for k, vs in preset.items()}
        try:
            specs[n] = make_spec(cls, grid, fixed[n], settings.profile)
        except ParamError as exc:
            if plugins:
                raise
            click.echo(f"skipping {n}: its rate-distortion preset does not fit its params ({exc})", err=True)
    return specs


def _noise_sweep(
    plugins: Sequence[str], noise: Sequence[str], out: Path | None, settings: SweepSettings
) -> None:
    """The quality-against-noise sweep (`bench.sweeps.noise`): report, figure, exit 1 on a failure."""
    from repbench.bench.report.noise_figure import noise_markdown, noise_records, write_noise_report
    from repbench.bench.run import select_plugins
    from repbench.bench.sweeps.noise import make_noise_sweep, parse_levels, run_noise_sweep

    levels = parse_levels(noise)
    registry = _registry.load_registry()
    if not plugins:
        raise InputError("--noise: name the PLUGINs to build on every level (e.g. point_cloud voxel_carving)")
    classes = select_plugins(registry, plugins)
    fixed = opts.group_sets(settings.sets, list(classes), registry, "sweep")
    sweep = make_noise_sweep(classes, levels, fixed, settings.profile)
    captures_dir = opts.resolve_captures(settings.captures, settings.obj)
    try:
        result = run_noise_sweep(
            sweep,
            captures_dir,
            out,
            settings.measure_options(),
            **settings.run_args("noise"),
        )
    except SweepInterrupted as exc:
        write_noise_report(exc.folder)
        click.echo(
            f"\ninterrupted: finished runs are saved in {exc.folder}; {len(exc.left)} left: "
            f"{', '.join(exc.left[:40])}\nrun the same command again to finish them",
            err=True,
        )
        sys.exit(opts.EXIT_INTERRUPTED)
    paths = write_noise_report(result.folder)
    records = noise_records(result.rows, SweepFolder(result.folder).read_info())
    if settings.as_json:
        doc = {"folder": str(result.folder), "noise": records, "paths": {k: str(v) for k, v in paths.items()}}
        click.echo(json.dumps(finite_or_none(doc), indent=2, default=str))
    else:
        click.echo(noise_markdown(records))
        click.echo(
            f"report: {paths['report']}" + (f"; figure: {paths['figure']}" if "figure" in paths else "")
        )
    if any(r["status"] == "failed" for r in records):
        sys.exit(EXIT_PLUGIN_FAILED)
