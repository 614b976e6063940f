"""The PyBullet capture generator: images agree with the simulator's exact ground truth."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import InputError
from repbench.datasets.formats import load_captures, save_captures
from repbench.datasets.ground_truth import winding_number
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

TINY = CaptureOptions(views=16, width=32, height=32, gt_samples=20_000, gt_grid=32)


@pytest.fixture(scope="module")
def r2d2() -> CaptureSet:
    """16 views of 32 x 32 of the default object, R2D2 on the ground."""
    return generate_captures(TINY)


def _scene(gt: GroundTruth):  # type: ignore[no-untyped-def]
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(gt.vertices.astype(np.float32)), o3d.core.Tensor(gt.faces.astype(np.uint32))
    )
    return scene


def _distance(gt: GroundTruth, points: NDArray[np.float64]) -> NDArray[np.float32]:
    import open3d as o3d

    return np.asarray(_scene(gt).compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy())


def _ray_t(cs: CaptureSet, i: int) -> NDArray[np.float32]:
    """(H, W) depth of the GT mesh along the stored camera's pixel-centre rays (inf on a miss)."""
    import open3d as o3d

    cam = cs.cameras[i]
    assert cs.ground_truth is not None
    o, d = cam.rays()
    rays = o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
    return np.asarray(_scene(cs.ground_truth).cast_rays(rays)["t_hit"].numpy()).reshape(cam.height, cam.width)


def _box_file(tmp_path: Path, suffix: str, extents: tuple[float, float, float] = (0.4, 0.3, 0.2)) -> Path:
    import trimesh

    path = tmp_path / f"box{suffix}"
    trimesh.creation.box(extents=extents).export(path)
    return path


def test_shapes_and_conventions(r2d2: CaptureSet) -> None:
    n, h, w = 16, 32, 32
    assert r2d2.rgb.shape == (n, h, w, 3) and r2d2.rgb.dtype == np.uint8
    assert r2d2.depth.shape == (n, h, w) and r2d2.depth.dtype == np.float32
    assert r2d2.mask.shape == (n, h, w) and r2d2.mask.dtype == bool
    # depth is finite exactly on the object
    assert np.array_equal(np.isfinite(r2d2.depth), r2d2.mask)
    assert 0 < r2d2.near < np.nanmin(r2d2.depth) and np.nanmax(r2d2.depth) < r2d2.far
    assert len(r2d2.train) + len(r2d2.test) == n and len(r2d2.test) == 2
    assert np.array_equal(r2d2.background, np.ones(3, np.float32))
    md = r2d2.metadata
    assert md["object"] == "r2d2.urdf" and md["simulator"] == "pybullet/TinyRenderer"
    assert md["options"]["views"] == n and md["seed"] == 0 and md["pybullet_api_version"] > 0
    for cam in r2d2.cameras:
        assert math.isclose(cam.fov_y_deg, 17.70, rel_tol=1e-9)
        assert (cam.cx, cam.cy) == (w / 2, h / 2)


def test_object_placed_on_ground_and_centred(r2d2: CaptureSet) -> None:
    gt = r2d2.ground_truth
    assert gt is not None
    lo, hi = gt.vertices.min(0), gt.vertices.max(0)
    assert abs(lo[2]) < 1e-6
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-6)
    assert 0.9 < hi[2] < 1.2  # R2D2 is about a metre tall
    assert (r2d2.bounds[0] < lo).all() and (r2d2.bounds[1] > hi).all()


def test_depth_lands_on_ground_truth_surface(r2d2: CaptureSet) -> None:
    assert r2d2.ground_truth is not None
    for i, cam in enumerate(r2d2.cameras):
        pts, _ = cam.unproject(r2d2.depth[i])
        dist = _distance(r2d2.ground_truth, pts)
        footprint = float(np.nanmean(r2d2.depth[i])) / cam.fx  # metres one pixel covers
        assert dist.mean() < 0.2 * footprint, (i, dist.mean(), footprint)
        assert np.median(dist) < 0.05 * footprint, (i, np.median(dist), footprint)


