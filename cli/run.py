"""`repbench run` and `repbench report`.

`run` builds every selected plugin on one capture set (`bench.run.run_benchmark`), prints a
table and writes the report. Exit codes: 0 all plugins finished (measured, or not applicable
to the capture: `Representation.not_applicable`), 1 one or more failed (their
rows say why) or the report could not be written (the rows are kept), 2 bad input (checked
before any child starts: options, parameters, CUDA devices, the capture set), 130
interrupted (run.json then says "interrupted": true).
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path

import click

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.results import ResultRow, check_can_create, encode_row, is_failure
from repbench.bench.run import (
    check_cuda_devices,
    default_workers,
    os_reason,
    plugin_params,
    run_benchmark,
    select_plugins,
    write_report_or_reason,
)
from repbench.cli import options as opts
from repbench.cli.online import online_from_options, online_options
from repbench.cli.progress import ProgressPrinter
from repbench.core import registry as _registry
from repbench.core.atomic import finite_or_none
from repbench.core.errors import EXIT_PLUGIN_FAILED, InputError


@click.command("run")
@opts.capture_options
@opts.capture_layout_options
@click.option(
    "--plugin", "plugins", multiple=True, help="Plugin to run (repeatable); default: all registered."
)
@opts.set_option
@opts.profile_option("quick", "quick: the whole run in minutes on a 2-core CPU; paper: the paper's protocol.")
@opts.limit_options("plugin")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Plugins built at once, each in its own process (default: the usable CPU cores over "
    "the most threads one plugin uses; 1 measures every plugin alone).",
)
@online_options
@opts.out_option("Run folder (default: runs/<timestamp>).")
@opts.json_option("Print the results as JSON on stdout.")
@opts.input_errors_exit_2
def run_cmd(
    captures: Path | None,
    obj: str | None,
    capture_format: str | None,
    capture_split: Path | None,
    plugins: tuple[str, ...],
    sets: tuple[str, ...],
    profile: str,
    timeout: float | None,
    memory_limit: int | None,
    workers: int | None,
    online: bool,
    clock: str | None,
    fps: float | None,
    checkpoint_every: int | None,
    batch_baseline: bool | None,
    out: Path | None,
    as_json: bool,
) -> None:
    """Build and measure every registered representation on one capture set.

    With --online each map is built frame by frame along the capture's path instead (the
    plugins without an online mode are `not applicable`).
    """
    registry = _registry.load_registry()
    classes = select_plugins(registry, plugins)
    overrides = opts.group_sets(sets, list(classes), registry, "run")
    params = {n: plugin_params(cls, profile, overrides[n]) for n, cls in classes.items()}
    check_cuda_devices(params)
    streaming = online_from_options(online, clock, fps, checkpoint_every, batch_baseline)
    split = None if capture_split is None else str(capture_split.resolve())
    options = MeasureOptions.for_profile(
        profile, timeout, online=streaming, capture_format=capture_format, capture_split=split
    )
    run_dir = out if out is not None else Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    check_can_create(run_dir)
    try:
        captures_dir = opts.resolve_captures(captures, obj)  # may render the default capture first
        rows = run_benchmark(
            classes,
            params,
            captures_dir,
            run_dir,
            options,
            profile=profile,
            memory_limit_bytes=memory_limit,
            on_event=ProgressPrinter(),
            workers=workers if workers is not None else default_workers(classes, params),
        )
    except KeyboardInterrupt:
        where = f": the finished rows are in {run_dir}" if (run_dir / "run.json").is_file() else ""
        click.echo(f"\ninterrupted{where}", err=True)
        sys.exit(opts.EXIT_INTERRUPTED)
    _print_results(run_dir, rows, as_json)


def _print_results(run_dir: Path, rows: list[ResultRow], as_json: bool) -> None:
    """Write the report, print the rows (table or JSON); exit 1 when a plugin or the report failed."""
    report_error = write_report_or_reason(run_dir)
    if as_json:
        click.echo(results_json(run_dir, rows))
    else:
        from repbench.bench.report.run_report import format_table

        click.echo(format_table(rows))
        click.echo(f"\nrun folder: {run_dir}")
        if report_error is None:
            click.echo(f"report: {run_dir / 'report.html'}")
    if report_error is not None:
        click.echo(f"error: the report was not written ({report_error}); the rows are in {run_dir}", err=True)
    # a not-applicable row is an answer, not a failure
    if report_error is not None or any(is_failure(r) for r in rows):
        sys.exit(EXIT_PLUGIN_FAILED)


def results_json(run_dir: Path, rows: list[ResultRow]) -> str:
    """The rows as strict JSON (infinite values null and listed under "infinite")."""
    doc = {"run_dir": str(run_dir), "results": [encode_row(r) for r in rows]}
    return json.dumps(finite_or_none(doc), indent=2, default=str)


@click.command("report")
@click.argument("run_dir", type=click.Path(path_type=Path))
@opts.json_option("Print the written paths as JSON on stdout.")
@opts.input_errors_exit_2
def report_cmd(run_dir: Path, as_json: bool) -> None:
    """Write report.md and a self-contained report.html for RUN_DIR (a suite folder: its case
    reports and suite.md, suite.html)."""
    from repbench.bench.report.run_report import write_report
    from repbench.bench.sweeps.suite import is_suite_folder, write_suite_pages

    suite = is_suite_folder(run_dir)
    if not suite and not (run_dir / "run.json").is_file():
        raise InputError(f"{run_dir}: not a run folder (no run.json) nor a suite folder")
    try:
        paths = {p.name: p for p in write_suite_pages(run_dir)} if suite else write_report(run_dir)
    except OSError as exc:
        click.echo(f"error: the report was not written ({os_reason(exc)})", err=True)
        sys.exit(EXIT_PLUGIN_FAILED)
    if as_json:
        click.echo(json.dumps({k: str(v) for k, v in paths.items()}, indent=2))
    else:
        for p in paths.values():
            click.echo(str(p))
