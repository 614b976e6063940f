"""The shared plugin kernels (plugins/_*.py) against plain references and other libraries."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage

from repbench.core.analytic import analytic_captures
from repbench.core.camera import Camera, look_at
from repbench.core.errors import InputError
from repbench.plugins._carving import carve_points, dilate_masks, in_silhouette
from repbench.plugins._grid import (
    grid_lookup,
    render_grid,
    sample_surface_voxels,
    surface_mask,
    voxel_centres,
)
from repbench.plugins._raycast import raycasting_scene, render_mesh

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


def _camera(w: int = 9, h: int = 7, eye: tuple[float, float, float] = (2.5, -3.0, 2.0)) -> Camera:
    return Camera.from_fov(40.0, w, h, look_at(np.array(eye), np.zeros(3), np.array([0.0, 0.0, 1.0])))


# ------------------------------------------------------------------------------ _grid
def test_grid_lookup_matches_a_per_point_loop_in_numpy_and_torch() -> None:
    rng = np.random.default_rng(0)
    grid = rng.integers(-1, 2, (4, 5, 3)).astype(np.int8)
    coords = rng.uniform(-1.5, 6.5, (500, 3))
    coords[:5] = [[0, 0, 0], [3.999, 4.999, 2.999], [4, 0, 0], [-1e-9, 1, 1], [1, 5, 0]]
    ref = np.empty(len(coords), np.int8)
    for i, c in enumerate(coords):
        k = np.floor(c).astype(int)
        ok = all(0 <= k[a] < grid.shape[a] for a in range(3))
        ref[i] = grid[k[0], k[1], k[2]] if ok else 7
    got = grid_lookup(grid, coords, 7)
    assert got.dtype == np.int8
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(
        grid_lookup(torch.from_numpy(grid), torch.from_numpy(coords), 7).numpy(), ref
    )
    # any leading shape
    np.testing.assert_array_equal(grid_lookup(grid, coords.reshape(50, 10, 3), 7), ref.reshape(50, 10))


def _first_hit_reference(
    occ: np.ndarray, origin: np.ndarray, voxel: float, o: np.ndarray, d: np.ndarray
) -> tuple[bool, float, tuple[int, ...]]:
    """Slab-test the ray against every occupied voxel's own box; the nearest entry wins."""
    best, cell = np.inf, (-1, -1, -1)
    for idx in np.argwhere(occ):
        lo = origin + idx * voxel
        t0, t1 = (lo - o) / d, (lo + voxel - o) / d
        t_in, t_out = max(np.minimum(t0, t1).max(), 0.0), np.maximum(t0, t1).min()
        if t_out > t_in and t_in < best:
            best, cell = t_in, tuple(idx)
    return bool(np.isfinite(best)), float(best), cell


def test_render_grid_matches_a_brute_force_first_hit() -> None:
    rng = np.random.default_rng(1)
    occ = rng.random((5, 4, 6)) < 0.25
    origin, voxel = np.array([-0.5, -0.4, -0.6]), 0.2
    cam = _camera()
    colours = {}

    def colour(cells: np.ndarray, axes: np.ndarray) -> np.ndarray:
        for c in cells:
            colours[tuple(c)] = True
        return (cells / 10.0).astype(np.float32)

    rgb, depth = render_grid(occ, origin, voxel, cam, np.array([1.0, 0.0, 1.0], np.float32), colour)
    o, d = cam.rays()
    n_hit = 0
    for i, (oo, dd) in enumerate(zip(o, d, strict=True)):
        hit, t, cell = _first_hit_reference(occ, origin, voxel, oo, dd)
        px = rgb.reshape(-1, 3)[i]
        if hit:
            n_hit += 1
            assert depth.reshape(-1)[i] == pytest.approx(t, abs=1e-6)
            np.testing.assert_allclose(px, np.array(cell) / 10.0, atol=1e-6)
        else:
            assert np.isnan(depth.reshape(-1)[i])
            np.testing.assert_array_equal(px, [1.0, 0.0, 1.0])
    assert 0 < n_hit < len(o)


def test_surface_voxel_samples_are_seeded_centres_of_surface_voxels() -> None:
    occ = np.zeros((6, 6, 6), bool)
    occ[1:5, 1:5, 1:5] = True
    origin, voxel = np.array([1.0, 2.0, 3.0]), 0.5
    pts = sample_surface_voxels(occ, origin, voxel, 200, "box")
    np.testing.assert_array_equal(pts, sample_surface_voxels(occ, origin, voxel, 200, "box"))
    cells = np.floor((pts - origin) / voxel).astype(int)
    assert surface_mask(occ)[cells[:, 0], cells[:, 1], cells[:, 2]].all()
    np.testing.assert_allclose(pts, voxel_centres(cells, origin, voxel), atol=1e-6)
    assert len(np.unique(sample_surface_voxels(occ, origin, voxel, 56, "box"), axis=0)) == 56  # 64 - 2^3
    with pytest.raises(InputError, match="empty map; no surface"):
        sample_surface_voxels(np.zeros((2, 2, 2), bool), origin, voxel, 3, "empty map")


# ------------------------------------------------------------------------------ _carving
def _pixel_reference(cam: Camera, p: np.ndarray) -> tuple[int, int] | None:
    """The pixel of one point through the intrinsic matrix K [R | t] (the pre-kernel formula)."""
    w2c = np.linalg.inv(cam.c2w)
    k = np.array([[cam.fx, 0.0, -cam.cx], [0.0, -cam.fy, -cam.cy], [0.0, 0.0, -1.0]])
    hom = k @ (w2c[:3, :3] @ p + w2c[:3, 3])
    if hom[2] <= 1e-12:
        return None
    u, v = int(np.floor(hom[0] / hom[2])), int(np.floor(hom[1] / hom[2]))
    return (v, u) if 0 <= u < cam.width and 0 <= v < cam.height else None


