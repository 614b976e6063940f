"""tsdf: Open3D VoxelBlockGrid fusion on analytic sphere and box, exact signed distances known."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.conformance import ConformanceSuite
from repbench.core.errors import InputError, ParamError
from repbench.core.metrics import fscore
from repbench.core.representation import Distance, distance_is_signed
from repbench.plugins._grid import trilinear, trilinear_reference
from repbench.plugins.tsdf import (
    UNKNOWN,
    Tsdf,
    TsdfParams,
    canonical_mesh,
    integrate_legacy,
    integrate_legacy_uniform,
    opencv_extrinsic,
)

RADIUS = 0.5
HALF = 0.4


class TestTsdfConformance(ConformanceSuite):
    representation = Tsdf


@pytest.fixture(scope="module")
def sphere() -> CaptureSet:
    return analytic_captures("sphere", size=RADIUS, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def box() -> CaptureSet:
    return analytic_captures("box", size=HALF, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def sphere_map(sphere: CaptureSet) -> Tsdf:
    rep = Tsdf(Tsdf.Params(voxel_fraction=1 / 64))
    rep.build(sphere)
    return rep


@pytest.fixture(scope="module")
def box_map(box: CaptureSet) -> Tsdf:
    rep = Tsdf(Tsdf.Params(voxel_fraction=1 / 64))
    rep.build(box)
    return rep


def _upper_dirs(sphere: CaptureSet) -> np.ndarray:
    """Unit directions towards the cameras (the seen part of the surface)."""
    d = np.stack([c.origin for c in sphere.cameras])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _box_sdf(p: np.ndarray) -> np.ndarray:
    q = np.abs(p) - HALF
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def test_extrinsic_is_opencv_world_to_camera(sphere: CaptureSet) -> None:
    cam = sphere.cameras[0]
    e = opencv_extrinsic(cam)
    ahead = cam.origin + cam.c2w[:3, :3] @ np.array([0.0, 0.0, -2.0])  # 2 m ahead, OpenGL -z
    up = cam.origin + cam.c2w[:3, 1]
    np.testing.assert_allclose(e[:3, :3] @ ahead + e[:3, 3], [0, 0, 2], atol=1e-9)  # OpenCV +z ahead
    assert (e[:3, :3] @ up + e[:3, 3])[1] < 0  # OpenCV y points down


def test_sphere_zero_crossing_at_true_radius(sphere_map: Tsdf) -> None:
    r = np.linalg.norm(sphere_map.mesh.vertices, axis=1)
    assert abs(r.mean() - RADIUS) < 0.1 * sphere_map.voxel
    assert np.abs(r - RADIUS).mean() < 0.25 * sphere_map.voxel


def test_sphere_signed_distance(sphere_map: Tsdf, sphere: CaptureSet) -> None:
    dirs = _upper_dirs(sphere)
    v = sphere_map.voxel
    for radius in (0.45, 0.48, 0.5, 0.52, 0.55):
        d = sphere_map.distance(dirs * radius)
        assert np.abs(d - (radius - RADIUS)).mean() < 1.0 * v, radius
    far = sphere_map.distance(dirs * 1.2)  # beyond the band: the ESDF
    assert np.abs(far - 0.7).max() < 1.5 * v
    assert sphere_map.distance(np.zeros((1, 3)))[0] < -0.3  # deep inside: negative (signed)
    assert distance_is_signed(sphere_map) and isinstance(sphere_map, Distance)


def test_sphere_occupancy(sphere_map: Tsdf, sphere: CaptureSet) -> None:
    dirs = _upper_dirs(sphere)
    # never reached by the band: unknown, as the octree
    assert sphere_map.query(np.zeros((1, 3)))[0] == UNKNOWN
    # towards the cameras (the lowest at -30 degrees sees the underside from few views)
    assert (sphere_map.query(dirs * 0.47) == 1.0).mean() >= 0.9  # just inside the seen surface
    assert (sphere_map.query(dirs * 0.53) == 0.0).mean() >= 0.9  # observed in front of it
    assert (sphere_map.query(dirs * 3.0) == UNKNOWN).all()  # outside the grid


def test_sphere_surface_points_fscore(sphere_map: Tsdf, sphere: CaptureSet) -> None:
    gt = sphere.ground_truth
    assert gt is not None
    pts = sphere_map.surface_points(5000)
    assert np.abs(np.linalg.norm(pts, axis=1) - RADIUS).max() < 2 * sphere_map.voxel
    # the harness's threshold (1% of the diagonal): every sample lies on the true surface
    assert fscore(pts, gt.surface_points, 0.01 * gt.diagonal)["precision"] > 0.95
    # the 32x32 views' pixels are 5 cm wide at 3 m: at two voxels most of the surface is found
    assert fscore(pts, gt.surface_points, 2 * sphere_map.voxel)["fscore"] > 0.85


def test_box_signed_distance_and_occupancy(box_map: Tsdf) -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(-HALF, HALF, (3000, 3))
    face = rng.integers(0, 3, len(p))
    p[np.arange(len(p)), face] = HALF  # points on the faces
    p = p[p[:, 2] > -0.1]  # seen faces and sides
    p = p[np.abs(p).min(1) < HALF - 0.05]  # away from edges (projective TSDF rounds them)
    n = np.zeros_like(p)
    n[np.arange(len(p)), np.argmax(np.abs(p) >= HALF - 1e-9, axis=1)] = 1.0
    n *= np.sign(p)
    v = box_map.voxel
    # on the faces within a voxel; off them the projective TSDF overestimates a little
    for off, tol in ((-0.03, 1.5), (0.0, 1.0), (0.03, 1.5)):
        q = p + off * n
        err = box_map.distance(q) - _box_sdf(q)
        assert np.abs(err).mean() < tol * v, (off, np.abs(err).mean())
    inside = box_map.query(p - 0.02 * n)
    assert (inside == 0.0).mean() < 0.01  # behind a face is never declared free (the unsafe answer)
    assert (inside == 1.0).mean() > 0.8  # mostly observed occupied; the rest unknown
    assert (box_map.query(p + 0.02 * n) == 0.0).mean() > 0.8  # in front: observed free or unknown


def test_render_depth_matches_truth(sphere_map: Tsdf, sphere: CaptureSet) -> None:
    # the test views above the equator (the underside is seen by few train views, and a ray
    # through a hole there meets the far side)
    views = [int(i) for i in sphere.test if sphere.cameras[int(i)].origin[2] > 0]
    assert len(views) >= 2
    for i in views:
        rgb, depth = sphere_map.render(sphere.cameras[i])
        truth = sphere.depth[i]
        both = np.isfinite(depth) & np.isfinite(truth)
        assert both.sum() > 0.8 * np.isfinite(truth).sum()
        assert np.median(np.abs(depth[both] - truth[both])) < 0.5 * sphere_map.voxel
        miss = ~np.isfinite(depth)
        np.testing.assert_array_equal(rgb[miss], np.broadcast_to(sphere.background, rgb[miss].shape))


def test_save_load_identical(sphere_map: Tsdf, sphere: CaptureSet, tmp_path: Path) -> None:
    path = sphere_map.save(tmp_path / "map.npz")
    with np.load(path, allow_pickle=False) as z:
        assert {"block_keys", "tsdf", "weight", "mesh_vertices", "mesh_faces"} <= set(z.files)
        assert not any(z[k].dtype.hasobject for k in z.files)
    loaded = Tsdf.load(path)
    pts = np.random.default_rng(4).uniform(sphere.bounds[0] - 0.2, sphere.bounds[1] + 0.2, (3000, 3))
    np.testing.assert_array_equal(loaded.query(pts), sphere_map.query(pts))
    np.testing.assert_array_equal(loaded.distance(pts), sphere_map.distance(pts))
    cam = sphere.cameras[int(sphere.test[0])]
    for a, b in zip(loaded.render(cam), sphere_map.render(cam), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.surface_points(100), sphere_map.surface_points(100))
    assert loaded.voxel == sphere_map.voxel and loaded.size() == sphere_map.size()


def _rewrite(src: Path, dst: Path, **changes: np.ndarray) -> Path:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez_compressed(dst, **arrays)
    return dst


def test_load_rejects_malformed_fields(sphere_map: Tsdf, tmp_path: Path) -> None:
    good = sphere_map.save(tmp_path / "map.npz")
    with pytest.raises(InputError, match="mesh_faces"):
        Tsdf.load(_rewrite(good, tmp_path / "a.npz", mesh_faces=np.array([[0, 1, 10**8]], np.int32)))
    with pytest.raises(InputError, match="tsdf"):
        Tsdf.load(_rewrite(good, tmp_path / "b.npz", tsdf=np.zeros((1, 2, 2, 2), np.float16)))
    with pytest.raises(InputError, match="magic"):
        Tsdf.load(_rewrite(good, tmp_path / "c.npz", magic=np.array("other")))
    with pytest.raises(InputError, match="voxel_size"):
        Tsdf.load(_rewrite(good, tmp_path / "d.npz", voxel_size=np.array(np.nan)))
    # two blocks a million blocks apart: a tiny file asking for an enormous dense grid
    with np.load(good, allow_pickle=False) as z:
        r = int(z["block_resolution"])
    far = {
        "block_keys": np.array([[0, 0, 0], [10**6, 0, 0]], np.int32),
        "tsdf": np.zeros((2, r, r, r), np.float16),
        "weight": np.ones((2, r, r, r), np.float16),
        "color": np.zeros((2, r, r, r, 3), np.uint8),
    }
    with pytest.raises(InputError, match="dense distance grid"):
        Tsdf.load(_rewrite(good, tmp_path / "e.npz", **far))


def test_load_refuses_object_arrays_and_bombs(sphere_map: Tsdf, tmp_path: Path) -> None:
    good = sphere_map.save(tmp_path / "map.npz")
    with np.load(good, allow_pickle=False) as z:
        arrays: dict[str, np.ndarray] = {k: z[k] for k in z.files}
    arrays["extra"] = np.array([{"a": 1}], dtype=object)
    obj = tmp_path / "obj.npz"
    np.savez(obj, allow_pickle=True, **arrays)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="object array"):
        Tsdf.load(obj)
    # a member whose header declares far more data than the member holds
    bomb = tmp_path / "bomb.npz"
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1, np.float32))
    header["shape"] = (10**9,)
    with zipfile.ZipFile(bomb, "w") as zf, zf.open("tsdf.npy", "w") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
    with pytest.raises(InputError, match="tsdf"):
        Tsdf.load(bomb)


def test_a_small_file_declaring_much_more_than_a_tsdf_inflates_to_is_refused_before_reading(
    sphere_map: Tsdf, tmp_path: Path
) -> None:
    good = sphere_map.save(tmp_path / "map.npz")
    with np.load(good, allow_pickle=False) as z:
        arrays: dict[str, np.ndarray] = {k: z[k] for k in z.files}
    # 96 MiB of zeros deflate to about 0.1 MB: every member is within deflate's own ratio, but
    # the file as a whole asks for far more than a real TSDF file of its size holds
    arrays["color"] = np.zeros((96 * 2**20,), np.uint8)
    bomb = tmp_path / "inflates.npz"
    np.savez_compressed(bomb, allow_pickle=False, **arrays)
    assert bomb.stat().st_size < 2**20
    with pytest.raises(InputError, match=r"inflates\.npz: its arrays declare \d+ bytes in all, over the"):
        Tsdf.load(bomb)
    assert Tsdf.load(good).query(np.zeros((1, 3))).shape == (1,)  # a real file is well inside


def test_capture_without_depth_is_input_error(sphere: CaptureSet) -> None:
    blind = analytic_captures("sphere", size=RADIUS, views=6, width=16, height=16)
    blind.depth[:] = np.nan
    with pytest.raises(InputError, match="no depth"):
        Tsdf(Tsdf.profile_params("smoke")).build(blind)


def test_nan_points_name_the_argument(sphere_map: Tsdf) -> None:
    for method in (sphere_map.query, sphere_map.distance):
        with pytest.raises(InputError, match=r"points contains NaN"):
            method(np.array([[0.0, np.nan, 0.0]]))
        with pytest.raises(InputError, match=r"points must have shape"):
            method(np.zeros((3, 4)))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("voxel_size", -0.01),
        ("voxel_size", 2.0),
        ("voxel_fraction", 0.0),
        ("trunc_voxels", 0.5),
        ("trunc_voxels", 100.0),
    ],
)
def test_bad_params_name_the_field(field: str, value: float) -> None:
    with pytest.raises(ParamError, match=field):
        Tsdf.Params(**{field: value})


def test_voxel_size_too_fine_for_the_bounds_is_param_error(sphere: CaptureSet) -> None:
    with pytest.raises(ParamError, match="voxel_size"):
        Tsdf(Tsdf.Params(voxel_size=0.0001)).build(sphere)


def test_voxel_size_default_is_relative_to_the_bounds(sphere: CaptureSet) -> None:
    rep = Tsdf()
    assert rep.voxel_for(sphere) == pytest.approx((sphere.bounds[1] - sphere.bounds[0]).max() / 128)
    assert Tsdf(Tsdf.Params(voxel_size=0.05)).voxel_for(sphere) == 0.05


def test_fast_trilinear_equals_reference() -> None:
    rng = np.random.default_rng(5)
    grid = rng.normal(size=(5, 6, 7)).astype(np.float32)
    f = rng.uniform(0, 1, (500, 3)) * (np.array(grid.shape) - 1)
    f[:3] = np.array(grid.shape) - 1  # the upper faces
    f[3:6] = 0.0
    f[6] = [2.0, 3.0, 4.0]  # exactly on a grid point
    fast = trilinear(grid, f)
    np.testing.assert_allclose(fast, trilinear_reference(grid, f), rtol=0, atol=1e-5)
    assert fast[6] == grid[2, 3, 4]


def test_build_is_deterministic(sphere_map: Tsdf, sphere: CaptureSet) -> None:
    # Open3D's marching cubes emits vertices in thread order; the map sorts them
    again = Tsdf(sphere_map.params)
    again.build(sphere)
    for a, b in ((again.blocks, sphere_map.blocks), (again.mesh, sphere_map.mesh)):
        for field in a.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_canonical_mesh_keeps_triangles_and_orientation() -> None:
    v = np.array([[1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    f = np.array([[0, 1, 2], [3, 1, 0]], np.int64)
    c = np.arange(12, dtype=np.uint8).reshape(4, 3)
    m = canonical_mesh(v, f, c)
    assert (np.diff(m.vertices[:, 0]) >= 0).all()
    before = {tuple(map(tuple, v[t])) for t in f}
    after = {tuple(map(tuple, m.vertices[t])) for t in m.faces}
    rot = {t[k:] + t[:k] for t in after for k in range(3)}
    assert before <= rot  # same triangles, same cyclic order (orientation)
    np.testing.assert_array_equal(m.colors[np.argsort(np.lexsort(v.T[::-1]))], c)


# ----------------------------------------------------------------- the legacy integrators
def _legacy_args(sphere: CaptureSet) -> tuple[CaptureSet, float, float, float]:
    rep = Tsdf()
    voxel = rep.voxel_for(sphere)
    p = Tsdf.Params()
    return sphere.train_set(), voxel, p.trunc_voxels, float(sphere.far + p.trunc_voxels * voxel)


def test_legacy_uniform_volume_fuses_the_sphere(sphere: CaptureSet) -> None:
    """The benchmark's legacy path that integrates: its surface lies on the sphere."""
    train, voxel, trunc, depth_max = _legacy_args(sphere)
    vol = integrate_legacy_uniform(train, voxel, trunc, depth_max, sphere.bounds)
    pts = np.asarray(vol.extract_point_cloud().points)
    assert len(pts) > 100
    # about a voxel outside the sphere on average (the tensor grid's test above is tighter):
    # close enough to say it fused this surface, which is all the benchmark needs
    err = np.linalg.norm(pts, axis=1) - RADIUS
    assert np.abs(err).mean() < 1.5 * voxel
    assert np.abs(err).max() < 3 * voxel


