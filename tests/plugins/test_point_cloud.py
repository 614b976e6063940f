"""point_cloud: exact geometry on analytic captures, files, bad input, the KD-tree fast path."""

from __future__ import annotations

import dataclasses
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from repbench.core.analytic import analytic_captures, analytic_ground_truth
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins._cloud import cloud_from_views, has_depth
from repbench.plugins.point_cloud import PointCloud
from repbench.plugins.poisson_mesh import PoissonMesh

VOXEL = 0.05
RADIUS = 0.5  # the sphere's radius in metres


@pytest.fixture(scope="module")
def sphere() -> CaptureSet:
    """16 views of 32x32 of a sphere of radius 0.5 m."""
    return analytic_captures("sphere", size=RADIUS, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def cloud(sphere: CaptureSet) -> PointCloud:
    rep = PointCloud(PointCloud.Params(voxel_size=VOXEL))
    rep.build(sphere)
    return rep


def dense_truth(shape: str, size: float, captures: CaptureSet) -> np.ndarray:
    """200k exact surface samples (the fixture's 20k are ~1 cm apart: too coarse to measure mm)."""
    return analytic_ground_truth(shape, size, grid=8, bounds=captures.bounds, samples=200_000).surface_points


def test_points_lie_on_the_sphere(cloud: PointCloud, sphere: CaptureSet) -> None:
    # voxel centroids of a curved patch sit a sagitta (~ (VOXEL/2)^2 / 2R = 0.6 mm) inside
    radial = np.abs(np.linalg.norm(cloud.points, axis=1) - RADIUS)
    assert radial.max() < 0.05 * VOXEL
    truth = dense_truth("sphere", RADIUS, sphere)
    accuracy = cKDTree(truth).query(cloud.points)[0].mean()
    seen = truth[truth[:, 2] > 0]  # the upper half is seen by many cameras
    completeness = cKDTree(cloud.points).query(seen)[0].mean()
    assert accuracy < 0.1 * VOXEL
    assert completeness < 0.5 * VOXEL
    assert 0 < cloud.spacing <= 1.2 * VOXEL


def test_box_chamfer(tmp_path: Path) -> None:
    caps = analytic_captures("box", size=0.4, views=16, width=32, height=32)
    rep = PointCloud(PointCloud.Params(voxel_size=VOXEL))
    rep.build(caps)
    truth = dense_truth("box", 0.4, caps)
    accuracy = cKDTree(truth).query(rep.points)[0].mean()
    seen = truth[truth[:, 2] > 0.0]
    completeness = cKDTree(rep.points).query(seen)[0].mean()
    assert accuracy < 0.1 * VOXEL
    assert (accuracy + completeness) / 2 < 0.3 * VOXEL


def test_voxel_size_zero_keeps_every_depth_pixel(sphere: CaptureSet) -> None:
    rep = PointCloud(PointCloud.Params(voxel_fraction=0.0, nb_neighbors=0))
    rep.build(sphere)
    train = sphere.train_set()
    assert len(rep.points) == int(np.isfinite(train.depth).sum())
    assert len(cloud_from_views(sphere).points) == len(rep.points)
    # the raw cloud is exact: analytic depth, float32 storage
    assert np.abs(np.linalg.norm(rep.points, axis=1) - RADIUS).max() < 1e-5


def test_query_surface_occupied_centre_and_far_free(cloud: PointCloud, sphere: CaptureSet) -> None:
    on = cloud.points[:50].astype(np.float64)
    assert (cloud.query(on) == 1).all()
    far = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0], [1e6, -1e6, 0.0], [0.0, 0.0, 0.5 * RADIUS]])
    np.testing.assert_array_equal(cloud.query(far), np.zeros(4, np.float32))


