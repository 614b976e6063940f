"""Online training of the trained plugins: the keyframe buffer's policy, hash_nerf and
gaussian_splats integrating a few frames, an empty map, refused frames; tiny_nerf's reason."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.incremental import Frame, Incremental, stream_frames, stream_header
from repbench.plugins._neural import KeyframeBuffer
from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap
from repbench.plugins.hash_nerf.plugin import HashNeRFMap
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

PLUGINS = [HashNeRFMap, GaussianSplatsMap]


# ------------------------------------------------------------------ the buffer's policy
def test_buffer_keeps_every_kth_and_the_latest() -> None:
    buf: KeyframeBuffer[int] = KeyframeBuffer(every=3, capacity=100)
    for i in range(8):
        buf.add(i)
    assert buf.keyframes == [0, 3, 6]
    assert buf.items() == [0, 3, 6, 7]  # the latest is always there
    buf.add(8)
    assert buf.items() == [0, 3, 6, 8]


def test_buffer_is_bounded_and_stays_spread_over_the_path() -> None:
    buf: KeyframeBuffer[int] = KeyframeBuffer(every=1, capacity=8)
    for i in range(1000):
        buf.add(i)
        assert len(buf.keyframes) <= 8
        assert len(buf) <= 9
    keys = buf.keyframes
    assert keys[0] == 0  # a loop's start is not forgotten
    gaps = np.diff(keys)
    assert (gaps == gaps[0]).all() and gaps[0] == buf.every  # evenly thinned
    assert buf.latest == 999 and buf.items()[-1] == 999


def test_buffer_rejects_a_zero_policy() -> None:
    with pytest.raises(ValueError, match="every"):
        KeyframeBuffer(every=0, capacity=4)


# ------------------------------------------------------------------ the plugins
def _online(cls: Any, **kw: Any) -> Any:
    params = cls.profile_params("smoke").replace(**{"online_steps_per_frame": 2, "log_every": 1, **kw})
    return cls(params)


def _digest(rep: Any) -> str:
    """A hash of everything an integrate could change: weights, grid, Gaussians, buffer, steps."""
    h = hashlib.sha1()
    if isinstance(rep, HashNeRFMap):
        field, scene = rep._ready()
        tensors = [*field.state_dict().values(), scene.grid.bits, scene.grid.density]
    else:
        tensors = list(rep._ready().tensors().values())
    for t in tensors:
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    online = rep._online
    h.update(repr((rep.frames, len(online.buffer), online.steps)).encode())
    return h.hexdigest()


@pytest.mark.parametrize("cls", PLUGINS)
def test_zero_frames_answer_empty(cls: Any, sphere_captures: CaptureSet, tmp_path: Path) -> None:
    rep = _online(cls)
    assert isinstance(rep, Incremental)
    assert cls.incremental_tolerance is None
    rep.begin(stream_header(sphere_captures))
    cam = sphere_captures.cameras[0]
    pts = np.random.default_rng(0).uniform(*sphere_captures.bounds, (500, 3))
    assert (rep.query(pts) == 0).all()
    rgb, depth = rep.render(cam)
    assert np.allclose(rgb, sphere_captures.background) and np.isnan(depth).all()
    assert rep.surface_points(50).shape == (0, 3)
    assert rep.size() > 0
    rep.refine(3)  # nothing to train on: no error, still empty
    loaded = cls.load(rep.save(tmp_path / f"empty{cls.suffix}"))
    assert (loaded.query(pts) == 0).all()
    assert loaded.surface_points(50).shape == (0, 3)
    assert np.isnan(loaded.render(cam)[1]).all()


@pytest.mark.parametrize("cls", PLUGINS)
def test_a_few_frames_make_a_usable_map(cls: Any, sphere_captures: CaptureSet, tmp_path: Path) -> None:
    rep = _online(cls)
    rep.begin(stream_header(sphere_captures))
    frames = list(stream_frames(sphere_captures))[:4]
    cam = sphere_captures.cameras[int(sphere_captures.test[0])]
    for k, frame in enumerate(frames, 1):
        rep.integrate(frame)
        assert rep.frames == k
        # usable between frames
        rgb, depth = rep.render(cam)
        assert rgb.shape == (cam.height, cam.width, 3) and np.isfinite(rgb).all()
        assert depth.shape == (cam.height, cam.width)
        occ = rep.query(np.zeros((3, 3)))
        assert occ.shape == (3,) and ((occ >= 0) & (occ <= 1)).all()
    assert rep._online.steps == 2 * len(frames)
    assert rep.surface_points(20).shape == (20, 3)
    path = rep.save(tmp_path / f"online{cls.suffix}")
    assert rep.size() == path.stat().st_size
    loaded = cls.load(path)
    np.testing.assert_allclose(loaded.render(cam)[0], rep.render(cam)[0], atol=1e-5)
    np.testing.assert_allclose(loaded.query(np.zeros((3, 3))), rep.query(np.zeros((3, 3))), atol=1e-5)


def _bad_frames(frame: Frame) -> list[tuple[Frame, str]]:
    nan_pose = frame.camera.c2w.copy()
    nan_pose[0, 3] = np.nan
    return [
        (dataclasses.replace(frame, depth=frame.depth[:-1]), "depth"),
        (dataclasses.replace(frame, camera=dataclasses.replace(frame.camera, c2w=nan_pose)), "pose"),
        (dataclasses.replace(frame, timestamp=frame.timestamp), "timestamp"),  # a duplicate
    ]


@pytest.mark.parametrize("cls", PLUGINS)
def test_a_refused_frame_leaves_the_map_unchanged(cls: Any, sphere_captures: CaptureSet) -> None:
    rep = _online(cls)
    rep.begin(stream_header(sphere_captures))
    frames = list(stream_frames(sphere_captures))
    rep.integrate(frames[0])
    rep.integrate(frames[1])
    before = _digest(rep)
    for bad, field in _bad_frames(frames[1]):
        with pytest.raises(InputError, match=f"frame {frames[1].index}.*{field}|{field}.*frame"):
            rep.integrate(bad)
        assert _digest(rep) == before, field
    rep.integrate(frames[2])  # the stream goes on after a refusal
    assert _digest(rep) != before


@pytest.mark.parametrize("cls", PLUGINS)
def test_the_buffer_is_bounded(cls: Any, sphere_captures: CaptureSet) -> None:
    rep = _online(cls, online_keyframes=2, online_steps_per_frame=1)
    rep.begin(stream_header(sphere_captures))
    for frame in stream_frames(sphere_captures):
        rep.integrate(frame)
        assert rep.buffer_frames <= 3
    assert rep.frames == len(sphere_captures.train) > 3


@pytest.mark.parametrize("cls", PLUGINS)
def test_integrate_before_begin_is_refused(cls: Any, sphere_captures: CaptureSet) -> None:
    with pytest.raises(RuntimeError, match="begin"):
        _online(cls).integrate(next(stream_frames(sphere_captures)))


def test_hash_nerf_online_trains_only_cells_a_frame_has_seen(sphere_captures: CaptureSet) -> None:
    rep = _online(HashNeRFMap)
    rep.begin(stream_header(sphere_captures))
    rep.integrate(next(stream_frames(sphere_captures)))
    grid = rep._ready()[1].grid
    assert grid.unknown is not None
    # one view sees part of the bounds: the cells outside its frustum stay unknown and occupied
    assert 0 < int(grid.unknown.sum()) < grid.res**3
    rep.refine(40)  # past the first grid updates
    assert bool(grid.bits[grid.unknown].all())


def test_gaussian_splats_seeds_only_where_the_map_is_empty(sphere_captures: CaptureSet) -> None:
    rep = _online(GaussianSplatsMap, online_seed_points=100_000, max_gaussians=100_000)
    rep.begin(stream_header(sphere_captures))
    frame = next(stream_frames(sphere_captures))
    rep.integrate(frame)
    first = len(rep.gaussians)
    assert first == int(np.isfinite(frame.depth).sum())  # every depth pixel of an empty map
    # the same view again (a later timestamp): the splats now cover it, so few new ones
    rep.integrate(dataclasses.replace(frame, timestamp=frame.timestamp + 0.05))
    assert len(rep.gaussians) - first < first // 4


def test_gaussian_splats_seeding_respects_the_budget(sphere_captures: CaptureSet) -> None:
    rep = _online(GaussianSplatsMap, max_gaussians=50)
    rep.begin(stream_header(sphere_captures))
    for frame in list(stream_frames(sphere_captures))[:3]:
        rep.integrate(frame)
        assert len(rep.gaussians) <= 50


def test_tiny_nerf_says_why_it_has_no_online_mode() -> None:
    assert not isinstance(TinyNeRFMap(), Incremental)
    reason = TinyNeRFMap.online_not_applicable
    assert "visual hull" in reason and "step" in reason


def test_online_map_is_deterministic(sphere_captures: CaptureSet) -> None:
    def run() -> str:
        torch.manual_seed(123)  # the global seed must not matter
        rep = _online(HashNeRFMap)
        rep.begin(stream_header(sphere_captures))
        for frame in list(stream_frames(sphere_captures))[:3]:
            rep.integrate(frame)
        return _digest(rep)

    assert run() == run()
