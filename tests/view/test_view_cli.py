"""`repbench view`: a live server a client can read, a clean Ctrl-C, and bad input as exit 2."""

from __future__ import annotations

import itertools
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import _client
import _tiny_run
import pytest
from _client import embedded_names
from click.testing import CliRunner

from repbench.bench.results import RunFolder
from repbench.bench.view import serve
from repbench.cli.main import main
from repbench.core.errors import EXIT_BAD_INPUT, InputError

MAPS = ("point_cloud", "poisson_mesh", "voxel_carving", "octree", "tsdf", "gaussian_splats", "tiny_nerf")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _tiny_run.shared_run(tmp_path_factory)


def _view(*args: str) -> object:
    return CliRunner().invoke(main, ["view", *args], catch_exceptions=False)


def _lines(stream: object, out: queue.Queue[str]) -> None:
    for line in iter(stream.readline, ""):  # type: ignore[attr-defined]
        out.put(line)


def _wait_for(lines: queue.Queue[str], needle: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        if needle in line:
            return line
    raise TimeoutError(f"no line with {needle!r} within {timeout_s} s")


@pytest.mark.slow
def test_view_serves_every_map_and_stops_on_ctrl_c(run_dir: Path) -> None:
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    taken = busy.getsockname()[1]
    code = "from repbench.cli.main import main; main()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "view", str(run_dir), "--port", str(taken)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    out: queue.Queue[str] = queue.Queue()
    err: queue.Queue[str] = queue.Queue()
    for stream, q in ((proc.stdout, out), (proc.stderr, err)):
        threading.Thread(target=_lines, args=(stream, q), daemon=True).start()
    try:
        line = _wait_for(out, "Ctrl-C stops", 240)
        url = line.split(" at ", 1)[1].split()[0]
        assert not url.endswith(f":{taken}"), "it served on the port that was in use"
        said = "".join(list(err.queue))
        assert f"port {taken} is in use; serving on port {url.rsplit(':', 1)[1]} instead" in said
        names = _client.scene_names(url)
        for name in MAPS:
            assert f"/maps/{name}" in names
        for name in MAPS[:-1]:  # tiny_nerf trained 3 steps has no surface to draw
            assert f"/maps/{name}/own" in names and f"/maps/{name}/error" in names
        assert {"/ground_truth", "/bounds"} <= names
        assert any(n.startswith("/cameras/train/") for n in names)
        assert any(n.startswith("/cameras/test/") for n in names)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        busy.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):  # nothing of its session is left running
        os.killpg(proc.pid, 0)
    assert "Traceback" not in "".join(list(err.queue))


def test_a_busy_port_gives_the_next_free_one() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        assert not serve.port_is_free("127.0.0.1", taken)
        assert serve.free_port("127.0.0.1", taken) > taken
    with pytest.raises(InputError, match=r"1\.\.65535"):
        serve.free_port("127.0.0.1", 70000)


def _refused(res: object, *needles: str) -> None:
    assert res.exit_code == EXIT_BAD_INPUT, res.output  # type: ignore[attr-defined]
    text = res.stderr  # type: ignore[attr-defined]
    assert "Traceback" not in text and text.splitlines()[-1].startswith("error: ")
    for needle in needles:
        assert needle in text, text


