"""`repbench suite`: run a declared suite of cases (`bench.sweeps.suite_spec`) into one folder.

Every (case, plugin, seed) is one run of the sweep machinery (`bench.sweeps.suite`): its own
child, the folder's lock, `--workers`, `--executor ray`, `--retry-failed`; a rerun skips what
finished. Exit codes: 0 every run finished (ok or not applicable), 1 a run failed (its row
says why) or the suite's pages could not be written, 2 bad input (a suite file that does not
parse or check, named with its line or case; nothing is written), 130 interrupted (the
finished runs are kept; the same command finishes the rest).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from repbench.bench.results import is_failure
from repbench.bench.sweeps.loop import SweepInterrupted
from repbench.cli import options as opts
from repbench.cli.progress import ProgressPrinter
from repbench.core.atomic import finite_or_none
from repbench.core.errors import EXIT_PLUGIN_FAILED, InputError


@click.command("suite")
@click.argument("suite", required=False, metavar="NAME_OR_FILE")
@click.argument("out", required=False, type=click.Path(path_type=Path))
@click.option(
    "--list", "list_suites", is_flag=True, help="List the packaged suites and their cases, then exit."
)
@click.option("--cases", default=None, metavar="A,B,...", help="Run only these cases (the folder is shared).")
@click.option("--seeds", type=int, default=None, help="Seeds per case, instead of the file's (0 .. N-1).")
@opts.limit_options("run")
@click.option(
    "--executor",
    type=click.Choice(("local", "ray")),
    default="local",
    show_default=True,
    help="local: a pool on this machine; ray: one Ray task per run (pip install 'repbench[ray]').",
)
@click.option("--workers", type=int, default=None, help="Runs at a time (default: the CPU cores).")
@click.option("--address", default=None, metavar="auto|HOST:PORT", help="Ray cluster (--executor ray).")
@click.option("--retry-failed", is_flag=True, help="Run again the runs that failed before.")
@opts.json_option("Print the suite's rows and written pages as JSON on stdout.")
@opts.input_errors_exit_2
def suite_cmd(
    suite: str | None,
    out: Path | None,
    list_suites: bool,
    cases: str | None,
    seeds: int | None,
    **shared: Any,
) -> None:
    """Run the suite NAME_OR_FILE (a packaged name such as standard or smoke, or a TOML file)
    into the folder OUT: every case's capture (cached), every plugin on it, at every seed.

    \b
    Examples:
      repbench suite --list
      repbench suite smoke suites/smoke
      repbench suite standard suites/standard --workers 2
      repbench suite standard suites/standard --cases duck,room --seeds 1
      repbench suite my_suite.toml suites/mine --executor ray

    The same command resumes an interrupted suite; `repbench report OUT` writes its pages
    (suite.md, suite.html) again. docs/suite.md describes the file format.
    """
    from repbench.core.registry import load_registry

    if list_suites:
        _list(load_registry(), shared["as_json"])
        return
    if suite is None or out is None:
        raise InputError("give a suite (a packaged name or a .toml file) and OUT, or --list")
    if shared["workers"] is not None and shared["workers"] < 1:
        raise InputError(f"--workers must be >= 1, got {shared['workers']}")
    if shared["address"] and shared["executor"] != "ray":
        raise InputError("--address is for --executor ray")
    from repbench.bench.sweeps.suite_spec import load_suite

    registry = load_registry()
    names = [n.strip() for n in cases.split(",")] if cases else None
    spec = load_suite(suite, registry).select(names, seeds)
    _run(spec, registry, out, shared)


def _run(spec: Any, registry: Any, out: Path, shared: dict[str, Any]) -> None:
    """Run the suite, write its pages, print where they are; exit 1 on a failed run, 130 on Ctrl-C."""
    from repbench.bench.sweeps.suite import measure_options, run_suite, write_suite_pages

    try:
        result = run_suite(
            spec,
            registry,
            out,
            measure_options(spec, shared["timeout"]),
            executor=shared["executor"],
            workers=shared["workers"],
            address=shared["address"],
            retry_failed=shared["retry_failed"],
            on_event=ProgressPrinter(f"suite {spec.name}"),
            memory_limit_bytes=shared["memory_limit"],
        )
    except SweepInterrupted as exc:
        _pages_or_reason(write_suite_pages, exc.folder)
        click.echo(
            f"\ninterrupted: finished runs are saved in {exc.folder}; {len(exc.left)} left\n"
            "run the same command again to finish them",
            err=True,
        )
        sys.exit(opts.EXIT_INTERRUPTED)
    paths = _pages_or_reason(write_suite_pages, result.folder)
    failed = any(is_failure(r) for r in result.rows)
    if shared["as_json"]:
        doc = {"folder": str(result.folder), "ran": result.ran, "skipped": result.skipped}
        doc["paths"] = [str(p) for p in paths or []]
        click.echo(json.dumps(finite_or_none(doc), indent=2, default=str))
    else:
        click.echo(
            f"suite {spec.name}: {len(result.ran)} run(s) done, {len(result.skipped)} already finished"
        )
        for p in paths or []:
            click.echo(str(p))
    if failed or paths is None:
        sys.exit(EXIT_PLUGIN_FAILED)


def _pages_or_reason(write: Any, folder: Path) -> list[Path] | None:
    """The suite's pages written by `write(folder)`; None (and why, on stderr) when they could
    not be (a full disk): the rows are kept."""
    from repbench.bench.run import os_reason

    try:
        return list(write(folder))
    except OSError as exc:
        click.echo(
            f"error: the suite's pages were not written ({os_reason(exc)}); the rows are in {folder}",
            err=True,
        )
        return None


def _list(registry: Any, as_json: bool) -> None:
    """The packaged suites: name, description, cases (and, with --json, each case's recipe)."""
    from repbench.bench.sweeps.suite_spec import load_suite, packaged_suites

    specs = [load_suite(n, registry) for n in packaged_suites()]
    if as_json:
        doc = [
            {
                "name": s.name,
                "description": s.description,
                "cases": [{"name": c.name, "recipe": c.description(), "seeds": c.seeds} for c in s.cases],
            }
            for s in specs
        ]
        click.echo(json.dumps(doc, indent=2))
        return
    for s in specs:
        click.echo(f"{s.name}: {s.description}")
        for c in s.cases:
            click.echo(f"  {c.name}: {c.description()}; {len(c.plugins)} plugins x {c.seeds} seeds")