def test_legacy_scalable_volume_integrates_nothing_with_this_open3d(sphere: CaptureSet) -> None:
    """Open3D 0.20's ScalableTSDFVolume allocates its units at depth / 1000 (its hard-coded
    depth scale, which this build applies to float depth too: benchmarks/tsdf_legacy_repro.py),
    so the same frames give nothing. If this fails, Open3D fixed it: measure it again and
    update `integrate_legacy`'s docstring and benchmarks/test_tsdf_bench.py."""
    import open3d as o3d

    img = o3d.geometry.Image(np.full((4, 4), 2.0, np.float32))
    intr = o3d.camera.PinholeCameraIntrinsic(4, 4, 2.0, 2.0, 2.0, 2.0)
    pc = o3d.geometry.PointCloud.create_from_depth_image(img, intr, np.eye(4), 1000.0, 1000.0, 1)
    assert np.asarray(pc.points)[:, 2].max() == pytest.approx(0.002)  # float depth is scaled
    train, voxel, trunc, depth_max = _legacy_args(sphere)
    vol = integrate_legacy(train, voxel, Tsdf.Params().block_resolution, trunc, depth_max)
    assert len(vol.extract_point_cloud().points) == 0
    assert len(vol.extract_triangle_mesh().vertices) == 0


def test_a_surface_seen_by_one_view_is_meshed(sphere: CaptureSet) -> None:
    """Every voxel of a one-view capture has weight exactly 1.0, the default threshold: ours
    keeps weight >= threshold, and so must the mesh (Open3D's marching cubes keeps only
    weights above its argument; handing it 1.0 gave an empty mesh for a room seen once)."""
    one = sphere.subset([int(sphere.train[0])])
    m = Tsdf(TsdfParams())
    m.build(one)
    assert np.unique(m.blocks.weight[m.blocks.weight > 0]).tolist() == [1.0]
    assert len(m.mesh.faces) > 0
    pts = m.surface_points(2000)
    assert np.abs(np.linalg.norm(pts, axis=1) - RADIUS).max() < 3 * m.voxel


