"""octree: OctoMap fusion on analytic captures, fast query vs tree.search, .bt round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from repbench.core.analytic import analytic_captures, true_volume
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.plugins.octree import UNKNOWN, Octree, endpoint_cells, octomap_keys

RES = 0.05


@pytest.fixture(scope="module")
def sphere16() -> CaptureSet:
    return analytic_captures("sphere", size=0.5, views=16, width=32, height=32)


@pytest.fixture(scope="module")
def built(sphere16: CaptureSet) -> Octree:
    rep = Octree(Octree.Params(resolution=RES))
    rep.build(sphere16)
    return rep


def _points(cap: CaptureSet, n: int = 4000) -> np.ndarray:
    return np.random.default_rng(2).uniform(cap.bounds[0] - 0.1, cap.bounds[1] + 0.1, (n, 3))


def test_fast_query_equals_tree_search(built: Octree, sphere16: CaptureSet) -> None:
    pts = _points(sphere16)
    q = built.query(pts)
    np.testing.assert_array_equal(q, built.query_reference(pts))
    assert set(np.unique(q)) == {0.0, UNKNOWN, 1.0}


def test_clipped_rays_match_insert_point_cloud(built: Octree, sphere16: CaptureSet) -> None:
    full = Octree(Octree.Params(resolution=RES, free_space="full"))
    full.build(sphere16)
    lo, hi = sphere16.bounds
    pts = np.random.default_rng(3).uniform(lo, hi, (4000, 3))  # inside the bounds: the map's domain
    agree = (built.query(pts) == full.query(pts)).mean()
    assert agree >= 0.99, agree


@pytest.mark.parametrize("free_space", ["clipped", "full"])
@pytest.mark.parametrize("view", [0, 5, 11])
def test_a_single_view_s_endpoint_cells_are_all_occupied(
    sphere16: CaptureSet, view: int, free_space: str
) -> None:
    """OctoMap's per-scan rule: a cell holding an endpoint is not also updated as free.

    With prob_hit 0.55 one hit (+0.20 log-odds) does not outweigh one miss (-0.41), so an
    endpoint cell also marked free would end free: the seen surface must stay occupied.
    """
    one = sphere16.subset([view])
    rep = Octree(Octree.Params(resolution=RES, prob_hit=0.55, free_space=free_space))
    rep.build(one)
    cam = one.cameras[0]
    pts, _ = cam.unproject(one.depth[0])
    lo, hi = one.bounds
    pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
    assert len(pts) > 100
    q = rep.query(pts)
    assert (q == 1.0).all(), f"{int((q != 1.0).sum())} of {len(q)} endpoints not in an occupied cell"
    # and the cells a few leaves before them, towards the camera, are free
    back = cam.origin - pts
    before = pts + 3 * RES * back / np.linalg.norm(back, axis=1, keepdims=True)
    before = before[((before >= lo) & (before <= hi)).all(1)]  # the clipped fusion's domain
    assert len(before) > 100 and (rep.query(before) == 0.0).mean() >= 0.9


def test_centre_unknown_surface_occupied_outside_free(built: Octree, sphere16: CaptureSet) -> None:
    # the inside of a solid is never reached by a depth ray: unknown, not free
    assert built.query(np.zeros((1, 3)))[0] == UNKNOWN
    dirs = np.stack([c.origin for c in sphere16.cameras])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert (built.query(dirs * 0.6) == 0.0).mean() >= 0.9  # in front of the surface, towards a camera
    assert (built.query(dirs * 0.5) == 1.0).mean() >= 0.5  # on the surface facing a camera


def test_volume(built: Octree, sphere16: CaptureSet) -> None:
    gt = sphere16.ground_truth
    assert gt is not None
    q = built.query(gt.occupancy_centres())
    inside = gt.occupancy.reshape(-1)
    assert (q[inside] > 0).mean() >= 0.99  # the object is never carved as free
    not_free = (q > 0).sum() * gt.occupancy_voxel**3
    true = true_volume("sphere", 0.5)
    # unknown + occupied: the sphere plus what no ray reached (under it, in the bounds' corners)
    assert true <= not_free <= 1.8 * true


def test_save_load_identical(built: Octree, sphere16: CaptureSet, tmp_path: Path) -> None:
    path = built.save(tmp_path / "map.ot")
    assert built.size() == path.stat().st_size
    assert path.read_bytes().startswith(b"# Octomap OcTree file\n")
    loaded = Octree.load(path)
    pts = _points(sphere16)
    np.testing.assert_array_equal(loaded.query(pts), built.query(pts))
    cam = sphere16.cameras[int(sphere16.test[0])]
    np.testing.assert_array_equal(loaded.render(cam)[0], built.render(cam)[0])
    assert loaded.tree.getResolution() == pytest.approx(RES)


def test_render_depth(built: Octree, sphere16: CaptureSet) -> None:
    i = int(sphere16.test[0])
    _, depth = built.render(sphere16.cameras[i])
    true = sphere16.depth[i]
    both = np.isfinite(depth) & np.isfinite(true)
    assert both.sum() >= 0.8 * np.isfinite(true).sum()
    assert np.percentile(np.abs(depth[both] - true[both]), 90) < 3 * RES


def test_surface_points_near_sphere(built: Octree) -> None:
    pts = built.surface_points(200)
    np.testing.assert_array_equal(pts, built.surface_points(200))
    assert np.abs(np.linalg.norm(pts, axis=1) - 0.5).max() < 2 * RES


def test_bad_input(sphere16: CaptureSet, tmp_path: Path) -> None:
    with pytest.raises(ParamError, match="resolution"):
        Octree.Params(resolution=-0.01)
    with pytest.raises(ParamError, match="resolution_fraction"):
        Octree.Params(resolution_fraction=0.0)
    empty = sphere16.subset(list(range(sphere16.num_views)))
    empty.depth[:] = np.nan
    with pytest.raises(InputError, match="depth"):
        Octree(Octree.Params(resolution=RES)).build(empty)
    rep = Octree(Octree.Params(resolution=0.2))
    rep.build(sphere16)
    with pytest.raises(InputError, match="NaN"):
        rep.query(np.array([[0.0, np.nan, 0.0]]))
    bad = tmp_path / "bad.bt"
    bad.write_bytes(b"# Octomap OcTree binary file\nres nope\ndata\n")
    with pytest.raises(InputError, match=r"bad\.bt"):
        Octree.load(bad)


def test_render_is_in_colour(built: Octree, sphere16: CaptureSet, tmp_path: Path) -> None:
    i = int(sphere16.test[0])
    loaded = Octree.load(built.save(tmp_path / "map.ot"))
    rgb, _ = loaded.render(sphere16.cameras[i])
    both = (~np.all(rgb == 1.0, axis=2)) & sphere16.mask[i]
    assert both.sum() > 0.5 * sphere16.mask[i].sum()
    true = sphere16.rgb[i][both].astype(np.float32) / 255
    # the leaves carry the captured colours: far closer than grey shading would be
    assert np.abs(rgb[both] - true).mean() < 0.1
    assert np.abs(rgb[both] - true).mean() < 0.5 * np.abs(rgb[both].mean() - true).mean() + 0.1
    assert len(np.unique(rgb[both].round(3), axis=0)) > 10


def test_plain_bt_still_loads_grey(built: Octree, sphere16: CaptureSet, tmp_path: Path) -> None:
    import octomap

    tree = octomap.OcTree(RES)
    cam = sphere16.cameras[0]
    pts, _ = cam.unproject(sphere16.depth[0])
    tree.insertPointCloud(pts, cam.origin, -1.0, True, False)
    path = tmp_path / "plain.bt"
    path.write_bytes(bytes(tree.writeBinary()))
    loaded = Octree.load(path)
    rgb, _ = loaded.render(cam)
    hit = ~np.all(rgb == 1.0, axis=2)
    assert hit.any() and np.allclose(rgb[hit], rgb[hit][:, :1])  # grey: r = g = b


@pytest.mark.parametrize("scale", [0.3, 1e3, 1e15])
def test_endpoint_cells_are_the_sorted_distinct_cells(scale: float) -> None:
    """The packed-key unique gives np.unique(axis=0)'s cells in its order, also for keys too
    far apart to pack (the row-sort fallback)."""
    pts = np.random.default_rng(1).normal(size=(3000, 3)) * scale
    pts[1000:2000] = pts[:1000] + 1e-4  # many points share a cell
    want = (np.unique(octomap_keys(pts, 0.05), axis=0) + 0.5) * 0.05
    np.testing.assert_array_equal(endpoint_cells(pts, 0.05), want)
