"""The explicit maps online: between frames they answer on the frames so far, exactly as a batch
build of those frames would, and what they hold stays bounded where it should."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.core.conformance import query_points, save_alone, tiny_captures
from repbench.core.errors import InputError
from repbench.core.incremental import stream_frames, stream_header, stream_order
from repbench.core.representation import Representation
from repbench.plugins.octree import Octree
from repbench.plugins.point_cloud import PointCloud
from repbench.plugins.poisson_mesh import PoissonMesh
from repbench.plugins.tsdf import Tsdf
from repbench.plugins.voxel_carving import VoxelCarving, colour_voxels

PLUGINS = [Tsdf, Octree, PointCloud, VoxelCarving, PoissonMesh]


@pytest.fixture(scope="module")
def caps() -> CaptureSet:
    """The conformance fixture: a sphere, 9 train views of 32x24 (not square)."""
    return tiny_captures()


def _smoke(cls: type[Representation[Any]], **overrides: Any) -> Any:
    return cls(cls.profile_params("smoke").replace(**overrides))


def _prefix(caps: CaptureSet, k: int) -> CaptureSet:
    """The capture whose train split is the first `k` frames of `caps`' stream."""
    return caps.subset(stream_order(caps)[:k])


def _answers(rep: Any, caps: CaptureSet, tmp: Path) -> dict[str, Any]:
    """Everything the map says: query, render, surface samples, distance, size, file bytes."""
    pts = query_points(caps, 500)
    cam = caps.cameras[int(caps.test[0])]
    rgb, depth = rep.render(cam)
    path = save_alone(rep, tmp)
    return {
        "query": rep.query(pts),
        "rgb": rgb,
        "depth": np.nan_to_num(depth, nan=-1.0),
        "surface": rep.surface_points(50),
        "distance": rep.distance(pts),
        "size": rep.size(),
        "file_size": path.stat().st_size,
        "loaded_query": type(rep).load(path).query(pts),
    }


@pytest.mark.parametrize("cls", PLUGINS, ids=lambda c: c.name)
def test_between_frames_the_map_is_the_batch_map_of_the_frames_so_far(
    cls: type[Representation[Any]], caps: CaptureSet, tmp_path: Path
) -> None:
    online = _smoke(cls)
    online.begin(stream_header(caps))
    frames = list(stream_frames(caps))
    asked_at = {2, len(frames)}
    for k, frame in enumerate(frames, 1):
        online.integrate(frame)
        if k not in asked_at:
            continue
        # asked mid-stream: the derived structures (mesh, tree, index) must follow the frames
        batch = _smoke(cls)
        batch.build(_prefix(caps, k))
        got, want = _answers(online, caps, tmp_path / f"o{k}"), _answers(batch, caps, tmp_path / f"b{k}")
        assert got["size"] == got["file_size"]
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=f"{cls.name} after {k} frames: {key}")


@pytest.mark.parametrize(
    "options", [{"free_space": "full"}, {"discretize": True}, {"free_space": "full", "discretize": True}]
)
def test_octree_options_online_is_build(caps: CaptureSet, options: dict[str, Any]) -> None:
    online, batch = _smoke(Octree, **options), _smoke(Octree, **options)
    online.begin(stream_header(caps))
    for frame in stream_frames(caps):
        online.integrate(frame)
    batch.build(caps)
    pts = query_points(caps, 2000)
    np.testing.assert_array_equal(online.query(pts), batch.query(pts))
    assert online.size() == batch.size()


def test_voxel_carving_online_colours_are_the_batch_rule(caps: CaptureSet) -> None:
    # the per-frame sums over every occupied voxel give the colours of the all-views rule
    rep = _smoke(VoxelCarving)
    rep.build(caps)
    want = colour_voxels(rep.occ, rep.origin, rep.voxel, caps.train_set())
    np.testing.assert_array_equal(rep.colours, want)


def test_voxel_carving_refuses_a_frame_without_a_mask(caps: CaptureSet) -> None:
    rep = _smoke(VoxelCarving)
    rep.begin(stream_header(caps))
    frames = list(stream_frames(caps))
    rep.integrate(frames[0])
    pts = query_points(caps, 500)
    before = rep.query(pts)
    with pytest.raises(InputError, match=rf"frame {frames[1].index}: mask"):
        rep.integrate(dataclasses.replace(frames[1], mask=None))
    np.testing.assert_array_equal(rep.query(pts), before)
    rep.integrate(frames[1])  # the refused frame did not advance the stream


@pytest.mark.parametrize("cls", [PointCloud, PoissonMesh], ids=lambda c: c.name)
def test_the_cloud_holds_one_entry_per_voxel_however_often_it_is_seen(
    cls: type[Representation[Any]], caps: CaptureSet
) -> None:
    # a robot looking at the same place for a minute: the map must not grow with the frames
    rep = _smoke(cls)
    rep.begin(stream_header(caps))
    frame = next(iter(stream_frames(caps)))
    rep.integrate(frame)
    once = rep._acc.voxels
    for k in range(1, 20):
        rep.integrate(dataclasses.replace(frame, timestamp=frame.timestamp + k))
    assert rep._acc.voxels == once > 0


def test_a_frame_before_begin_is_an_input_error(caps: CaptureSet) -> None:
    frame = next(iter(stream_frames(caps)))
    for cls in PLUGINS:
        with pytest.raises(InputError, match="before begin"):
            _smoke(cls).integrate(frame)
