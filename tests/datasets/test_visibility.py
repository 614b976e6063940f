"""The ground-truth surface a camera could see: exact answers on a sphere and a box."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet
from repbench.core.visibility import visible_mask
from repbench.datasets.formats import load_captures, save_captures
from repbench.datasets.summary import capture_summary

UP = np.array([0.0, 0.0, 1.0])


def _cam(eye: list[float], target: list[float], fov: float = 40.0) -> Camera:
    return Camera.from_fov(fov, 64, 64, look_at(np.asarray(eye), np.asarray(target), UP))


def _sphere(r: float = 0.5, n: int = 20000) -> tuple[np.ndarray, trimesh.Trimesh]:
    # samples on the mesh's triangles, as the capture's ground truth has them
    mesh = trimesh.creation.icosphere(5, radius=r)
    return np.asarray(trimesh.sample.sample_surface(mesh, n, seed=1)[0]), mesh


def test_sphere_from_one_side_sees_the_exact_cap() -> None:
    # a camera at distance d sees the cap x >= r^2 / d (tangent cone); its area is (1 - r/d) / 2
    r, d = 0.5, 3.0
    pts, mesh = _sphere(r)
    seen = visible_mask(pts, mesh.vertices, mesh.faces, [_cam([d, 0, 0], [0, 0, 0])])
    edge = r * r / d
    margin = 0.01  # the icosphere's silhouette differs from the exact sphere's by less
    assert seen[pts[:, 0] > edge + margin].all()
    assert not seen[pts[:, 0] < edge - margin].any()
    assert seen.mean() == pytest.approx((1 - r / d) / 2, abs=0.01)


def test_points_outside_the_image_or_behind_are_not_seen() -> None:
    pts, mesh = _sphere()
    narrow = _cam([3.0, 0, 0], [0, 0, 0], fov=2.0)  # images only a 5 cm patch around x-axis
    seen = visible_mask(pts, mesh.vertices, mesh.faces, [narrow])
    assert seen.any() and (np.abs(pts[seen, 1:]) < 0.06).all()
    away = _cam([3.0, 0, 0], [6.0, 0, 0])  # looks away from the sphere
    assert not visible_mask(pts, mesh.vertices, mesh.faces, [away]).any()


def test_a_wide_image_sees_twice_as_far_sideways_as_up_and_down() -> None:
    # a 64x32 camera (width twice the height) faces a wall: u runs to the width, v to the height
    d, fov = 3.0, 30.0
    cam = Camera.from_fov(fov, 64, 32, look_at(np.array([d, 0.0, 0.0]), np.zeros(3), UP))
    half_h = d * math.tan(math.radians(fov / 2))  # 0.80 m up and down
    half_w = 2 * half_h  # 1.61 m sideways
    e = 2.0
    wall = np.array([[0, -e, -e], [0, e, -e], [0, e, e], [0, -e, e]], np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    g = np.linspace(-e + 0.01, e - 0.01, 121)
    y, z = (a.ravel() for a in np.meshgrid(g, g))
    pts = np.stack([np.zeros_like(y), y, z], axis=1)
    seen = visible_mask(pts, wall, faces, [cam])
    margin = 0.02
    inside = (np.abs(y) < half_w - margin) & (np.abs(z) < half_h - margin)
    outside = (np.abs(y) > half_w + margin) | (np.abs(z) > half_h + margin)
    assert inside.sum() > 1000 and outside.sum() > 1000
    assert seen[inside].all()
    assert not seen[outside].any()


def _box_on_ground(h: float = 0.4, n: int = 30000) -> tuple[np.ndarray, trimesh.Trimesh]:
    mesh = trimesh.creation.box(extents=[2 * h] * 3)
    mesh.apply_translation([0, 0, h])
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    return np.asarray(pts), mesh


def _ring(elevation_deg: float, views: int = 8, dist: float = 4.0) -> list[Camera]:
    e = math.radians(elevation_deg)
    out = []
    for k in range(views):
        a = 2 * math.pi * k / views
        eye = [dist * math.cos(e) * math.cos(a), dist * math.cos(e) * math.sin(a), 0.4 + dist * math.sin(e)]
        out.append(_cam(eye, [0, 0, 0.4]))
    return out


def test_box_on_the_ground_seen_from_above_hides_only_its_bottom() -> None:
    pts, mesh = _box_on_ground()
    seen = visible_mask(pts, mesh.vertices, mesh.faces, _ring(30.0), ground_z=0.0)
    bottom = pts[:, 2] < 1e-9
    assert bottom.sum() > 1000
    assert not seen[bottom].any()  # the face the box stands on
    # top and the four sides, each faced by a camera (but a sliver touching the ground)
    assert seen[pts[:, 2] > 1e-3].all()
    assert seen.mean() == pytest.approx(5 / 6, abs=0.01)


def test_the_ground_plane_occludes_cameras_below_it() -> None:
    pts, mesh = _box_on_ground()
    below = _ring(-20.0)  # cameras under z = 0 look up at the box through the ground
    assert visible_mask(pts, mesh.vertices, mesh.faces, below).mean() == pytest.approx(5 / 6, abs=0.01)
    assert not visible_mask(pts, mesh.vertices, mesh.faces, below, ground_z=0.0).any()


def test_without_ground_the_bottom_is_hidden_by_the_box_itself() -> None:
    pts, mesh = _box_on_ground()
    seen = visible_mask(pts, mesh.vertices, mesh.faces, _ring(30.0))
    inner = (pts[:, 2] < 1e-9) & (np.abs(pts[:, :2]).max(1) < 0.4 - 1e-3)  # away from the edges
    assert inner.sum() > 1000 and not seen[inner].any()


def test_an_occluder_hides_what_is_behind_it() -> None:
    pts, mesh = _sphere(0.3)
    wall = trimesh.creation.box(extents=[0.05, 2.0, 2.0])
    wall.apply_translation([1.5, 0, 0])
    both = trimesh.util.concatenate([mesh, wall])
    cam = _cam([3.0, 0, 0], [0, 0, 0])
    assert visible_mask(pts, mesh.vertices, mesh.faces, [cam]).any()
    assert not visible_mask(pts, both.vertices, both.faces, [cam]).any()


def test_captures_carry_visible_points_through_save_and_load(
    tmp_path: Path, box_captures: CaptureSet
) -> None:
    gt = box_captures.ground_truth
    assert gt is not None and gt.visible_points is not None
    assert 0 < len(gt.visible_points) <= len(gt.surface_points)
    # a subset of the surface samples, in their order
    keep = visible_mask(gt.surface_points, gt.vertices, gt.faces, box_captures.cameras)
    np.testing.assert_array_equal(gt.visible_points, gt.surface_points[keep])
    loaded = load_captures(save_captures(box_captures, tmp_path / "cap")).ground_truth
    assert loaded is not None and loaded.visible_points is not None
    np.testing.assert_array_equal(loaded.visible_points, gt.visible_points)
    s = capture_summary(box_captures)["ground_truth"]
    assert s["visible_samples"] == len(gt.visible_points)
    assert s["visible_fraction"] == round(len(gt.visible_points) / len(gt.surface_points), 4)
