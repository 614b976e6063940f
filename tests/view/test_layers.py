"""Display geometry of saved maps: every built-in map's layer, iso-surfaces, splats, decimation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import _tiny_run
import numpy as np
import plyfile
import pytest
from scipy.spatial.transform import Rotation

from repbench.bench.view import layers, sources
from repbench.core.errors import InputError


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _tiny_run.shared_run(tmp_path_factory)


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """{relative path: (size, mtime_ns)} of every file under `root`."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in root.rglob("*")
        if p.is_file()
    }


@pytest.mark.slow
def test_every_saved_map_gets_its_own_kind_of_layer(run_dir: Path) -> None:
    before = _tree(run_dir)
    source = sources.open_run(run_dir)
    kinds = {m.name: m.layer.kind for m in source.maps}
    assert kinds == {
        "point_cloud": "points",
        "poisson_mesh": "mesh",
        "voxel_carving": "boxes",
        "octree": "boxes",
        "tsdf": "mesh",
        "gaussian_splats": "splats",
        "tiny_nerf": "mesh",
    }
    by = {m.name: m for m in source.maps}
    # cells at their true size: the smoke voxel grid is 32 cells along the bounds' longest side,
    # the smoke octree's leaves 4 % of it
    assert source.captures is not None
    side = float((source.captures.bounds[1] - source.captures.bounds[0]).max())
    voxels = by["voxel_carving"].layer.sizes
    assert voxels is not None and np.allclose(voxels, side / 32, rtol=1e-5)
    leaves = by["octree"].layer.sizes
    assert leaves is not None and np.allclose(leaves, 0.04 * side, rtol=1e-3)
    assert (
        "density iso-surface" in by["tiny_nerf"].layer.label
        and "marching cubes" in by["tiny_nerf"].layer.label
    )
    assert by["poisson_mesh"].layer.faces is not None and len(by["poisson_mesh"].layer.faces) > 100
    # the panel's row, and the error colours' distances: one per drawn element, near the
    # sphere of radius 0.5 for the surface maps
    assert "**F-score** 0.75" in sources.panel_text(by["point_cloud"].row)
    assert source.threshold == pytest.approx(0.0173)
    for name in ("point_cloud", "poisson_mesh", "tsdf"):
        m = by[name]
        assert m.error is not None and m.error.shape == (len(m.layer.positions),)
        assert float(np.median(m.error)) < 0.05
        radius = np.linalg.norm(m.layer.positions, axis=1)
        assert abs(float(np.median(radius)) - 0.5) < 0.05
    assert _tree(run_dir) == before, "the viewer wrote into the run folder"


class _Ellipsoid:
    """A map whose query is 1 inside an off-centre axis-aligned ellipsoid, 0 outside."""

    centre = np.array([0.1, -0.2, 0.05])
    axes = np.array([0.45, 0.3, 0.15])

    def query(self, points: Any) -> Any:
        q = (((np.asarray(points) - self.centre) / self.axes) ** 2).sum(1)
        return (q <= 1.0).astype(np.float32)


def test_iso_surface_is_where_the_query_crosses_one_half() -> None:
    bounds = np.array([[-0.6, -0.6, -0.6], [0.6, 0.6, 0.6]])
    layer = layers.iso_surface_layer(_Ellipsoid(), bounds, grid=48)
    cell = 1.2 / 48
    lo, hi = layer.positions.min(0), layer.positions.max(0)
    # an axis order mix-up would swap the extents (x 0.45 against z 0.15)
    assert np.allclose(lo, _Ellipsoid.centre - _Ellipsoid.axes, atol=cell)
    assert np.allclose(hi, _Ellipsoid.centre + _Ellipsoid.axes, atol=cell)
    assert layer.kind == "mesh" and "64^3" not in layer.label and "48^3 grid" in layer.label


def _splat_ply(path: Path, quat_wxyz: tuple[float, ...], log_scales: tuple[float, ...]) -> None:
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2"]
    names += ["rot_0", "rot_1", "rot_2", "rot_3"]
    arr = np.zeros(1, [(n, "<f4") for n in names])
    arr["x"], arr["f_dc_0"], arr["opacity"] = 0.3, 1.0, 0.0
    for i in range(3):
        arr[f"scale_{i}"] = log_scales[i]
    for i in range(4):
        arr[f"rot_{i}"] = quat_wxyz[i]
    plyfile.PlyData([plyfile.PlyElement.describe(arr, "vertex")]).write(str(path))


def test_splat_covariance_colour_and_opacity_follow_the_3dgs_file(tmp_path: Path) -> None:
    rot = Rotation.from_euler("xyz", [30, -50, 70], degrees=True)
    x, y, z, w = rot.as_quat()  # scipy is scalar-last; 3DGS stores w first
    scales = np.array([0.02, 0.05, 0.1])
    _splat_ply(tmp_path / "g.ply", (w, x, y, z), tuple(np.log(scales)))
    layer = layers.ply_layer(tmp_path / "g.ply")
    assert layer.kind == "splats" and layer.covariances is not None and layer.opacities is not None
    r = rot.as_matrix()
    want = r @ np.diag(scales**2) @ r.T
    np.testing.assert_allclose(layer.covariances[0], want, atol=1e-6)
    assert layer.opacities[0, 0] == pytest.approx(0.5)
    assert layer.colors[0, 0] == round((0.5 + layers.SH_C0) * 255)


def test_large_layers_are_decimated_and_say_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(layers, "MAX_POINTS", 1000)
    pts = np.random.default_rng(1).normal(size=(5000, 3))
    layer = layers.points_layer(pts, np.zeros((5000, 3), np.uint8), "points")
    assert len(layer.positions) == 1000 and layer.total == 5000
    assert layer.label.startswith("points: 1,000 of 5,000 shown (decimated")
    half = layers.shrink(layer, 0.5)
    assert len(half.positions) == 500 and half.label.startswith("points: 500 of 5,000 shown")
    assert half.point_size > layer.point_size


def test_an_unknown_format_without_bounds_asks_for_the_captures(tmp_path: Path) -> None:
    path = tmp_path / "weights.safetensors"
    path.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    with pytest.raises(InputError, match="pass --captures"):
        layers.map_layer(path, _Ellipsoid(), None)


class _Ball:
    distance_signed = True

    def distance(self, points: Any) -> Any:
        return (np.linalg.norm(np.asarray(points), axis=1) - 0.5).astype(np.float32)


def test_the_distance_slice_is_the_maps_distance_on_a_horizontal_plane() -> None:
    from repbench.bench.view import scene

    bounds = np.array([[-1.0, -0.5, -0.6], [1.0, 0.5, 0.6]])
    pts, dist, cell = scene.distance_slice(_Ball(), bounds, 0.2, cells=20)
    assert pts.shape == (400, 3) and np.all(pts[:, 2] == np.float32(0.2))
    assert pts[:, 0].min() == pytest.approx(-0.95) and pts[:, 1].max() == pytest.approx(0.475)
    assert cell == pytest.approx(0.1)
    np.testing.assert_allclose(dist, np.linalg.norm(pts, axis=1) - 0.5, atol=1e-6)
    colours = scene.slice_colours(np.array([-1.0, 0.0, 1.0]), 0.5, signed=True)
    assert colours[0, 2] > colours[0, 0] and colours[2, 0] > colours[2, 2]  # blue inside, red outside