@pytest.mark.parametrize("keep_outside", [False, True])
def test_in_silhouette_and_carve_points_match_a_per_point_loop(keep_outside: bool) -> None:
    rng = np.random.default_rng(2)
    cams = [_camera(eye=e) for e in [(2.5, -3.0, 2.0), (-3.0, 0.5, 1.0), (0.3, 0.2, 4.0)]]
    masks = rng.random((3, 7, 9)) < 0.6
    pts = rng.uniform(-1.5, 1.5, (300, 3))
    pts[:3] = [[2.5, -3.0, 2.0], [5.0, -6.0, 4.0], [0.0, 0.0, 0.0]]  # at / behind camera 0, centre
    keep_ref = np.ones(len(pts), bool)
    for mask, cam in zip(masks, cams, strict=True):
        ref = np.array([keep_outside if (px := _pixel_reference(cam, p)) is None else mask[px] for p in pts])
        np.testing.assert_array_equal(in_silhouette(mask, cam, pts, keep_outside), ref)
        keep_ref &= ref
    np.testing.assert_array_equal(carve_points(masks, cams, pts, keep_outside), keep_ref)
    assert 0 < keep_ref.sum() < len(pts)


def test_dilate_masks_is_scipy_binary_dilation_with_a_cross() -> None:
    masks = np.random.default_rng(3).random((2, 11, 13)) < 0.05
    cross = ndimage.generate_binary_structure(2, 1)[None]  # 4-neighbourhood, per view
    for px in (0, 1, 3):
        want = ndimage.binary_dilation(masks, cross, iterations=px) if px else masks
        np.testing.assert_array_equal(dilate_masks(masks, px), want)


# ------------------------------------------------------------------------------ _raycast
def _mt_reference(o: np.ndarray, d: np.ndarray, tri: np.ndarray) -> tuple[float, float, float]:
    """Möller-Trumbore: (t, u, v) of the ray's hit with one triangle, t = inf on a miss."""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    p = np.cross(d, e2)
    det = e1 @ p
    if abs(det) < 1e-12:
        return np.inf, 0.0, 0.0
    s = o - tri[0]
    u = (s @ p) / det
    q = np.cross(s, e1)
    v = (d @ q) / det
    t = (e2 @ q) / det
    return (t, u, v) if u >= 0 and v >= 0 and u + v <= 1 and t > 0 else (np.inf, 0.0, 0.0)


def test_render_mesh_matches_moller_trumbore() -> None:
    verts = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0], [-0.5, -0.5, 0.6], [0.5, -0.5, 0.6], [0, 0.4, 0.6]])
    verts = verts.astype(np.float32)
    faces = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    colors = np.array(
        [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [0, 255, 255], [255, 0, 255]], np.uint8
    )
    cam = _camera(16, 12, eye=(0.3, -0.4, 3.0))
    bg = np.array([0.5, 0.5, 0.5], np.float32)
    rgb, depth = render_mesh(raycasting_scene(verts, faces), faces, colors, cam, bg)
    o, d = cam.rays()
    n_hit = 0
    for i, (oo, dd) in enumerate(zip(o, d, strict=True)):
        hits = [_mt_reference(oo, dd, verts[f].astype(np.float64)) for f in faces]
        k = int(np.argmin([h[0] for h in hits]))
        t, u, v = hits[k]
        if np.isfinite(t):
            n_hit += 1
            assert depth.reshape(-1)[i] == pytest.approx(t, abs=1e-4)
            want = (colors[faces[k]].astype(np.float64) / 255 * np.array([1 - u - v, u, v])[:, None]).sum(0)
            np.testing.assert_allclose(rgb.reshape(-1, 3)[i], want, atol=1e-4)
        else:
            assert np.isnan(depth.reshape(-1)[i])
            np.testing.assert_array_equal(rgb.reshape(-1, 3)[i], bg)
    assert 0 < n_hit < len(o)
    empty = render_mesh(None, np.zeros((0, 3), np.int32), colors, cam, bg)
    assert np.isnan(empty[1]).all() and (empty[0] == bg).all()


# ------------------------------------------------------------------------------ layering
def test_no_plugin_imports_another_plugin() -> None:
    """Plugins import the contract and the shared kernels (`plugins._*`), never each other."""
    offenders = []
    for path in sorted(PLUGINS.rglob("*.py")):
        own = path.relative_to(PLUGINS).parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                parts = name.split(".")
                inner = parts[:2] == ["repbench", "plugins"] and len(parts) > 2
                if inner and not parts[2].startswith("_") and parts[2] != own:
                    offenders.append(f"{path.name}: {name}")
    assert offenders == []


def test_the_analytic_sphere_carves_the_same_through_the_kernel_as_per_point() -> None:
    cap = analytic_captures("sphere", size=0.5, views=6, width=16, height=16).train_set()
    pts = np.random.default_rng(4).uniform(cap.bounds[0], cap.bounds[1], (400, 3))
    inside = np.linalg.norm(pts, axis=1) < 0.45
    keep = carve_points(cap.mask, cap.cameras, pts, False)
    assert keep[inside].all()  # the visual hull contains the object