def test_pixel_centres_match_stored_cameras(r2d2: CaptureSet) -> None:
    """Rendered depth equals the GT ray depth through the pixel centres (no half-pixel shift)."""
    errs = []
    for i in range(r2d2.num_views):
        t = _ray_t(r2d2, i)
        both = np.isfinite(t) & r2d2.mask[i]
        errs.append(np.abs(t[both] - r2d2.depth[i][both]))
    e = np.concatenate(errs)
    assert np.median(e) < 2e-3, np.median(e)


def test_mask_agrees_with_ground_truth_projection(r2d2: CaptureSet) -> None:
    from scipy.ndimage import binary_dilation

    gt = r2d2.ground_truth
    assert gt is not None
    inside, total, hit, rays = 0, 0, 0, 0
    for i, cam in enumerate(r2d2.cameras):
        uv, z = cam.project(gt.surface_points)
        assert (z > 0).all()
        col, row = np.floor(uv).astype(int).T
        ok = (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        assert ok.all(), "the whole object is in frame"
        grown = binary_dilation(r2d2.mask[i], np.ones((3, 3), bool))
        inside += int(grown[row, col].sum())
        total += len(uv)
        t = _ray_t(r2d2, i)
        hit += int(np.isfinite(t)[r2d2.mask[i]].sum())
        rays += int(r2d2.mask[i].sum())
    assert inside / total >= 0.98, inside / total
    assert hit / rays >= 0.97, hit / rays


def test_ground_is_visible_but_not_in_the_mask(r2d2: CaptureSet) -> None:
    bare = generate_captures(replace(TINY, ground=False, gt_samples=100, gt_grid=4))
    # the ground never occludes the object (it sits on it), so the masks are the same
    assert np.array_equal(bare.mask, r2d2.mask)
    off = ~r2d2.mask
    assert (r2d2.rgb[off] != 255).any(axis=-1).mean() > 0.5, "the ground shows around the object"
    assert (bare.rgb[~bare.mask] == 255).all(), "white where nothing is hit"


def test_deterministic_files(tmp_path: Path) -> None:
    opts = CaptureOptions(views=4, width=16, height=16, gt_samples=2000, gt_grid=16)
    a = save_captures(generate_captures(opts), tmp_path / "a")
    b = save_captures(generate_captures(opts), tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert len(files) > 10
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    back = load_captures(a)
    assert back.num_views == 4 and back.ground_truth is not None


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"object": "no_such_robot.urdf"}, "object='no_such_robot.urdf'"),
        ({"object": "/nonexistent/thing.obj"}, "object='/nonexistent/thing.obj'"),
        ({"object": "r2d2.txt"}, "object='r2d2.txt'"),
        ({"views": 0}, "views=0"),
        ({"fov_deg": 0.0}, "fov_deg=0.0"),
        ({"fov_deg": 180.0}, "fov_deg=180.0"),
        ({"width": 7}, "width=7"),
        ({"height": 4}, "height=4"),
        ({"radius": 0.0}, "radius=0.0"),
        ({"radius": -2.0}, "radius=-2.0"),
        ({"radius": 0.3}, "radius=0.3"),  # inside R2D2's bounding sphere: near would be <= 0
        ({"test_fraction": 1.0}, "test_fraction=1.0"),
    ],
)
def test_bad_options_raise_input_error(change: dict[str, object], name: str) -> None:
    with pytest.raises(InputError, match=name.replace("(", r"\(").replace(".", r"\.")):
        generate_captures(replace(TINY, **change))  # type: ignore[arg-type]


def test_object_no_view_sees(tmp_path: Path) -> None:
    tiny_box = _box_file(tmp_path, ".obj", (0.01, 0.01, 0.01))
    opts = CaptureOptions(object=str(tiny_box), views=2, width=8, height=8, radius=100.0, gt_samples=100)
    with pytest.raises(InputError, match="no view sees the object"):
        generate_captures(opts)


