"""Ground-truth surface samples: area-weighted through core.geometry, deterministic in every branch."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from repbench.datasets import ground_truth as gt


def _box_part(centre: tuple[float, float, float], size: float) -> gt.Part:
    mesh = trimesh.creation.box(extents=[size] * 3)
    mesh.apply_translation(centre)
    half, c = size / 2, np.array(centre)
    return gt.Part(mesh, lambda q: np.asarray((np.abs(q - c) < half).all(axis=1)), "box", (1, 1, 1, 1))


def test_union_samples_are_on_the_outer_surface_and_seeded() -> None:
    parts = [_box_part((0, 0, 0), 1.0), _box_part((0.6, 0, 0), 1.0)]
    pts = gt.union_surface_samples(parts, 3000, seed=4)
    np.testing.assert_array_equal(pts, gt.union_surface_samples(parts, 3000, seed=4))
    assert not gt.parts_inside(parts, pts).any()  # nothing strictly inside the union
    assert pts.shape == (3000, 3)


def test_buried_surfaces_fall_back_to_seeded_samples(monkeypatch: pytest.MonkeyPatch) -> None:
    """When every sample is dropped as buried, the raw samples come from the same seeded stream."""
    parts = [_box_part((0, 0, 0), 1.0), _box_part((0.2, 0, 0), 1.0)]
    monkeypatch.setattr(gt, "parts_inside", lambda parts, pts, skip=None: np.ones(len(pts), bool))
    first = gt.union_surface_samples(parts, 50, seed=1)
    np.testing.assert_array_equal(first, gt.union_surface_samples(parts, 50, seed=1))
    assert first.shape == (50, 3)
