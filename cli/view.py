"""`repbench view`: serve a run's maps in a local viser 3D viewer, or export them as one page."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any

import click

from repbench.cli import options as opts
from repbench.core.errors import InputError


def _interrupt(signum: int, frame: Any) -> None:
    del signum, frame
    raise KeyboardInterrupt


@click.command("view")
@click.argument("target", type=click.Path(path_type=Path))
@click.option(
    "--plugin", default=None, help="The plugin whose loader reads TARGET, when TARGET is one map file."
)
@click.option(
    "--captures",
    type=click.Path(path_type=Path),
    default=None,
    help="Capture folder for cameras, images, bounds and ground truth (default: the one run.json names).",
)
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to serve on.")
@click.option(
    "--port", default=8080, show_default=True, help="Port to serve on; the next free one when it is in use."
)
@click.option(
    "--free-space", is_flag=True, help="Also load an octree's free leaves (a toggle, off at first)."
)
@click.option(
    "--export",
    "export",
    type=click.Path(path_type=Path),
    default=None,
    help="Write a self-contained offline HTML page of the scene to this file instead of serving.",
)
@click.option(
    "--max-mb",
    type=float,
    default=16.0,
    show_default=True,
    help="Size cap of the exported page in MB (maps are decimated to fit).",
)
@opts.input_errors_exit_2
def view_cmd(
    target: Path,
    plugin: str | None,
    captures: Path | None,
    host: str,
    port: int,
    free_space: bool,
    export: Path | None,
    max_mb: float,
) -> None:
    """Show TARGET in a local 3D viewer (viser) and print its URL; Ctrl-C stops it.

    TARGET is a run folder (every saved map in its own layer, with its result row), one map
    file with --plugin NAME, or a capture folder (its cameras and ground truth). Maps are
    loaded by their plugins' own loaders and never changed: the viewer writes nothing but
    the --export page.
    """
    from repbench.bench.view import export as view_export
    from repbench.bench.view import serve, sources

    if not (max_mb > 0 and max_mb < 1e6):
        raise InputError(f"--max-mb {max_mb}: choose a size in MB above 0")

    def progress(text: str) -> None:
        click.echo(text, err=True)

    source = sources.open_target(target, plugin, captures, free_space=free_space, progress=progress)
    for note in source.notes:
        click.echo(f"note: {note}", err=True)
    if export is not None:
        if export.is_dir():
            raise InputError(
                f"--export {export}: a folder; give the page's file name, e.g. {export / 'view.html'}"
            )
        page, shown = view_export.export_page(source, export, int(max_mb * 1e6))
        for m in shown.maps:
            click.echo(f"{m.name}: {m.layer.label}", err=True)
        click.echo(f"wrote {page} ({page.stat().st_size / 1e6:.2f} MB, cap {max_mb:g} MB)")
        return
    served = serve.start(source, host, port)
    if served.port != served.asked_port:
        click.echo(f"port {served.asked_port} is in use; serving on port {served.port} instead", err=True)
    for m in source.maps:
        click.echo(f"{m.name}: {m.layer.label}", err=True)
    click.echo(f"repbench view: {len(source.maps)} map(s) at {served.url} (Ctrl-C stops)", nl=True)
    sys.stdout.flush()
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        serve.serve_until_interrupted(served)
    finally:
        signal.signal(signal.SIGTERM, previous)
