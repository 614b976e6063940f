"""Cameras: projection and unprojection agree, look_at is sane at the pole."""

from __future__ import annotations

import numpy as np

from repbench.core.camera import Camera, look_at


def test_project_inverts_unproject() -> None:
    c2w = look_at([1.0, -2.0, 1.5], [0, 0, 0.2], [0, 0, 1])
    cam = Camera.from_fov(40.0, 24, 16, c2w)
    depth = np.random.default_rng(0).uniform(1, 3, size=(16, 24)).astype(np.float32)
    depth[3, 4] = np.nan
    pts, valid = cam.unproject(depth)
    assert valid.sum() == 16 * 24 - 1 and not valid[3, 4]
    uv, z = cam.project(pts)
    vv, uu = np.nonzero(valid)
    np.testing.assert_allclose(uv, np.stack([uu + 0.5, vv + 0.5], 1), atol=1e-5)
    np.testing.assert_allclose(z, depth[valid], rtol=1e-6)


def test_look_at_points_minus_z_at_target_and_handles_the_pole() -> None:
    c2w = look_at([0, 0, 4.0], [0, 0, 0], [0, 0, 1])
    assert np.isfinite(c2w).all()
    np.testing.assert_allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(-c2w[:3, 2], [0, 0, -1], atol=1e-12)
    assert np.linalg.det(c2w[:3, :3]) > 0


def test_fov_round_trip() -> None:
    cam = Camera.from_fov(17.70, 100, 100, np.eye(4))
    assert abs(cam.fov_y_deg - 17.70) < 1e-9
    assert cam.cx == 50 and cam.cy == 50
