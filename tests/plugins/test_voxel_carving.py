"""voxel_carving: exact carving against the reference and Open3D, analytic volumes, files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from repbench.core.analytic import analytic_captures, true_volume
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.plugins._grid import surface_mask
from repbench.plugins.voxel_carving import (
    VoxelCarving,
    carve_fast,
    carve_reference,
    grid_for_bounds,
    open3d_carve,
)


@pytest.fixture(scope="module")
def sphere16() -> CaptureSet:
    return analytic_captures("sphere", size=0.5, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def built(sphere16: CaptureSet) -> VoxelCarving:
    rep = VoxelCarving(VoxelCarving.Params(resolution=40))
    rep.build(sphere16)
    return rep


@pytest.mark.parametrize("keep_outside", [False, True])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_fast_carving_equals_reference(shape: str, keep_outside: bool) -> None:
    cap = analytic_captures(shape, size=0.45, views=10, width=24, height=24, fov_deg=40.0).train_set()
    origin, voxel, dims = grid_for_bounds(cap.bounds, 37)  # not a power of two: partial blocks
    fast = carve_fast(cap.mask, cap.cameras, origin, voxel, dims, keep_outside)
    ref = carve_reference(cap.mask, cap.cameras, origin, voxel, dims, keep_outside)
    np.testing.assert_array_equal(fast, ref)
    assert 0 < fast.sum() < fast.size


def test_agrees_with_open3d_carve_silhouette(sphere16: CaptureSet) -> None:
    cap = sphere16.train_set()
    origin, voxel, dims = grid_for_bounds(cap.bounds, 32)
    ours = carve_fast(cap.mask, cap.cameras, origin, voxel, dims)
    o3d = open3d_carve(cap.mask, cap.cameras, origin, voxel, dims)
    # Open3D keeps a voxel if any corner lands on the (bilinearly dilated) mask: a superset
    assert not (ours & ~o3d).any()
    # (one voxel shell + half a pixel: 1.45x on this coarse 32x32 fixture, 1.10x at 100x100 and 128^3)
    assert ours.sum() <= o3d.sum() <= 1.6 * ours.sum()


def test_volume_bounds_the_sphere_from_both_sides(built: VoxelCarving) -> None:
    vol = built.occ.sum() * built.voxel**3
    true = true_volume("sphere", 0.5)
    # the visual hull of 12 train views at 32x32 and 40^3; centre sampling loses up to ~half a voxel
    assert 0.9 * true <= vol <= 1.6 * true


def test_centre_occupied_outside_free(built: VoxelCarving, sphere16: CaptureSet) -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.2, -0.1, 0.1], [0.6, 0.6, 0.6], [5.0, 0.0, 0.0], [-0.61, 0.0, 0.0]])
    np.testing.assert_array_equal(built.query(pts), [1, 1, 0, 0, 0])


def test_save_load_identical(built: VoxelCarving, sphere16: CaptureSet, tmp_path: Path) -> None:
    path = built.save(tmp_path / "v.ply")
    assert (
        built.size()
        == path.stat().st_size
        == path.read_bytes().index(b"end_header\n") + 11 + 8 * (3 + 9 + 1) + 9 * built.occ.sum()
    )
    loaded = VoxelCarving.load(path)
    pts = np.random.default_rng(1).uniform(-0.7, 0.7, (5000, 3))
    np.testing.assert_array_equal(loaded.query(pts), built.query(pts))
    np.testing.assert_array_equal(loaded.colours, built.colours)
    cam = sphere16.cameras[int(sphere16.test[0])]
    a, b = built.render(cam), loaded.render(cam)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(np.nan_to_num(a[1], nan=-1), np.nan_to_num(b[1], nan=-1))


def test_ply_is_an_open3d_voxel_grid(built: VoxelCarving, tmp_path: Path) -> None:
    import open3d as o3d

    path = built.save(tmp_path / "v.ply")
    grid = o3d.io.read_voxel_grid(str(path))
    assert grid.voxel_size == pytest.approx(built.voxel, rel=1e-12)
    np.testing.assert_allclose(grid.origin, built.origin, rtol=0, atol=1e-12)
    idx = np.array([v.grid_index for v in grid.get_voxels()], np.int64)
    occ = np.zeros(built.occ.shape, bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    np.testing.assert_array_equal(occ, built.occ)
    # a voxel's world centre as Open3D computes it is ours
    k = tuple(np.argwhere(built.occ)[0])
    np.testing.assert_allclose(
        grid.get_voxel_center_coordinate(np.array(k)), built.origin + (np.array(k) + 0.5) * built.voxel
    )
    # and a grid Open3D re-saves loads back as the same map
    resaved = tmp_path / "o3d.ply"
    assert o3d.io.write_voxel_grid(str(resaved), grid)
    loaded = VoxelCarving.load(resaved)
    pts = np.random.default_rng(1).uniform(-0.7, 0.7, (5000, 3))
    np.testing.assert_array_equal(loaded.query(pts), built.query(pts))


def test_load_bounds_declared_dims(built: VoxelCarving, tmp_path: Path) -> None:
    data = built.save(tmp_path / "v.ply").read_bytes()
    dims = "dims {} {} {}".format(*built.occ.shape).encode()
    for bad in (b"dims 100000 100000 100000", b"dims 1500 1500 1500", b"dims 1 1 1", b"dims 2 x 2"):
        path = tmp_path / "bad.ply"
        path.write_bytes(data.replace(dims, bad, 1))
        with pytest.raises(InputError, match=r"bad\.ply.*(dims|outside)"):
            VoxelCarving.load(path)


def test_render_matches_sphere_depth(built: VoxelCarving, sphere16: CaptureSet) -> None:
    i = int(sphere16.test[0])
    rgb, depth = built.render(sphere16.cameras[i])
    true = sphere16.depth[i]
    both = np.isfinite(depth) & np.isfinite(true)
    assert both.sum() > 0.9 * np.isfinite(true).sum()
    # the hull's surface lies a little outside the sphere: entry depth is in front, within a few voxels
    err = true[both] - depth[both]
    assert np.median(err) > -built.voxel and np.percentile(np.abs(err), 90) < 4 * built.voxel
    assert (rgb[~np.isfinite(depth)] == 1.0).all()


def test_surface_points_deterministic(built: VoxelCarving) -> None:
    a, b = built.surface_points(300), built.surface_points(300)
    np.testing.assert_array_equal(a, b)
    r = np.linalg.norm(a, axis=1)
    assert np.abs(r - 0.5).max() < 3 * built.voxel
    assert surface_mask(built.occ).sum() < built.occ.sum()


def test_bad_input(sphere16: CaptureSet) -> None:
    with pytest.raises(ParamError, match="resolution"):
        VoxelCarving.Params(resolution=0)
    rep = VoxelCarving(VoxelCarving.Params(resolution=8))
    empty = sphere16.subset(list(range(sphere16.num_views)))
    empty.mask[:] = False
    with pytest.raises(InputError, match="silhouette"):
        rep.build(empty)
    rep.build(sphere16)
    with pytest.raises(InputError, match="NaN"):
        rep.query(np.array([[np.nan, 0.0, 0.0]]))


def test_load_rejects_truncated(built: VoxelCarving, tmp_path: Path) -> None:
    path = built.save(tmp_path / "v.ply")
    cut = tmp_path / "cut.ply"
    cut.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(InputError, match=r"cut\.ply"):
        VoxelCarving.load(cut)


@pytest.mark.parametrize("keep_outside", [False, True])
def test_survivor_carving_equals_whole_grid_carving(keep_outside: bool) -> None:
    """After the first silhouette the fast carver tests only the voxels still occupied and
    sums their colours in one pass: the same grid and colours as carving the whole grid with
    the per-voxel reference every frame."""
    # a narrow field of view: the grid reaches outside the images, so keep_outside matters
    cap = analytic_captures("sphere", size=0.45, views=10, width=40, height=24, fov_deg=20.0)
    reps = []
    for carver in ("fast", "reference"):
        rep = VoxelCarving(VoxelCarving.Params(resolution=37, carver=carver, keep_outside_image=keep_outside))
        rep.build(cap)
        reps.append(rep)
    np.testing.assert_array_equal(reps[0].occ, reps[1].occ)
    np.testing.assert_array_equal(reps[0].colours, reps[1].colours)
    assert 0 < reps[0].occ.sum() < reps[0].occ.size
