"""Distance queries of the explicit maps.

The shared EDT field (`plugins/_distance.py`) against its own definition (KD-trees, no EDT)
and against exact distances of voxelised analytic shapes; then each plugin against the exact
distance of the analytic sphere or box it was built from.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.conformance import tiny_captures
from repbench.core.errors import InputError
from repbench.core.incremental import stream_header
from repbench.core.representation import Distance, capabilities, distance_is_signed
from repbench.plugins import _distance
from repbench.plugins._distance import (
    GridDistance,
    SampledDistance,
    cached_field,
    distance_reference,
    mesh_distance_reference,
    node_budget,
    sampled_box,
)
from repbench.plugins.octree import Octree
from repbench.plugins.point_cloud import PointCloud
from repbench.plugins.poisson_mesh import PoissonMesh
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap
from repbench.plugins.tsdf import Tsdf
from repbench.plugins.voxel_carving import VoxelCarving

RADIUS = 0.5  # the conftest sphere
HALF = 0.4  # the conftest box
VOXEL = 0.05
ORIGIN = np.array([-1.0, -1.0, -1.0])
N = 40  # cells per side: the grid spans [-1, 1]^3


def _centres(n: int = N, voxel: float = VOXEL, origin: np.ndarray = ORIGIN) -> np.ndarray:
    """(n, n, n, 3) world centres of the test grid's cells."""
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    return origin + (idx + 0.5) * voxel


def _solid_sphere() -> np.ndarray:
    return np.linalg.norm(_centres(), axis=-1) <= 0.6


def _sphere_shell() -> np.ndarray:
    return np.abs(np.linalg.norm(_centres(), axis=-1) - 0.6) <= 0.8 * VOXEL


def _box_sdf(p: np.ndarray, half: float) -> np.ndarray:
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def _points(n: int = 4000, lo: float = -1.4, hi: float = 1.4, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, (n, 3))


