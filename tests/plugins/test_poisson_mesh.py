"""poisson_mesh: exact geometry on an analytic sphere, files, bad input, determinism in loops."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from repbench.core.analytic import analytic_captures, analytic_ground_truth
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.plugins._cloud import build_cloud
from repbench.plugins.poisson_mesh import PoissonMesh, oriented_normals

VOXEL = 0.05
RADIUS = 0.5
PARAMS = PoissonMesh.Params(depth=6, voxel_size=VOXEL)


@pytest.fixture(scope="module")
def sphere() -> CaptureSet:
    """16 views of 32x32 of a sphere of radius 0.5 m."""
    return analytic_captures("sphere", size=RADIUS, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def mesh(sphere: CaptureSet) -> PoissonMesh:
    rep = PoissonMesh(PARAMS)
    rep.build(sphere)
    return rep


def seen_side(points: np.ndarray) -> np.ndarray:
    """Points off the unseen bottom cap: no camera is below -30 degrees elevation, so Poisson
    invents the surface there (a fold that ray parity cannot read), and the test leaves it out."""
    return points[:, 2] > -0.6 * RADIUS


def test_mesh_lies_on_the_sphere(mesh: PoissonMesh, sphere: CaptureSet) -> None:
    truth = analytic_ground_truth(
        "sphere", RADIUS, grid=8, bounds=sphere.bounds, samples=200_000
    ).surface_points
    pts = mesh.surface_points(20_000)
    accuracy = cKDTree(truth).query(pts)[0].mean()
    seen = truth[truth[:, 2] > 0]
    completeness = cKDTree(pts).query(seen)[0].mean()
    assert accuracy < 0.1 * VOXEL
    assert completeness < 0.2 * VOXEL  # 20k samples are ~1 cm apart: half of that is the floor
    assert np.median(np.abs(np.linalg.norm(mesh.vertices, axis=1) - RADIUS)) < 0.05 * VOXEL


def test_normals_face_the_cameras(sphere: CaptureSet) -> None:
    cloud = build_cloud(sphere, VOXEL, 20, 2.0)
    n = oriented_normals(cloud, 3 * VOXEL)
    outward = cloud.points / np.linalg.norm(cloud.points, axis=1, keepdims=True)
    assert ((n * outward).sum(1) > 0.9).mean() > 0.99


def test_query_centre_inside_far_outside(mesh: PoissonMesh) -> None:
    pts = np.array(
        [[0.0, 0.0, 0.0], [0.1, -0.2, 0.2], [0.0, 0.0, 1.5 * RADIUS], [5.0, 5.0, 5.0], [1e6, 0, 0]]
    )
    np.testing.assert_array_equal(mesh.query(pts), np.array([1, 1, 0, 0, 0], np.float32))


def test_query_agrees_with_truth_and_reference_away_from_surface(sphere: CaptureSet) -> None:
    rep = PoissonMesh(PARAMS.replace(trim_quantile=0.0))  # closed: parity is well defined
    rep.build(sphere)
    rng = np.random.default_rng(2)
    pts = rng.uniform(sphere.bounds[0], sphere.bounds[1], (4000, 3))
    r = np.linalg.norm(pts, axis=1)
    far = (np.abs(r - RADIUS) > VOXEL) & seen_side(pts)
    occ = rep.query(pts)
    assert set(np.unique(occ)) <= {0.0, 1.0} and occ.dtype == np.float32
    np.testing.assert_array_equal(occ[far], (r[far] < RADIUS).astype(np.float32))
    few = pts[far][:150]
    np.testing.assert_array_equal(rep.query_reference(few), rep.query(few))


def test_trimmed_mesh_still_inside(mesh: PoissonMesh, sphere: CaptureSet) -> None:
    # the default trim opens the mesh where no camera looked; the 3-ray vote keeps the answer
    rng = np.random.default_rng(3)
    pts = rng.uniform(sphere.bounds[0], sphere.bounds[1], (4000, 3))
    r = np.linalg.norm(pts, axis=1)
    far = (np.abs(r - RADIUS) > VOXEL) & seen_side(pts)
    agree = mesh.query(pts[far]) == (r[far] < RADIUS)
    assert agree.mean() > 0.99


def test_trim_quantile_removes_low_density(sphere: CaptureSet) -> None:
    full = PoissonMesh(PARAMS.replace(trim_quantile=0.0))
    half = PoissonMesh(PARAMS.replace(trim_quantile=0.5))
    full.build(sphere)
    half.build(sphere)
    assert abs(len(half.vertices) - len(full.vertices) / 2) <= 0.02 * len(full.vertices)
    assert len(half.faces) < len(full.faces)
    assert half.faces.max() < len(half.vertices)


def test_save_load_identical(mesh: PoissonMesh, sphere: CaptureSet, tmp_path: Path) -> None:
    path = mesh.save(tmp_path / "mesh.ply")
    assert mesh.size() == path.stat().st_size
    loaded = PoissonMesh.load(path)
    np.testing.assert_array_equal(loaded.vertices, mesh.vertices)
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    np.testing.assert_array_equal(loaded.colors, mesh.colors)
    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    np.testing.assert_array_equal(loaded.query(pts), mesh.query(pts))
    cam = sphere.cameras[int(sphere.test[0])]
    for a, b in zip(loaded.render(cam), mesh.render(cam), strict=True):
        np.testing.assert_array_equal(np.nan_to_num(a, nan=-1), np.nan_to_num(b, nan=-1))
    np.testing.assert_array_equal(loaded.surface_points(50), mesh.surface_points(50))


def test_file_opens_in_open3d(mesh: PoissonMesh, tmp_path: Path) -> None:
    import open3d as o3d

    path = mesh.save(tmp_path / "mesh.ply")
    m = o3d.io.read_triangle_mesh(path)
    np.testing.assert_array_equal(np.asarray(m.vertices), mesh.vertices.astype(np.float64))
    np.testing.assert_array_equal(np.asarray(m.triangles), mesh.faces)
    cut = tmp_path / "cut.ply"
    cut.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(InputError, match=r"cut\.ply.*(cannot hold|early end)"):
        PoissonMesh.load(cut)


def test_resaved_by_open3d_and_trimesh_loads(mesh: PoissonMesh, tmp_path: Path) -> None:
    import open3d as o3d
    import trimesh

    path = mesh.save(tmp_path / "mesh.ply")
    o3d_path = tmp_path / "o3d.ply"
    assert o3d.io.write_triangle_mesh(str(o3d_path), o3d.io.read_triangle_mesh(str(path)), write_ascii=True)
    loaded = PoissonMesh.load(o3d_path)
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    np.testing.assert_array_equal(loaded.colors, mesh.colors)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=mesh.colors, process=False)
    tm_path = tmp_path / "trimesh.ply"
    tm_path.write_bytes(trimesh.exchange.ply.export_ply(tm))
    loaded = PoissonMesh.load(tm_path)
    np.testing.assert_array_equal(loaded.vertices, mesh.vertices)
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    np.testing.assert_array_equal(loaded.colors, mesh.colors)
    quads = tmp_path / "quads.ply"
    quads.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"
    )
    with pytest.raises(InputError, match=r"quads\.ply"):
        PoissonMesh.load(quads)


def test_point_cloud_file_is_not_a_mesh(sphere: CaptureSet, tmp_path: Path) -> None:
    from repbench.plugins.point_cloud import PointCloud

    pc = PointCloud()
    pc.build(sphere)
    with pytest.raises(InputError, match="no 'face' element"):
        PoissonMesh.load(pc.save(tmp_path / "cloud.ply"))


def test_bad_input(sphere: CaptureSet, mesh: PoissonMesh) -> None:
    empty = dataclasses.replace(sphere, depth=np.full_like(sphere.depth, np.nan))
    with pytest.raises(InputError, match="no valid depth pixels"):
        PoissonMesh(PARAMS).build(empty)
    with pytest.raises(InputError, match="NaN"):
        mesh.query(np.array([[0.0, 0.0, np.nan]]))
    for depth in (3, 13):
        with pytest.raises(ParamError, match="depth"):
            PoissonMesh.Params(depth=depth)
    with pytest.raises(ParamError, match="trim_quantile"):
        PoissonMesh.Params(trim_quantile=1.0)


def test_build_twice_in_a_loop_is_deterministic(sphere: CaptureSet) -> None:
    # Open3D's Poisson can hang with several threads when called repeatedly: n_threads=1
    meshes = []
    for _ in range(3):
        rep = PoissonMesh(PARAMS)
        rep.build(sphere)
        meshes.append(rep)
    for other in meshes[1:]:
        np.testing.assert_array_equal(other.vertices, meshes[0].vertices)
        np.testing.assert_array_equal(other.faces, meshes[0].faces)
        np.testing.assert_array_equal(other.colors, meshes[0].colors)


def test_render_matches_the_capture(mesh: PoissonMesh, sphere: CaptureSet) -> None:
    i = int(sphere.test[0])
    rgb, depth = mesh.render(sphere.cameras[i])
    truth = sphere.depth[i]
    hit, true_hit = np.isfinite(depth), np.isfinite(truth)
    assert (hit & true_hit).sum() / (hit | true_hit).sum() > 0.95
    both = hit & true_hit
    assert np.abs(depth[both] - truth[both]).max() < VOXEL
    assert np.median(np.abs(depth[both] - truth[both])) < 0.1 * VOXEL
    assert (rgb[~hit] == sphere.background).all()
    assert np.abs(rgb[both] - sphere.target_rgb(i)[both]).mean() < 0.05
