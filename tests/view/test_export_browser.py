"""The offline page: self-contained, within its cap, and rendered by a headless chromium."""

from __future__ import annotations

import dataclasses
import functools
import http.server
import io
import re
import shutil
import threading
from pathlib import Path

import _chromium
import _tiny_run
import numpy as np
import pytest
from _client import embedded_names
from PIL import Image

from repbench.bench.view import export, sources
from repbench.core.errors import InputError

READY = (
    "window.__viserSceneTree !== undefined && "
    "Object.keys(window.__viserSceneTree.getState()).some(k => k.startsWith('/maps/'))"
)
NAMES = "Object.keys(window.__viserSceneTree.getState())"
# viser 1.1.1's own splat geometry: a 2-component "position" attribute (a screen quad,
# client/src/Splatting/GaussianSplatsHelpers.ts), whose bounding sphere three.js computes as NaN;
# logged whenever any splat layer is drawn, whatever the data
VISER_SPLAT_WARNING = "THREE.BufferGeometry.computeBoundingSphere(): Computed radius is NaN."


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _tiny_run.shared_run(tmp_path_factory)


@pytest.fixture(scope="module")
def source(run_dir: Path) -> sources.ViewSource:
    return sources.open_run(run_dir)


def test_the_page_stays_under_its_cap_by_decimating(source: sources.ViewSource, tmp_path: Path) -> None:
    full = export.page_html(source)
    fixed = len(export.page_html(dataclasses.replace(source, maps=[])).encode())
    # a cap between the page without maps (client, ground truth, cameras) and the full page
    cap = fixed + (len(full.encode()) - fixed) // 2
    page, shown = export.export_page(source, tmp_path / "small.html", cap)
    assert page.stat().st_size <= cap
    assert any("shown (decimated" in m.layer.label for m in shown.maps)
    html = page.read_text()
    assert {f"/maps/{m.name}" for m in source.maps} <= embedded_names(html)
    # self-contained: nothing fetched from a network
    assert not re.search(r"""(src|href)=["']?https?://""", html)
    with pytest.raises(InputError, match="below the page without any map"):
        export.export_page(source, tmp_path / "tiny.html", 1000)
    assert not (tmp_path / "tiny.html").exists()


@pytest.mark.slow
@pytest.mark.skipif(
    shutil.which("chromium") is None, reason="chromium is not installed (apt-get install chromium)"
)
def test_the_page_renders_every_map_in_a_headless_browser(source: sources.ViewSource, tmp_path: Path) -> None:
    page, _ = export.export_page(source, tmp_path / "www" / "view.html")
    # viser's client refuses to start its splat-sorting worker from a file:// page (chromium: "Refused to
    # cross-origin redirects of the top-level worker script"), so the page is served by a plain static
    # file server, as a report folder would be; the page itself fetches nothing
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(page.parent))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_address[1]}/{page.name}"
        got = _chromium.open_page(
            url, tmp_path / "profile", READY, NAMES, timeout_s=240, size=(640, 480), accept=_not_blank
        )
    finally:
        httpd.shutdown()
        httpd.server_close()
    names = set(got.value)
    for m in source.maps:
        assert f"/maps/{m.name}" in names
        if len(m.layer.positions):
            assert f"/maps/{m.name}/own" in names
    assert {"/ground_truth", "/bounds"} <= names
    splats = any(m.layer.kind == "splats" for m in source.maps)
    assert [e for e in got.errors if not (splats and e.startswith(VISER_SPLAT_WARNING))] == []
    assert _not_blank(got.png)


def _not_blank(png: bytes) -> bool:
    """The middle of the view (away from viser's notices and buttons) shows the maps: its pixels
    vary well above the white background's (none) and hold hundreds of colours."""
    with Image.open(io.BytesIO(png)) as im:
        arr = np.asarray(im.convert("RGB"), np.float64)
    h, w = arr.shape[:2]
    middle = arr[int(h * 0.3) : int(h * 0.7), int(w * 0.3) : int(w * 0.7)]
    return bool(middle.std() > 10.0 and len(np.unique(middle.reshape(-1, 3), axis=0)) > 200)


def test_a_map_shown_empty_is_drawn_as_its_frame_alone(source: sources.ViewSource) -> None:
    empty = dataclasses.replace(source.maps[0].layer, positions=np.zeros((0, 3), np.float32))
    view = dataclasses.replace(source.maps[0], layer=empty, error=None)
    names = embedded_names(export.page_html(dataclasses.replace(source, maps=[view], captures=None)))
    assert f"/maps/{view.name}" in names and f"/maps/{view.name}/own" not in names


@pytest.mark.slow
def test_the_report_writes_and_links_the_page(run_dir: Path, tmp_path: Path) -> None:
    from repbench.bench.report import run_report

    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    paths = run_report.write_report(run)
    assert paths["view"] == run / "view.html"
    names = embedded_names(paths["view"].read_text())
    assert {f"/maps/{m}" for m in _tiny_run.PLUGINS} <= names
    page = paths["html"].read_text()
    assert '<a href="view.html">view.html</a>' in page
    assert not re.search(r'href="(?!maps/|view\.html")', page)
    assert "[view.html](view.html)" in paths["markdown"].read_text()
    # a map the viewer cannot load costs the page, never the report
    (run / "maps" / "octree.ot").write_bytes(b"not an octree")
    paths = run_report.write_report(run)
    assert "view" not in paths and "No 3D view: " in paths["html"].read_text()
    assert not (run / "view.html").exists()