def _seen_dirs(n: int = 400, seed: int = 3) -> np.ndarray:
    """Unit directions of the upper cap (z > 0.2), which most cameras of the fixtures see."""
    u = np.random.default_rng(seed).normal(size=(4 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u[u[:, 2] > 0.2][:n]


# ----------------------------------------------------------------------------- the EDT field
@pytest.mark.parametrize(("signed", "grid"), [(True, _solid_sphere), (False, _sphere_shell)])
def test_field_equals_its_definition_at_cell_centres(signed: bool, grid: object) -> None:
    occ = grid()  # type: ignore[operator]
    field = GridDistance(occ, ORIGIN, VOXEL, signed)
    assert field.field is not None  # the EDT path, not the fallback
    c = _centres().reshape(-1, 3)
    ref = distance_reference(occ, ORIGIN, VOXEL, signed, c)
    np.testing.assert_allclose(field(c), ref, atol=1e-6)


@pytest.mark.parametrize(("signed", "grid"), [(True, _solid_sphere), (False, _sphere_shell)])
def test_field_within_a_voxel_of_its_definition_between_centres(signed: bool, grid: object) -> None:
    occ = grid()  # type: ignore[operator]
    pts = _points()
    err = GridDistance(occ, ORIGIN, VOXEL, signed)(pts) - distance_reference(occ, ORIGIN, VOXEL, signed, pts)
    assert np.abs(err).max() < VOXEL
    assert np.abs(err).mean() < 0.1 * VOXEL


def test_field_beyond_the_grid_is_the_definition_exactly() -> None:
    occ = _solid_sphere()
    far = _points(500, 1.2, 6.0)  # every point outside the padded grid
    got = GridDistance(occ, ORIGIN, VOXEL, True)(far)
    np.testing.assert_allclose(got, distance_reference(occ, ORIGIN, VOXEL, True, far), rtol=1e-6)
    # and close to the sphere's own distance (radius 0.6, voxelised)
    assert np.abs(got - (np.linalg.norm(far, axis=1) - 0.6)).max() < VOXEL


@pytest.mark.parametrize(("signed", "grid"), [(True, _solid_sphere), (False, _sphere_shell)])
def test_large_grid_answers_from_the_trees(
    monkeypatch: pytest.MonkeyPatch, signed: bool, grid: object
) -> None:
    monkeypatch.setattr(_distance, "MAX_EDT_CELLS", 8)
    occ = grid()  # type: ignore[operator]
    field = GridDistance(occ, ORIGIN, VOXEL, signed)
    assert field.field is None
    pts = _points()
    ref = distance_reference(occ, ORIGIN, VOXEL, signed, pts)
    np.testing.assert_allclose(field(pts), ref, rtol=1e-6, atol=1e-7)
    exact = np.linalg.norm(pts, axis=1) - 0.6
    assert np.abs(field(pts) - (exact if signed else np.abs(exact))).max() < VOXEL


def test_signed_field_of_a_voxelised_sphere_is_within_a_voxel_of_the_exact_distance() -> None:
    pts = _points()
    got = GridDistance(_solid_sphere(), ORIGIN, VOXEL, True)(pts)
    exact = np.linalg.norm(pts, axis=1) - 0.6
    assert np.abs(got - exact).max() < VOXEL
    assert np.sign(got[np.abs(exact) > VOXEL]).tolist() == np.sign(exact[np.abs(exact) > VOXEL]).tolist()


def test_signed_field_of_a_box_is_exact_off_its_edges() -> None:
    # a cube of 16 cells a side: its faces lie on cell boundaries, at +-0.4
    occ = (np.abs(_centres()) < 0.4).all(-1)
    pts = _points(4000, -0.8, 0.8)
    got = GridDistance(occ, ORIGIN, VOXEL, True)(pts)
    exact = _box_sdf(pts, 0.4)
    # where one face is nearest by more than two voxels (off the box's edges outside, off its
    # medial planes inside), the exact distance is linear along the grid: the EDT between
    # centres is exact there and the interpolation, across the boundary too, adds nothing
    gap = np.sort(np.abs(np.abs(pts) - 0.4), axis=1)
    outside_slab = (exact > 0) & (np.sort(np.abs(pts), axis=1)[:, 1] < 0.4 - VOXEL)
    one_face = (exact <= 0) & (gap[:, 1] - gap[:, 0] > 2 * VOXEL)
    face = (outside_slab | one_face) & (np.abs(exact) < 0.3)
    assert face.sum() > 500
    np.testing.assert_allclose(got[face], exact[face], atol=1e-5)


def test_unsigned_field_of_a_shell_is_within_a_voxel_of_the_exact_distance() -> None:
    pts = _points()
    got = GridDistance(_sphere_shell(), ORIGIN, VOXEL, False)(pts)
    exact = np.abs(np.linalg.norm(pts, axis=1) - 0.6)
    assert (got >= 0).all()
    assert np.abs(got - exact).max() < VOXEL


def test_an_empty_grid_has_no_distance() -> None:
    with pytest.raises(InputError, match="no occupied cell"):
        GridDistance(np.zeros((4, 4, 4), bool), ORIGIN, VOXEL, True, what="my_map")


def test_cached_field_is_kept_until_the_grid_is_replaced() -> None:
    class Owner:
        pass

    owner, made = Owner(), []

    def make(occ: np.ndarray) -> GridDistance:
        made.append(occ)
        return GridDistance(occ, ORIGIN, VOXEL, True)

    a, b = _solid_sphere(), _solid_sphere()
    first = cached_field(owner, (a, ORIGIN, VOXEL), lambda: make(a))
    assert cached_field(owner, (a, ORIGIN, VOXEL), lambda: make(a)) is first
    assert cached_field(owner, (b, ORIGIN, VOXEL), lambda: make(b)) is not first  # a new array
    assert cached_field(owner, (b, ORIGIN, 2 * VOXEL), lambda: make(b)) is not first
    assert len(made) == 3


def test_mesh_reference_is_the_exact_distance_to_a_box() -> None:
    import trimesh

    box = trimesh.creation.box(extents=[0.8, 0.8, 0.8])
    pts = _points(300, -1.0, 1.0)
    got = mesh_distance_reference(box.vertices, box.faces, pts)
    np.testing.assert_allclose(got, np.abs(_box_sdf(pts, 0.4)), atol=1e-12)


# ----------------------------------------------------------------------------- the plugins
@pytest.fixture(scope="module")
def sphere() -> CaptureSet:
    return analytic_captures("sphere", size=RADIUS, views=12, width=32, height=32)


@pytest.fixture(scope="module")
def box() -> CaptureSet:
    return analytic_captures("box", size=HALF, views=16, width=32, height=32)


def _built(cls: type, captures: CaptureSet) -> object:
    rep = cls(cls.profile_params("smoke"))
    rep.build(captures)
    return rep


def test_signedness_is_stated_per_plugin() -> None:
    assert distance_is_signed(VoxelCarving)
    for cls in (PointCloud, PoissonMesh, Octree):
        assert not distance_is_signed(cls), cls.name
    for cls in (VoxelCarving, PointCloud, PoissonMesh, Octree):
        assert "distance" in capabilities(cls), cls.name
    assert "distance" not in capabilities(TinyNeRFMap)  # no sound method (see its docstring)


def test_voxel_carving_distance_on_a_voxelised_sphere() -> None:
    rep = VoxelCarving()
    rep.occ, rep.origin, rep.voxel = _solid_sphere(), ORIGIN.copy(), VOXEL
    pts = np.concatenate([_points(), _points(300, 2.0, 5.0)])  # in and far beyond the grid
    exact = np.linalg.norm(pts, axis=1) - 0.6
    assert isinstance(rep, Distance)
    assert np.abs(rep.distance(pts) - exact).max() < VOXEL
    # a new grid (what build and load assign) is a new field, not the cached one
    rep.occ = np.linalg.norm(_centres(), axis=-1) <= 0.3
    assert np.abs(rep.distance(pts) - (np.linalg.norm(pts, axis=1) - 0.3)).max() < VOXEL


def test_voxel_carving_distance_on_the_box_it_carved(box: CaptureSet) -> None:
    rep = _built(VoxelCarving, box)
    assert isinstance(rep, VoxelCarving)
    rng = np.random.default_rng(1)
    p = rng.uniform(-HALF, HALF, (2000, 3))
    face = rng.integers(0, 3, len(p))
    p[np.arange(len(p)), face] = HALF * np.sign(rng.uniform(-1, 1, len(p)))
    n = np.zeros_like(p)
    n[np.arange(len(p)), face] = np.sign(p[np.arange(len(p)), face])
    for off in (-0.1, -0.03, 0.0, 0.03, 0.1, 0.3):
        q = p + off * n
        err = rep.distance(q) - _box_sdf(q, HALF)
        assert np.abs(err).mean() < rep.voxel, (off, np.abs(err).mean())
    assert rep.distance(np.zeros((1, 3)))[0] < -HALF + rep.voxel  # inside: negative, about -0.4


def test_octree_distance_on_the_sphere_it_fused(sphere: CaptureSet) -> None:
    rep = _built(Octree, sphere)
    assert isinstance(rep, Octree)
    leaf = rep.tree.getResolution()
    dirs = _seen_dirs()
    for r in (0.3, 0.45, 0.5, 0.55, 0.7, 1.0, 2.0):
        err = rep.distance(dirs * r) - abs(r - RADIUS)
        assert np.abs(err).mean() < 0.5 * leaf, (r, np.abs(err).mean())
        assert np.abs(err).max() < leaf, (r, np.abs(err).max())
    # the centre of every occupied cell is on the map's surface
    occ, origin = rep._occupied()
    cells = origin + (np.argwhere(occ) + 0.5) * leaf
    np.testing.assert_allclose(rep.distance(cells), 0.0, atol=1e-6)


def test_point_cloud_distance_is_the_nearest_point(sphere: CaptureSet) -> None:
    rep = _built(PointCloud, sphere)
    assert isinstance(rep, PointCloud)
    pts = _points(300)
    brute = np.array([np.linalg.norm(rep.points.astype(np.float64) - q, axis=1).min() for q in pts])
    np.testing.assert_allclose(rep.distance_reference(pts), brute, rtol=0, atol=1e-12)
    # the exact path (Open3D nanoflann) searches in float32: exact up to its rounding
    np.testing.assert_allclose(rep.distance_exact(pts), brute, rtol=0, atol=1e-6)
    # the fast path keeps SampledDistance's bound (exact within one cell, as the docstring says)
    _assert_sampled_bound(rep.distance(pts), brute, rep._sampled().cell)
    # a new cloud (what build and load assign) gets a new index and field, not the cached ones
    rep.points = rep.points[: len(rep.points) // 2].copy()
    half = np.array([np.linalg.norm(rep.points.astype(np.float64) - q, axis=1).min() for q in pts])
    np.testing.assert_allclose(rep.distance_exact(pts), half, rtol=0, atol=1e-6)
    _assert_sampled_bound(rep.distance(pts), half, rep._sampled().cell)


def _assert_sampled_bound(fast: np.ndarray, exact: np.ndarray, cell: float, band: float = 1.0) -> None:
    """`SampledDistance`'s stated bound: exact within `band` cells, else -0.87 to +3/(8 band) cells."""
    err = np.asarray(fast, np.float64) - exact
    near = exact < band * cell
    np.testing.assert_allclose(err[near], 0.0, atol=1e-6)
    assert err.min() >= -np.sqrt(0.75) * cell - 1e-6
    assert err.max() <= 3 * cell / (8 * band) + 1e-6


def test_point_cloud_distance_on_the_sphere(sphere: CaptureSet) -> None:
    rep = _built(PointCloud, sphere)
    assert isinstance(rep, PointCloud)
    cam = sphere.cameras[0]
    # a 32x32 view's pixel is about 5 cm wide at the sphere: no view samples it more densely
    pixel = float(np.linalg.norm(cam.origin)) / cam.fx
    dirs = _seen_dirs()
    assert np.abs(rep.distance(dirs * RADIUS)).mean() < 0.5 * pixel
    for r in (0.3, 0.45, 0.55, 0.7, 1.0, 2.0):
        err = rep.distance(dirs * r) - abs(r - RADIUS)
        assert np.abs(err).mean() < rep.spacing, (r, np.abs(err).mean())


def test_poisson_distance_matches_its_reference_and_the_sphere(sphere: CaptureSet) -> None:
    rep = _built(PoissonMesh, sphere)
    assert isinstance(rep, PoissonMesh)
    pts = _points(200)
    ref = rep.distance_reference(pts)
    np.testing.assert_allclose(rep.distance_exact(pts), ref, atol=2e-6)
    _assert_sampled_bound(rep.distance(pts), ref, rep._sampled().cell)
    # the finest Poisson cell: the cloud's extent (about the sphere's diameter) / 2^depth
    cell = 2 * RADIUS / 2**rep.params.depth  # type: ignore[attr-defined]
    dirs = _seen_dirs()
    err = rep.distance(dirs * RADIUS)  # on the sphere: within the exact band
    assert np.abs(err).max() < cell, np.abs(err).max()
    # elsewhere the mesh's own error plus the lattice's bound: an overestimate of at most
    # 0.375 field cell, an underestimate of at most 0.87 cell, reached at the sphere's centre
    # (the one ridge of its distance: every direction is nearest there)
    field = rep._sampled().cell
    for r in (0.0, 0.3, 0.45, 0.55, 0.7, 1.0, 2.0):
        err = rep.distance(dirs * r) - abs(r - RADIUS)
        assert err.max() < cell + 0.375 * field, (r, err.max())
        assert err.min() > -cell - np.sqrt(0.75) * field, (r, err.min())


@pytest.mark.parametrize("cls", [PointCloud, PoissonMesh])
def test_fast_distance_answers_far_points_from_the_field(sphere: CaptureSet, cls: type) -> None:
    """Points in the field's box more than a band from the surface never reach the exact search."""
    rep = _built(cls, sphere)
    field = rep._sampled()  # type: ignore[attr-defined]
    asked: list[int] = []
    exact = field.exact

    def counting(pts: np.ndarray) -> np.ndarray:
        asked.append(len(pts))
        return exact(pts)  # type: ignore[no-any-return]

    field.exact = counting
    # near the corners of the box (the map's bounds grown by a tenth): 0.5 m from the sphere
    u = np.random.default_rng(5).choice([0.02, 0.98], (50, 3))
    far = field.lo + u * (field.dims - 1) * field.cell
    assert field.interpolate(far)[0].all()
    rep.distance(far)  # type: ignore[attr-defined]
    rep.distance(np.array([[9.0, 9.0, 9.0]]))  # beyond the box: exact
    assert asked == [1]


@pytest.mark.parametrize("cls", [PointCloud, PoissonMesh, Octree, Tsdf, VoxelCarving])
def test_an_empty_map_is_infinitely_far(cls: type) -> None:
    # a map with no surface yet (an online map before its first frame with depth) knows of no
    # obstacle: +inf, not an error, so a planner can ask at any moment
    rep = cls()
    rep.begin(stream_header(tiny_captures()))
    d = rep.distance(np.zeros((2, 3)))
    assert d.dtype == np.float32 and np.isposinf(d).all()


# ------------------------------------------------------------------ the sampled exact field
def _cloud_distance(cloud: np.ndarray) -> object:
    tree = cKDTree(cloud)
    return lambda p: tree.query(p)[0]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    k=st.integers(1, 40),
    cells=st.integers(2, 12),
    band=st.sampled_from([0.5, 1.0, 2.0]),
)
def test_sampled_distance_keeps_its_bound(seed: int, k: int, cells: int, band: float) -> None:
    """d - s <= d_hat <= sqrt(d^2 + s^2) everywhere in the box, for any point set; and the
    answer is exact within the band and beyond the box."""
    rng = np.random.default_rng(seed)
    cloud = rng.uniform(-1, 1, (k, 3)) * rng.uniform(0.05, 1, 3)  # flat and thin sets too
    exact = _cloud_distance(cloud)
    lo, hi = sampled_box(cloud)
    field = SampledDistance(exact, lo, hi, cells=cells, band_cells=band)  # type: ignore[arg-type]
    pts = rng.uniform(lo - 0.2, hi + 0.2, (3000, 3))
    d = exact(pts)  # type: ignore[operator]
    box, d_hat = field.interpolate(pts)
    s = field.slack(pts[box])
    tol = 1e-5 * (1 + d[box])  # float32 squares
    assert (d_hat >= d[box] - s - tol).all()
    assert (d_hat <= np.sqrt(d[box] ** 2 + s**2) + tol).all()
    assert s.max(initial=0.0) <= np.sqrt(0.75) * field.cell + 1e-12
    got = field(pts)
    b = band * field.cell
    sure = (d < b) | ~box
    np.testing.assert_allclose(got[sure], d[sure], rtol=1e-6, atol=1e-6)
    err = got - d
    assert err.min() >= -np.sqrt(0.75) * field.cell - 1e-5
    assert err.max() <= 3 * field.cell / (8 * band) + 1e-5


def test_sampled_distance_bound_is_attained() -> None:
    """Both sides of the bound are reached, so neither is loose: on the ridge between two
    points (d - s) and at a point in the middle of a cell (sqrt(d^2 + s^2) = s)."""
    unit = (np.array([-0.5, 0.0, 0.0]), np.array([0.5, 1.0, 1.0]))  # one cell, h = 1
    ridge = SampledDistance(_cloud_distance(np.array([[-2.0, 0, 0], [2.0, 0, 0]])), *unit, cells=1)  # type: ignore[arg-type]
    p = np.zeros((1, 3))  # on the ridge x = 0, halfway between the nodes x = -0.5 and 0.5
    _, d_hat = ridge.interpolate(p)
    assert ridge.slack(p)[0] == pytest.approx(0.5)
    assert d_hat[0] == pytest.approx(2.0 - 0.5, rel=1e-6)
    centre = np.array([[0.0, 0.5, 0.5]])
    point = SampledDistance(_cloud_distance(centre), *unit, cells=1)  # type: ignore[arg-type]
    _, d_hat = point.interpolate(centre)
    assert d_hat[0] == pytest.approx(np.sqrt(0.75), rel=1e-6)  # d = 0, s = half the diagonal


def test_sampled_distance_is_exact_at_its_nodes_and_holds_its_lattice() -> None:
    cloud = np.random.default_rng(4).uniform(-1, 1, (30, 3))
    exact = _cloud_distance(cloud)
    field = SampledDistance(exact, np.array([-1.5, -1.0, -0.5]), np.array([1.5, 1.0, 0.5]), cells=6)  # type: ignore[arg-type]
    assert field.cell == pytest.approx(0.5)
    assert tuple(field.dims) == (7, 5, 3)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in field.dims], indexing="ij"), -1).reshape(-1, 3)
    nodes = field.lo + idx * field.cell
    _, d_hat = field.interpolate(nodes)
    np.testing.assert_allclose(d_hat, exact(nodes), rtol=1e-6)  # type: ignore[operator]


def test_sampled_distance_keeps_to_its_node_budget() -> None:
    """A small map gets a coarser lattice (never more nodes than it is allowed), same bound."""
    cloud = np.random.default_rng(6).uniform(-1, 1, (8, 3))
    exact = _cloud_distance(cloud)
    lo, hi = sampled_box(cloud)
    field = SampledDistance(exact, lo, hi, max_nodes=node_budget(len(cloud)))  # type: ignore[arg-type]
    assert field.squared.size <= 512
    assert field.cell > (hi - lo).max() / 96
    pts = np.random.default_rng(7).uniform(lo, hi, (2000, 3))
    d = exact(pts)  # type: ignore[operator]
    err = field(pts) - d
    assert err.min() >= -np.sqrt(0.75) * field.cell - 1e-5
    assert err.max() <= 3 * field.cell / 8 + 1e-5
    one = SampledDistance(exact, *sampled_box(cloud[:1]), max_nodes=node_budget(1))  # type: ignore[arg-type]
    assert one.squared.size <= 512  # a one-point map: a box of 2 um, a few nodes