def test_a_view_without_depth_is_skipped(sphere: CaptureSet) -> None:
    """A train view that sees nothing (a base's camera facing away) integrates nothing, as if
    it were not there; Open3D alone aborts the whole build on it."""
    from dataclasses import replace

    views = [int(i) for i in sphere.train[:4]]
    some = sphere.subset(views)
    blind = replace(some, depth=some.depth.copy())
    blind.depth[0] = np.nan
    a, b = Tsdf(TsdfParams()), Tsdf(TsdfParams())
    a.build(blind)
    b.build(sphere.subset(views[1:]))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)


def test_a_view_with_few_depth_pixels_between_open3d_samples_integrates(sphere: CaptureSet) -> None:
    """Open3D's depth-image block touch reads every 4th pixel of every 4th row and aborts when
    none of them is valid; such a view's pixels still integrate (through their points)."""
    from dataclasses import replace

    one = sphere.subset([int(sphere.train[0])])
    z = np.full_like(one.depth, np.nan)
    rows, cols = np.nonzero(np.isfinite(one.depth[0]))
    r, c = next((r, c) for r, c in zip(rows, cols, strict=True) if r % 4 == 1 and c % 4 == 1)
    z[0, r : r + 3, c : c + 3] = one.depth[0, r : r + 3, c : c + 3]  # rows and columns 1..3 mod 4
    assert np.isfinite(z[0, ::4, ::4]).sum() == 0 and np.isfinite(z).sum() > 0
    m = Tsdf(TsdfParams())
    m.build(replace(one, depth=z))
    assert (m.blocks.weight > 0).any()