def test_a_run_folder_without_maps_is_bad_input(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_run_info({"profile": "smoke", "plugins": []})
    _refused(_view(str(folder.root)), "no saved map to show")
    _refused(_view(str(tmp_path / "nothing")), "no such run folder, map file or capture folder")
    (tmp_path / "empty").mkdir()
    _refused(_view(str(tmp_path / "empty")), "neither a run folder")


@pytest.mark.slow
def test_a_map_of_another_kind_or_corrupt_is_bad_input(run_dir: Path, tmp_path: Path) -> None:
    maps = run_dir / "maps"
    cloud = maps / "point_cloud.ply"
    _refused(_view(str(cloud)), "needs --plugin NAME", "octree")
    _refused(_view(str(cloud), "--plugin", "octree"), "point_cloud.ply", "the octree plugin cannot load it")
    _refused(_view(str(cloud), "--plugin", "no_such"), "unknown plugin 'no_such'")
    for name, plugin in (("point_cloud.ply", "point_cloud"), ("octree.ot", "octree"), ("tsdf.npz", "tsdf")):
        data = (maps / name).read_bytes()
        broken = tmp_path / name
        broken.write_bytes(data[: len(data) // 2])
        _refused(_view(str(broken), "--plugin", plugin), str(broken), f"the {plugin} plugin cannot load it")
    # a corrupt map inside a run folder is named, and nothing is written there
    run2 = tmp_path / "run2"
    shutil.copytree(run_dir, run2)
    (run2 / "maps" / "octree.ot").write_bytes(b"# Octomap OcTree file\nid ColorOcTree\nres 0.1\ndata\n\x00")
    before = sorted(p.name for p in run2.rglob("*"))
    _refused(_view(str(run2)), "octree.ot", "the octree plugin cannot load it")
    assert sorted(p.name for p in run2.rglob("*")) == before
    # a map of a plugin no longer installed is left out with a note; alone, nothing is left to show
    run3 = tmp_path / "run3"
    shutil.copytree(run_dir, run3)
    for p in run3.joinpath("maps").iterdir():
        p.unlink()
    shutil.copy(maps / "octree.ot", run3 / "maps" / "gone_plugin.ot")
    _refused(_view(str(run3)), "no saved map to show")
    shutil.copy(maps / "octree.ot", run3 / "maps" / "octree.ot")
    res = _view(str(run3), "--export", str(tmp_path / "run3.html"))
    assert res.exit_code == 0 and "gone_plugin.ot not shown: no plugin 'gone_plugin'" in res.stderr


@pytest.mark.slow
def test_one_map_file_with_its_plugin_and_captures_exports(run_dir: Path, tmp_path: Path) -> None:
    page = tmp_path / "one.html"
    res = _view(
        str(run_dir / "maps" / "voxel_carving.ply"), "--plugin", "voxel_carving", "--export", str(page)
    )
    assert res.exit_code == 0, res.output
    assert page.stat().st_size < 16e6 and "voxels:" in res.stderr
    _refused(_view(str(run_dir), "--export", str(tmp_path)), "a folder; give the page's file name")
    _refused(_view(str(run_dir), "--export", str(page), "--max-mb", "0"), "--max-mb 0")


@pytest.mark.slow
def test_a_capture_folder_alone_shows_its_cameras(run_dir: Path, tmp_path: Path) -> None:
    page = tmp_path / "captures.html"
    res = _view(str(run_dir.parent / "captures"), "--export", str(page))
    assert res.exit_code == 0, res.output
    names = embedded_names(page.read_text())
    assert {"/ground_truth", "/bounds"} <= names and any(n.startswith("/cameras/train/") for n in names)
    assert not any(n.startswith("/maps/") for n in names)


@pytest.mark.slow
def test_the_panels_switch_colours_layout_and_the_distance_slice(run_dir: Path) -> None:
    from repbench.bench.view import sources

    source = sources.open_run(run_dir)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    served = serve.start(source, "127.0.0.1", port)
    try:
        c, maps, scene = served.drawn.controls, served.drawn.maps, served.server.scene
        c["point_cloud/colour"].value = "distance to ground truth"
        assert not maps["point_cloud"]["own"].visible and maps["point_cloud"]["error"].visible
        c["point_cloud/visible"].value = False
        assert not maps["point_cloud"]["own"].visible and not maps["point_cloud"]["error"].visible
        c["layout"].value = "side by side"
        xs = [maps[m.name]["frame"].position[0] for m in source.maps]
        assert xs[0] == 0.0 and all(b > a for a, b in itertools.pairwise(xs))
        c["ground truth"].value = False
        handle = scene.get_handle_by_name("/ground_truth")
        assert handle is not None and not handle.visible
        # voxel carving answers distance (signed): its slice appears, follows the height, goes
        assert "tiny_nerf/slice" not in c
        c["voxel_carving/slice"].value = True
        assert scene.get_handle_by_name("/maps/voxel_carving/slice") is not None
        c["voxel_carving/slice height"].value = 0.0
        c["voxel_carving/slice"].value = False
        assert scene.get_handle_by_name("/maps/voxel_carving/slice") is None
    finally:
        served.stop()
