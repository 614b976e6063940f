"""The fast winding-number inside test gives the direct sum's labels, point for point."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from repbench.datasets import winding
from repbench.datasets.ground_truth import mesh_inside
from repbench.datasets.winding import boundary_edges, ray_crossings, winding_inside, winding_number


def _lattice(lo: Any, hi: Any, shape: tuple[int, int, int]) -> NDArray[np.float64]:
    """(X*Y*Z, 3) points of a non-cubic lattice spanning [lo, hi], ends included."""
    axes = [np.linspace(a, b, n) for a, b, n in zip(lo, hi, shape, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _sphere(subdivisions: int = 2) -> NDArray[np.float64]:
    import trimesh

    return np.asarray(trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0).triangles)


def _box(extents: tuple[float, float, float]) -> NDArray[np.float64]:
    import trimesh

    return np.asarray(trimesh.creation.box(extents=extents).triangles)


def _same_as_direct_sum(points: NDArray[np.float64], tris: NDArray[np.float64]) -> None:
    expect = winding_number(points, tris) > 0.5
    got = winding_inside(points, tris)
    assert got.dtype == bool and got.shape == expect.shape
    assert np.array_equal(got, expect), f"{int((got != expect).sum())} of {len(points)} labels differ"


def test_closed_sphere_labels_equal_the_direct_sum() -> None:
    _same_as_direct_sum(_lattice((-1.3, -1.2, -1.1), (1.2, 1.3, 1.25), (17, 15, 13)), _sphere())


def test_sphere_with_holes_labels_equal_the_direct_sum() -> None:
    tris = _sphere(3)
    rng = np.random.default_rng(1)
    soup = tris[np.setdiff1d(np.arange(len(tris)), rng.choice(len(tris), 60, replace=False))]
    assert len(boundary_edges(soup)) > 100  # really open: the cone path is taken
    _same_as_direct_sum(_lattice((-1.2, -1.1, -1.3), (1.1, 1.2, 1.2), (15, 13, 12)), soup)


def test_flipped_faces_labels_equal_the_direct_sum() -> None:
    """Inconsistent orientation: every flipped face leaves its edges on the boundary."""
    tris = _sphere(2).copy()
    flip = np.random.default_rng(2).choice(len(tris), 25, replace=False)
    tris[flip] = tris[flip][:, ::-1]
    _same_as_direct_sum(_lattice((-1.2, -1.2, -1.2), (1.2, 1.2, 1.2), (17, 15, 14)), tris)


def test_thin_open_slab_labels_equal_the_direct_sum() -> None:
    """A 2 mm plate, thinner than the lattice's 5 cm step, one face missing, vertices unmerged."""
    tris = _box((0.8, 0.6, 0.002))
    soup = np.concatenate([tris[:4], tris[5:]])  # one of the 12 triangles left out
    pts = _lattice((-0.5, -0.4, -0.03), (0.5, 0.4, 0.03), (21, 17, 13))
    pts += np.array([0.0, 0.0, 1e-4])  # the middle plane just inside the plate
    _same_as_direct_sum(pts, soup)


def test_points_on_faces_edges_and_corners_equal_the_direct_sum() -> None:
    """The lattice holds the cube's face planes, edges and corners: the crossings there are
    uncertain and those points take the direct sum."""
    _same_as_direct_sum(_lattice((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), (9, 5, 17)), _box((1.0, 1.0, 1.0)))


def test_pybullet_soccer_ball_labels_equal_the_direct_sum() -> None:
    """The non-watertight 9,048-face mesh whose occupancy grid took minutes."""
    import pybullet_data
    import trimesh

    mesh = trimesh.load(f"{pybullet_data.getDataPath()}/soccerball.obj", force="mesh")
    tris = np.asarray(mesh.triangles)
    assert not mesh.is_watertight and len(tris) == 9048
    lo, hi = mesh.bounds
    _same_as_direct_sum(_lattice(lo, hi, (10, 8, 9)), tris)


