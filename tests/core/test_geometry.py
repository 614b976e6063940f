"""core.geometry against plain references: slab test, depth to points, surface sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from repbench.core.analytic import analytic_captures
from repbench.core.errors import InputError
from repbench.core.geometry import ray_box, sample_surface, unproject_views

LO, HI = np.array([-1.0, -0.5, 0.0]), np.array([1.0, 0.5, 2.0])


def _ray_box_reference(o: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    """One ray, axis by axis, with the parallel case spelled out (closed slabs)."""
    t_in, t_out = -np.inf, np.inf
    for a in range(3):
        if d[a] == 0:
            if not LO[a] <= o[a] <= HI[a]:
                return np.inf, -np.inf
            continue
        t0, t1 = sorted(((LO[a] - o[a]) / d[a], (HI[a] - o[a]) / d[a]))
        t_in, t_out = max(t_in, t0), min(t_out, t1)
    return t_in, t_out


def _rays() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    o = rng.uniform(-3, 3, (400, 3))
    d = rng.normal(size=(400, 3))
    d[:40, 0] = 0.0  # parallel to the x slabs, some inside them, some outside
    d[40:60, 1:] = 0.0  # along x only
    o[60:80, 0] = LO[0]  # exactly on a face, parallel to it
    d[60:80, 0] = 0.0
    o[80:90, 2] = HI[2]
    d[80:90, 2] = 0.0
    return o, d


def test_ray_box_matches_the_per_ray_reference() -> None:
    o, d = _rays()
    t_in, t_out = ray_box(o, d, LO, HI)
    ref = np.array([_ray_box_reference(a, b) for a, b in zip(o, d, strict=True)])
    hit, ref_hit = t_out >= t_in, ref[:, 1] >= ref[:, 0]
    np.testing.assert_array_equal(hit, ref_hit)
    np.testing.assert_allclose(t_in[hit], ref[hit, 0], rtol=1e-12)
    np.testing.assert_allclose(t_out[hit], ref[hit, 1], rtol=1e-12)
    assert 50 < hit.sum() < 350
    # a ray along a face (IEEE 0 * inf = NaN on that axis) is inside the closed box
    on_face = ray_box(
        np.array([[LO[0], 0.0, -1.0], [0.0, HI[1], 3.0]]), np.array([[0, 0, 1.0], [0, 0, -2.0]]), LO, HI
    )
    np.testing.assert_array_equal(on_face[0], [1.0, 0.5])
    np.testing.assert_array_equal(on_face[1], [3.0, 1.5])


def test_ray_box_on_torch_tensors_is_bitwise_the_numpy_float32_result() -> None:
    o, d = (x.astype(np.float32) for x in _rays())
    lo, hi = LO.astype(np.float32), HI.astype(np.float32)
    a_np, b_np = ray_box(o, d, lo, hi)
    a_t, b_t = ray_box(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(lo), torch.from_numpy(hi))
    assert a_np.dtype == np.float32
    np.testing.assert_array_equal(a_t.numpy(), a_np)
    np.testing.assert_array_equal(b_t.numpy(), b_np)


def test_unproject_views_lifts_every_finite_pixel_of_every_view() -> None:
    cap = analytic_captures("sphere", size=0.5, views=4, width=12, height=10)
    cap.depth[1] = np.nan  # a view with no depth at all
    cloud = unproject_views(cap)
    rows = cloud.view_slices(cap.num_views)
    assert rows[1].start == rows[1].stop
    for i, cam in enumerate(cap.cameras):
        pts, valid = cam.unproject(cap.depth[i])
        np.testing.assert_array_equal(cloud.points[rows[i]], pts)
        np.testing.assert_array_equal(cloud.colors[rows[i]], cap.rgb[i][valid])
        assert (cloud.views[rows[i]] == i).all()
        np.testing.assert_array_equal(cloud.origins[rows[i]], np.broadcast_to(cam.origin, pts.shape))
    assert len(cloud.points) == int((np.isfinite(cap.depth) & (cap.depth > 0)).sum())


def test_sample_surface_is_area_weighted_seeded_and_on_the_triangles() -> None:
    # two triangles in z = 0 and z = 1 with areas 1 : 3
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 1], [3, 0, 1], [0, 2, 1]], np.float64)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    pts = sample_surface(v, f, 40_000, seed=7)
    np.testing.assert_array_equal(pts, sample_surface(v, f, 40_000, seed=7))
    assert not np.array_equal(pts, sample_surface(v, f, 40_000, seed=8))
    upper = pts[:, 2] == 1.0
    assert ((pts[:, 2] == 0.0) | upper).all()
    assert abs(upper.mean() - 0.75) < 0.01  # binomial sd 0.002
    # inside each triangle: x / a + y / 2 <= 1 with a = 1 below, 3 above
    a = np.where(upper, 3.0, 1.0)
    assert (pts[:, 0] >= 0).all() and (pts[:, 1] >= 0).all()
    assert (pts[:, 0] / a + pts[:, 1] / 2 <= 1 + 1e-12).all()
    # uniform within a triangle: the mean is the centroid
    np.testing.assert_allclose(pts[upper, :2].mean(0), [1.0, 2 / 3], atol=0.02)


def test_sample_surface_threads_one_generator_through_calls() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    f = np.array([[0, 1, 2]])
    rng = np.random.default_rng(1)
    first, second = sample_surface(v, f, 5, rng), sample_surface(v, f, 5, rng)
    assert not np.array_equal(first, second)
    rng = np.random.default_rng(1)
    np.testing.assert_array_equal(sample_surface(v, f, 5, rng), first)


def test_sample_surface_refuses_a_mesh_without_area() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], np.float64)
    with pytest.raises(InputError, match="flat thing has no triangles with area"):
        sample_surface(v, np.array([[0, 1, 2]]), 3, 0, "flat thing")
    with pytest.raises(InputError, match="no triangles"):
        sample_surface(v, np.zeros((0, 3), np.int64), 3, 0)
