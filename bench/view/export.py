"""The offline page: one self-contained HTML file of the scene (viser's static export).

viser serialises the scene's messages (`server.scene.as_html()`: its built client with the
zstd-compressed scene inlined as base64), so the page needs no server and no network. The
page holds the 3D scene only (viser leaves the GUI out of a serialised scene): each map's
layer is named `/maps/<plugin>/own` in its scene tree, with a 3D label stating what is drawn
and how many of the file's elements. The error-coloured copies are left out of the page.

Size cap: the page must stay under `max_bytes` (default `DEFAULT_MAX_BYTES`). When the first
page is larger, every map is decimated by the same fraction until it fits (the camera images
are dropped first when even the page without maps is over the cap); the labels say how many
elements each map shows.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from repbench.bench.view.layers import shrink
from repbench.bench.view.scene import draw
from repbench.bench.view.serve import local_server
from repbench.bench.view.sources import ViewSource
from repbench.core.atomic import write_text
from repbench.core.errors import InputError

#: the default size cap of an exported page, bytes (viser's client alone is about 0.8 MB)
DEFAULT_MAX_BYTES = 16_000_000
#: decimation rounds before the export gives up
MAX_ROUNDS = 6


def _labels(server: object, source: ViewSource) -> None:
    scene = server.scene  # type: ignore[attr-defined]
    for view in source.maps:
        pos = view.layer.positions
        top = pos.max(0) if len(pos) else np.zeros(3, np.float32)
        scene.add_label(f"/maps/{view.name}/label", f"{view.name}: {view.layer.label}", position=tuple(top))


def page_html(source: ViewSource, *, images: bool = True) -> str:
    """The scene of `source` as one standalone HTML page (a private server on 127.0.0.1,
    stopped before returning)."""
    with local_server() as server:
        draw(server, source, error_layers=False, images=images)
        _labels(server, source)
        return str(server.scene.as_html())


def _shrunk(source: ViewSource, fraction: float) -> ViewSource:
    maps = [dataclasses.replace(m, layer=shrink(m.layer, fraction), error=None) for m in source.maps]
    return dataclasses.replace(source, maps=maps)


def export_page(
    source: ViewSource, out: str | os.PathLike[str], max_bytes: int = DEFAULT_MAX_BYTES
) -> tuple[Path, ViewSource]:
    """Write the page to `out` (atomically) within `max_bytes`; return it and what it shows.

    Raises:
        InputError: even the smallest decimation (and no camera images) does not fit.
    """
    out = Path(out)
    html = page_html(source)
    if len(html.encode()) <= max_bytes:
        write_text(out, html)
        return out, source
    images = True
    # what decimating the maps cannot shrink: viser's client, the ground truth, the cameras
    fixed = len(page_html(dataclasses.replace(source, maps=[]), images=images).encode())
    if fixed > max_bytes:
        images = False
        fixed = len(page_html(dataclasses.replace(source, maps=[]), images=images).encode())
    if fixed > max_bytes:
        raise InputError(
            f"{out}: the cap of {max_bytes:,} bytes is below the page without any map "
            f"({fixed:,} bytes: viser's client, the ground truth and the cameras)"
        )
    fraction, shown = 1.0, source
    for _ in range(MAX_ROUNDS):
        size = len(html.encode())
        if size <= max_bytes:
            break
        # the maps' share of the page scales about linearly with the elements they keep
        fraction *= 0.9 * (max_bytes - fixed) / max(size - fixed, 1)
        shown = _shrunk(source, fraction)
        html = page_html(shown, images=images)
    if len(html.encode()) > max_bytes:
        raise InputError(f"{out}: the 3D page stays above its cap of {max_bytes:,} bytes after decimation")
    write_text(out, html)
    return out, shown


#: the page's name in a run folder, beside report.html
RUN_PAGE = "view.html"


def export_run_page(run_dir: str | os.PathLike[str], max_bytes: int = DEFAULT_MAX_BYTES) -> Path:
    """Write RUN_DIR/view.html, the run's maps as one offline 3D page (the report links it).

    Raises:
        InputError: the run has no saved map, a map cannot be loaded, or the page cannot fit.
    """
    from repbench.bench.view.sources import open_run

    run_dir = Path(run_dir)
    page, _ = export_page(open_run(run_dir), run_dir / RUN_PAGE, max_bytes)
    return page