def test_a_closed_soup_needs_the_direct_sum_only_on_its_surface(monkeypatch: pytest.MonkeyPatch) -> None:
    summed: list[int] = []
    direct = winding.winding_number

    def counting(points: NDArray[np.float64], tris: NDArray[np.float64]) -> NDArray[np.float64]:
        summed.append(len(points))
        return direct(points, tris)

    monkeypatch.setattr(winding, "winding_number", counting)
    pts = _lattice((-1.3, -1.2, -1.1), (1.2, 1.3, 1.25), (17, 15, 13))
    inside = winding_inside(pts, _sphere())
    assert sum(summed) == 0
    assert 0.2 < inside.mean() < 0.5  # the unit ball in a 2.5-wide box


def test_boundary_edges_cancel_opposite_copies_by_coordinates() -> None:
    assert boundary_edges(_box((1.0, 2.0, 3.0))).shape == (0, 2, 3)  # closed, vertices unmerged
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    assert boundary_edges(tri).shape == (3, 2, 3)
    quad = np.concatenate([tri, np.array([[[1.0, 0, 0], [1, 1, 0], [0, 1, 0]]])])
    edges = boundary_edges(quad)
    assert len(edges) == 4  # the shared diagonal cancels
    twice = boundary_edges(np.concatenate([tri, tri]))
    assert len(twice) == 6  # a doubled triangle leaves each edge twice


def test_ray_crossings_count_entering_and_leaving() -> None:
    tris = _box((1.0, 1.0, 1.0))
    pts = np.array([[-2.0, 0.1, 0.2], [0.1, 0.2, -0.1], [2.0, 0.3, 0.1], [0.0, 2.0, 0.0]])
    jump, certain = ray_crossings(pts, tris)
    assert certain.all()
    assert jump.tolist() == [0, 1, 0, 0]


def test_mesh_part_inside_test_uses_the_same_labels() -> None:
    import trimesh

    tris = _sphere(2)
    soup = tris[np.arange(len(tris)) % 37 != 0]  # holes
    mesh = trimesh.Trimesh(soup.reshape(-1, 3), np.arange(3 * len(soup)).reshape(-1, 3))
    assert not mesh.is_watertight
    pts = _lattice((-1.2, -1.1, -1.2), (1.1, 1.2, 1.3), (15, 13, 11))
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    expect = (winding_number(pts, np.asarray(mesh.triangles)) > 0.5) & ((pts >= lo) & (pts <= hi)).all(1)
    assert np.array_equal(mesh_inside(mesh)(pts), expect)


def test_points_taken_in_small_chunks_give_the_same_crossings(monkeypatch: pytest.MonkeyPatch) -> None:
    tris = _sphere(2)
    pts = _lattice((-1.2, -1.1, -1.2), (1.1, 1.2, 1.3), (11, 9, 10))
    whole = ray_crossings(pts, tris)
    monkeypatch.setattr(winding, "_PAIRS_PER_CHUNK", 50)
    chunked = ray_crossings(pts, tris)
    assert np.array_equal(whole[0], chunked[0]) and np.array_equal(whole[1], chunked[1])
    assert (whole[0] == 1).sum() > 100


def test_cone_winding_is_the_direct_sum_over_the_cone() -> None:
    tris = _sphere(3)
    rng = np.random.default_rng(3)
    edges = boundary_edges(tris[rng.random(len(tris)) > 0.2])
    apex = np.array([0.1, -0.2, 0.05])
    cone = np.concatenate([np.broadcast_to(apex, (len(edges), 1, 3)), edges], axis=1)
    pts = rng.uniform(-1.3, 1.3, (400, 3))
    np.testing.assert_allclose(
        winding.cone_winding(pts, apex, edges), winding_number(pts, cone), rtol=0, atol=1e-11
    )