def test_camera_at_the_pole() -> None:
    cs = generate_captures(replace(TINY, views=1, max_elevation_deg=90.0, gt_samples=100, gt_grid=4))
    c2w = cs.cameras[0].c2w
    assert np.isfinite(c2w).all()
    np.testing.assert_allclose(c2w[:3, 2], [0, 0, 1], atol=1e-9)  # looks straight down
    assert cs.mask[0].any() and np.isfinite(cs.depth[0][cs.mask[0]]).all()


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply"])
def test_mesh_file_object(tmp_path: Path, suffix: str) -> None:
    ext = (0.4, 0.3, 0.2)
    opts = CaptureOptions(
        object=str(_box_file(tmp_path, suffix, ext)),
        views=6,
        width=32,
        height=32,
        gt_samples=5000,
        gt_grid=48,
    )
    cs = generate_captures(opts)
    gt = cs.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt.vertices.min(0), [-0.2, -0.15, 0.0], atol=1e-6)
    np.testing.assert_allclose(gt.vertices.max(0), [0.2, 0.15, 0.2], atol=1e-6)
    volume = gt.occupancy.sum() * gt.occupancy_voxel**3
    assert volume == pytest.approx(math.prod(ext), rel=0.06)
    assert cs.mask.mean() > 0.05
    for i, cam in enumerate(cs.cameras):
        pts, _ = cam.unproject(cs.depth[i])
        assert _distance(gt, pts).mean() < 0.1 * float(np.nanmean(cs.depth[i])) / cam.fx


def test_overlapping_links_union_and_frames(tmp_path: Path) -> None:
    """Two overlapping boxes on two links, each with an inertial origin away from its visual.

    Occupancy is the union (parity over the concatenated mesh would carve out the overlap),
    surface samples lie on the union's outer surface, and the visuals are placed by their
    link frames, not their centres of mass (base and child alike).
    """
    urdf = tmp_path / "two_boxes.urdf"
    urdf.write_text(
        """<?xml version="1.0"?>
<robot name="two_boxes">
  <link name="base">
    <visual><geometry><box size="0.4 0.4 0.4"/></geometry></visual>
    <inertial><origin xyz="0.1 -0.05 0.08" rpy="0.3 0 0.2"/><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
  </link>
  <link name="top">
    <visual><origin xyz="0 0 0.1"/><geometry><box size="0.2 0.2 0.4"/></geometry></visual>
    <inertial><origin xyz="0.05 0 0.3" rpy="0 0.7 0"/><mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
  </link>
  <joint name="j" type="fixed"><parent link="base"/><child link="top"/><origin xyz="0 0 0.2"/></joint>
</robot>
"""
    )
    cs = generate_captures(
        CaptureOptions(object=str(urdf), views=6, width=32, height=32, gt_samples=20_000, gt_grid=64)
    )
    gt = cs.ground_truth
    assert gt is not None
    # base cube 0.4^3 on the ground; the top box spans z 0.1..0.5 above the base's centre
    np.testing.assert_allclose(gt.vertices.min(0), [-0.2, -0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(gt.vertices.max(0), [0.2, 0.2, 0.7], atol=1e-6)
    union = 0.4**3 + 0.2 * 0.2 * 0.3
    assert gt.occupancy.sum() * gt.occupancy_voxel**3 == pytest.approx(union, rel=0.05)
    # no sample on the part of the top box buried in the cube
    p = gt.surface_points
    buried = (np.abs(p[:, :2]) < 0.099).all(1) & (p[:, 2] > 0.201) & (p[:, 2] < 0.399)
    assert not buried.any()
    for i, cam in enumerate(cs.cameras):
        pts, _ = cam.unproject(cs.depth[i])
        assert _distance(gt, pts).mean() < 0.1 * float(np.nanmean(cs.depth[i])) / cam.fx


def test_winding_number_matches_closed_mesh() -> None:
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.5, 1.5, (2000, 3))
    r = np.linalg.norm(pts, axis=1)
    pts = pts[np.abs(r - 1) > 0.05]  # away from the facets
    w = winding_number(pts, np.asarray(mesh.triangles))
    assert np.array_equal(w > 0.5, np.linalg.norm(pts, axis=1) < 1)
    np.testing.assert_allclose(w, np.round(w), atol=1e-6)


def test_visible_ground_truth_is_the_seen_part_of_the_surface(r2d2: CaptureSet) -> None:
    gt = r2d2.ground_truth
    assert gt is not None and gt.visible_points is not None
    frac = len(gt.visible_points) / len(gt.surface_points)
    assert 0.3 < frac < 1.0  # the underside and the feet's soles are never seen
    # the ground plane hides what touches it; every kept point lies above it
    assert gt.visible_points[:, 2].min() > 0
    assert (gt.surface_points[:, 2] < 1e-4).any()
