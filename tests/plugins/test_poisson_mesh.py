"""poisson_mesh: exact geometry on an analytic sphere, files, bad input, determinism in loops."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from repbench.core.analytic import analytic_captures, analytic_ground_truth, render_views
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.poses import hemisphere_poses
from repbench.plugins._cloud import build_cloud, median_spacing
from repbench.plugins.poisson_mesh import PoissonMesh, near_input, oriented_normals, poisson_cell, trim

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
    rep = PoissonMesh(PARAMS.replace(trim_quantile=0.0, trim_distance=0.0))  # closed: parity is defined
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
    full = PoissonMesh(PARAMS.replace(trim_quantile=0.0, trim_distance=0.0))
    half = PoissonMesh(PARAMS.replace(trim_quantile=0.5, trim_distance=0.0))
    full.build(sphere)
    half.build(sphere)
    assert abs(len(half.vertices) - len(full.vertices) / 2) <= 0.02 * len(full.vertices)
    assert len(half.faces) < len(full.faces)
    assert half.faces.max() < len(half.vertices)


PLATE = 0.4  # half-edge of the thin plate, metres
PLATE_VOXEL = 0.04
SLAB = 0.08  # thickness of the plate with sides, metres


def plate_captures(thickness: float = 0.0, views: int = 12, width: int = 40, height: int = 24) -> CaptureSet:
    """A square plate (|x|, |y| <= PLATE, -thickness <= z <= 0) seen from above only: every
    camera is 20 to 90 degrees above it, so no ray reaches its underside."""
    poses = hemisphere_poses(views, 3.0, np.zeros(3), min_elevation_deg=20.0, seed=0)
    cams = [Camera.from_fov(30.0, width, height, p) for p in poses]
    lo, hi = np.array([-PLATE, -PLATE, -thickness]), np.array([PLATE, PLATE, 0.0])

    def hit(o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # slab test; a zero-thickness plate is its top face alone
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (lo - o) / d, (hi - o) / d
        near = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
        far = np.where(np.isnan(t0), np.inf, np.maximum(t0, t1))
        axis = near.argmax(1)
        t_in = near.max(1)
        p = o + d * np.where(np.isfinite(t_in), t_in, 0)[:, None]
        ok = (t_in <= far.min(1) + 1e-9) & (t_in > 0) & (np.abs(p[:, :2]) <= PLATE + 1e-9).all(1)
        normal = np.zeros_like(o)
        normal[np.arange(len(o)), axis] = -np.sign(d[np.arange(len(o)), axis])
        return np.where(ok, t_in, np.inf), normal

    def colour(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
        return 0.5 + 0.4 * np.sin(4.0 * p)

    rgb, depth, mask = render_views(cams, hit, colour)
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=mask,
        cameras=cams,
        near=2.0,
        far=4.0,
        bounds=np.array([[-0.5, -0.5, -0.5], [0.5, 0.5, 0.5]]),
        background=np.ones(3, np.float32),
        train=np.arange(views - 2),
        test=np.arange(views - 2, views),
        metadata={"object": "test:plate"},
    )


@pytest.fixture(scope="module")
def plate() -> CaptureSet:
    return plate_captures()


@pytest.mark.parametrize("thickness", [0.0, SLAB])  # a sheet; a plate with sides
@pytest.mark.parametrize("quantile", [0.02, 0.0])  # the default; the distance rule alone
def test_no_surface_where_no_point_was(thickness: float, quantile: float) -> None:
    caps = plate_captures(thickness)
    params = PoissonMesh.Params(depth=6, voxel_size=PLATE_VOXEL, trim_quantile=quantile)
    rep = PoissonMesh(params)
    rep.build(caps)
    cloud = params.build_cloud(caps)
    assert cloud.points[:, 2].min() > -thickness - 1e-6 and cloud.points[:, 2].max() < 1e-6
    # the build's threshold: trim_distance spacings, each at least the voxel (the cell is smaller)
    assert poisson_cell(cloud.points, params.depth) < PLATE_VOXEL
    spacing = max(PLATE_VOXEL, median_spacing(cloud.points.astype(np.float32)))
    reach = params.trim_distance * spacing
    assert len(rep.faces) > 100
    gap = cKDTree(cloud.points).query(rep.vertices.astype(np.float64))[0]
    assert gap.max() <= reach * (1 + 1e-6)  # no vertex farther than the threshold from a point
    # no surface on the unseen side: every triangle lies within the reach of the seen faces
    tri = rep.vertices[rep.faces]
    assert tri[..., 2].max() <= reach and tri[..., 2].min() >= -thickness - reach
    assert (np.abs(tri[..., :2]) <= PLATE + reach).all()
    # the top is still there, covered
    top = np.random.default_rng(0).uniform(-0.8 * PLATE, 0.8 * PLATE, (500, 2))
    d = rep.distance_exact(np.column_stack([top, np.zeros(len(top))]))
    assert np.quantile(d, 0.99) < 0.25 * PLATE_VOXEL
    # untrimmed, Poisson closes the open plate with surface beyond the threshold
    closed = PoissonMesh(params.replace(trim_quantile=0.0, trim_distance=0.0))
    closed.build(caps)
    assert cKDTree(cloud.points).query(closed.vertices.astype(np.float64))[0].max() > reach


def test_open_plate_query_distance_and_render_agree_with_the_sheet(plate: CaptureSet) -> None:
    rep = PoissonMesh(PoissonMesh.Params(depth=6, voxel_size=PLATE_VOXEL))
    rep.build(plate)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.7 * PLATE, 0.7 * PLATE, (300, 2))
    below = np.column_stack([xy, np.full(len(xy), -0.2)])
    above = np.column_stack([xy, np.full(len(xy), 0.2)])
    # a sheet has no inside: most rays from below or above leave without crossing it
    assert rep.query(below).max() == 0 and rep.query(above).max() == 0
    np.testing.assert_array_equal(rep.query_reference(below[:50]), rep.query(below[:50]))
    # the distance is to the trimmed sheet (no blob below it to be nearer)
    np.testing.assert_allclose(rep.distance(below), 0.2, atol=0.02)
    np.testing.assert_allclose(rep.distance_exact(below), 0.2, atol=0.01)
    i = int(plate.test[0])
    _, depth = rep.render(plate.cameras[i])
    truth = plate.depth[i]
    both = np.isfinite(depth) & np.isfinite(truth)
    assert both.sum() > 0.9 * np.isfinite(truth).sum()
    assert np.median(np.abs(depth[both] - truth[both])) < 0.1 * PLATE_VOXEL


def test_near_input_keeps_exactly_the_vertices_within_the_distance() -> None:
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    vertices = np.array([[0.0, 0.0, 0.09], [1.0, 0.1, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, -0.11]])
    np.testing.assert_array_equal(near_input(vertices, points, 0.1), [True, True, False, False])
    assert near_input(vertices, points, 0.0).all() and near_input(vertices, points, np.inf).all()
    keep, faces = trim(
        vertices, np.array([[0, 1, 2], [0, 1, 1]]), np.ones(4), 0.0, near_input(vertices, points, 0.1)
    )
    np.testing.assert_array_equal(keep, [True, True, False, False])
    np.testing.assert_array_equal(faces, [[0, 1, 1]])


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
    for reach in (-0.5, 101.0):
        with pytest.raises(ParamError, match="trim_distance"):
            PoissonMesh.Params(trim_distance=reach)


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