def test_query_falloff_and_reference(cloud: PointCloud, sphere: CaptureSet) -> None:
    rng = np.random.default_rng(1)
    # points in a shell around the surface, where the soft falloff is between 0 and 1
    d = rng.normal(size=(300, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(RADIUS - 0.1, RADIUS + 0.1, (300, 1))
    fast = cloud.query(pts)
    np.testing.assert_allclose(fast, cloud.query_reference(pts), atol=1e-6)
    assert ((fast > 0) & (fast < 1)).any() and fast.dtype == np.float32
    # uniform in (and beyond) the bounds: the coarse "near" grid must not drop any occupied point
    pts = np.concatenate([pts, rng.uniform(1.5 * sphere.bounds[0], 1.5 * sphere.bounds[1], (3000, 3))])
    dist = cKDTree(cloud.points.astype(np.float64)).query(pts)[0]
    np.testing.assert_allclose(cloud.query(pts), np.clip(2 - dist / cloud.radius, 0, 1), atol=1e-6)


def test_query_rejects_nan(cloud: PointCloud) -> None:
    with pytest.raises(InputError, match="NaN"):
        cloud.query(np.array([[0.0, np.nan, 0.0]]))


def test_save_load_identical(cloud: PointCloud, sphere: CaptureSet, tmp_path: Path) -> None:
    path = cloud.save(tmp_path / "cloud.ply")
    assert cloud.size() == path.stat().st_size
    header = path.read_bytes().split(b"end_header\n")[0].decode()
    assert "format binary_little_endian 1.0" in header
    for line in ("property float x", "property float y", "property float z", "property uchar red"):
        assert line in header
    loaded = PointCloud.load(path)
    np.testing.assert_array_equal(loaded.points, cloud.points)
    np.testing.assert_array_equal(loaded.colors, cloud.colors)
    assert loaded.spacing == cloud.spacing
    cam = sphere.cameras[int(sphere.test[0])]
    for a, b in zip(loaded.render(cam), cloud.render(cam), strict=True):
        np.testing.assert_array_equal(np.nan_to_num(a, nan=-1), np.nan_to_num(b, nan=-1))


def test_file_opens_in_open3d(cloud: PointCloud, tmp_path: Path) -> None:
    import open3d as o3d

    path = cloud.save(tmp_path / "cloud.ply")
    pcd = o3d.io.read_point_cloud(path)
    np.testing.assert_allclose(np.asarray(pcd.points), cloud.points, atol=0)
    np.testing.assert_allclose(np.asarray(pcd.colors), cloud.colors / 255.0, atol=1e-6)


def test_load_reads_other_layouts_and_refuses_bad_ones(cloud: PointCloud, tmp_path: Path) -> None:
    path = cloud.save(tmp_path / "cloud.ply")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(data[:-5])
    with pytest.raises(InputError, match=r"truncated\.ply.*(cannot hold|early end)"):
        PointCloud.load(truncated)
    doubles = tmp_path / "doubles.ply"  # x as double: a different body layout, written by plyfile
    _resave_with_plyfile(path, doubles, x_dtype="f8", text=False)
    np.testing.assert_array_equal(PointCloud.load(doubles).points, cloud.points)
    ascii_ply = tmp_path / "ascii.ply"
    _resave_with_plyfile(path, ascii_ply, x_dtype="f4", text=True)
    loaded = PointCloud.load(ascii_ply)
    np.testing.assert_array_equal(loaded.points, cloud.points)
    np.testing.assert_array_equal(loaded.colors, cloud.colors)
    no_xyz = tmp_path / "no_xyz.ply"
    no_xyz.write_bytes(data.replace(b"property float x", b"property float q", 1))
    with pytest.raises(InputError, match=r"no_xyz\.ply.*lacks.*x"):
        PointCloud.load(no_xyz)
    with pytest.raises(FileNotFoundError):
        PointCloud.load(tmp_path / "missing.ply")


def _resave_with_plyfile(src: Path, dst: Path, *, x_dtype: str, text: bool) -> None:
    import plyfile

    vert = plyfile.PlyData.read(str(src))["vertex"].data
    names = list(vert.dtype.names or ())
    out = np.empty(len(vert), [(n, x_dtype if n == "x" else vert.dtype[n].str) for n in names])
    for n in names:
        out[n] = vert[n]
    plyfile.PlyData([plyfile.PlyElement.describe(out, "vertex")], text=text).write(str(dst))


def test_resaved_by_open3d_and_trimesh_loads(cloud: PointCloud, tmp_path: Path) -> None:
    import open3d as o3d
    import trimesh

    path = cloud.save(tmp_path / "cloud.ply")
    o3d_path = tmp_path / "o3d.ply"
    assert o3d.io.write_point_cloud(str(o3d_path), o3d.io.read_point_cloud(str(path)), write_ascii=True)
    loaded = PointCloud.load(o3d_path)
    np.testing.assert_allclose(loaded.points, cloud.points, atol=1e-6)
    np.testing.assert_array_equal(loaded.colors, cloud.colors)
    tm_path = tmp_path / "trimesh.ply"
    tm = trimesh.PointCloud(cloud.points, colors=np.c_[cloud.colors, np.full(len(cloud.colors), 255)])
    tm_path.write_bytes(trimesh.exchange.ply.export_ply(tm))
    loaded = PointCloud.load(tm_path)
    np.testing.assert_array_equal(loaded.points, cloud.points)
    np.testing.assert_array_equal(loaded.colors, cloud.colors)


def test_no_valid_depth_is_input_error(sphere: CaptureSet) -> None:
    empty = dataclasses.replace(sphere, depth=np.full_like(sphere.depth, np.nan))
    with pytest.raises(InputError, match="no valid depth pixels"):
        PointCloud().build(empty)


def test_build_uses_train_views_only(sphere: CaptureSet) -> None:
    poisoned = dataclasses.replace(sphere, depth=sphere.depth.copy())
    poisoned.depth[poisoned.test] = 0.1  # test views would add points 0.1 m in front of cameras
    a, b = PointCloud(), PointCloud()
    a.build(sphere)
    b.build(poisoned)
    np.testing.assert_array_equal(a.points, b.points)


def test_render_matches_the_capture(cloud: PointCloud, sphere: CaptureSet) -> None:
    i = int(sphere.train[0])
    rgb, depth = cloud.render(sphere.cameras[i])
    truth = sphere.depth[i]
    both = np.isfinite(depth) & np.isfinite(truth)
    assert both.sum() > 0.9 * np.isfinite(truth).sum()  # splats cover the silhouette
    # splats are flat at the point's depth: within a splat radius of the true surface
    assert np.median(np.abs(depth[both] - truth[both])) < VOXEL
    assert (rgb[~np.isfinite(depth)] == sphere.background).all()
    target = sphere.target_rgb(i)
    assert np.abs(rgb[both] - target[both]).mean() < 0.1


def test_build_is_deterministic_and_surface_points_seeded(sphere: CaptureSet) -> None:
    a, b = PointCloud(PointCloud.Params(voxel_size=VOXEL)), PointCloud(PointCloud.Params(voxel_size=VOXEL))
    a.build(sphere)
    b.build(sphere)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.surface_points(100), b.surface_points(100))
    pts = a.surface_points(3 * len(a.points))  # more than stored: drawn with replacement
    assert pts.dtype == np.float32 and np.isin(pts.view("V12"), a.points.view("V12")).all()


def _traced_peak(fn: Callable[[], object]) -> int:
    """Peak bytes that NumPy and Python allocated while `fn` ran (tracemalloc)."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_depth_check_copies_no_views() -> None:
    """The no-depth check reads one view at a time: no copy of the train views."""
    caps = analytic_captures("sphere", size=RADIUS, views=24, width=40, height=30)
    peak = _traced_peak(lambda: has_depth(caps))
    assert peak < 2 * caps.depth[0].nbytes, peak


@pytest.mark.parametrize("cls", [PointCloud, PoissonMesh], ids=["point_cloud", "poisson_mesh"])
def test_build_memory_does_not_grow_with_the_views(cls: type[PointCloud] | type[PoissonMesh]) -> None:
    """Twice the views of the same sphere: the build's peak grows by far less than the input.

    The views are merged one at a time into per-voxel sums, so the peak is the voxels (the
    same sphere) and one view's samples, not a copy of the input (8 bytes a pixel).
    """
    peaks, inputs = [], []
    for views in (24, 48):
        caps = analytic_captures("sphere", size=RADIUS, views=views, width=80, height=60)
        inputs.append(caps.rgb.nbytes + caps.depth.nbytes + caps.mask.nbytes)
        peaks.append(_traced_peak(lambda c=caps: cls(cls.Params(voxel_size=VOXEL)).build(c)))
    assert peaks[1] - peaks[0] < 0.25 * (inputs[1] - inputs[0]), (peaks, inputs)
