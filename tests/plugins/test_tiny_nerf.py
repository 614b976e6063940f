"""tiny_nerf: the network's shape, training, determinism, files and run-health detection."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.plugins.tiny_nerf import health
from repbench.plugins.tiny_nerf.model import TinyNeRF, encoded_dim, num_parameters, positional_encoding
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap
from repbench.plugins.tiny_nerf.rays import carve_visual_hull

TINY = dict(
    rays_per_batch=64, samples_per_ray=16, hull_resolution=24, warmup_steps=5, log_every=1, chunk_points=512
)


def _build(captures: CaptureSet, **kw: object) -> TinyNeRFMap:
    rep = TinyNeRFMap(TinyNeRFMap.Params(**{**TINY, "iterations": 20, **kw}))
    rep.build(captures)
    return rep


@pytest.mark.parametrize("L", [1, 4, 6, 9, 10])
def test_parameter_count(L: int) -> None:
    model = TinyNeRF(L)
    assert sum(p.numel() for p in model.parameters()) == num_parameters(L) == 1536 * L + 346692
    assert encoded_dim(L) == 3 + 6 * L


def test_paper_network_size() -> None:
    assert num_parameters(9) == 360_516
    assert num_parameters(9) * 4 == 1_442_064  # float32 bytes: the paper's "1.5 MB"


def test_positional_encoding_includes_identity() -> None:
    x = torch.tensor([[0.5, -0.25, 1.0]])
    enc = positional_encoding(x, 2)
    assert enc.shape == (1, 15)
    torch.testing.assert_close(enc[0, :3], x[0])
    torch.testing.assert_close(enc[0, 3:6], torch.sin(x[0]))
    torch.testing.assert_close(enc[0, 6:9], torch.cos(x[0]))
    torch.testing.assert_close(enc[0, 9:12], torch.sin(2 * x[0]))


def test_outputs_activated() -> None:
    rgb, sigma = TinyNeRF(4)(torch.randn(100, 3) * 3)
    assert ((rgb > 0) & (rgb < 1)).all() and (sigma > 0).all()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("num_freqs", 0),
        ("lr", 0.0),
        ("lr", -1.0),
        ("samples_per_ray", 0),
        ("iterations", 0),
        ("rays_per_batch", 0),
    ],
)
def test_bad_params_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParamError, match=field):
        TinyNeRFMap.Params(**{field: value})


def test_far_must_exceed_near() -> None:
    with pytest.raises(ParamError, match="far"):
        TinyNeRFMap.Params(near=3.0, far=2.0)


def test_loss_falls(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=40, lr=2e-3)
    loss = rep.history.loss
    assert len(loss) == 40 and all(math.isfinite(x) for x in loss)
    assert np.mean(loss[-5:]) < 0.6 * np.mean(loss[:3])
    assert rep.history.status in ("ok", "collapsed")


def test_reference_mode_trains(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, mode="reference", iterations=8, samples_per_ray=8, lr=2e-3)
    assert rep.scene is not None and rep.scene.grid is None
    assert rep.history.loss[-1] < rep.history.loss[0]


def test_same_seed_same_weights(sphere_captures: CaptureSet) -> None:
    a, b = _build(sphere_captures, seed=3), _build(sphere_captures, seed=3)
    c = _build(sphere_captures, seed=4)
    assert a.model is not None and b.model is not None and c.model is not None
    for (k, va), vb in zip(a.model.state_dict().items(), b.model.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert not torch.equal(a.model.mlp[0].weight, c.model.mlp[0].weight)


def test_save_load_identical(sphere_captures: CaptureSet, tmp_path: Path) -> None:
    rep = _build(sphere_captures)
    path = rep.save(tmp_path / "m.safetensors")
    loaded = TinyNeRFMap.load(path)
    lo, hi = sphere_captures.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(500, 3))
    np.testing.assert_array_equal(loaded.query(pts), rep.query(pts))
    cam = sphere_captures.cameras[int(sphere_captures.test[0])]
    for x, y in zip(loaded.render(cam), rep.render(cam), strict=True):
        np.testing.assert_array_equal(np.nan_to_num(x, nan=-1), np.nan_to_num(y, nan=-1))
    np.testing.assert_array_equal(loaded.surface_points(50), rep.surface_points(50))
    assert loaded.history.loss == rep.history.loss and loaded.history.status == rep.history.status
    assert len(loaded.cameras) == len(sphere_captures.train)
    assert path.stat().st_size > num_parameters(9) * 4  # weights are float32 in the file


def test_load_rejects_other_safetensors(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(InputError, match=r"other\.safetensors"):
        TinyNeRFMap.load(tmp_path / "other.safetensors")


def test_query_outside_bounds_is_free(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=2)
    far = sphere_captures.bounds[1] + 5.0
    assert rep.query(far[None]).tolist() == [0.0]
    assert rep.query_delta == pytest.approx((sphere_captures.far - sphere_captures.near) / 16)


def test_visual_hull_keeps_the_object(sphere_captures: CaptureSet) -> None:
    gt = sphere_captures.ground_truth
    assert gt is not None
    grid = carve_visual_hull(sphere_captures, gt.occupancy.shape[0])
    assert grid[gt.occupancy].all(), "the hull must contain every occupied voxel"
    assert grid.mean() < 0.8 and not grid[0, 0, 0]


def test_health_detectors_direct() -> None:
    targets = np.ones((2, 4, 4, 3), np.float32)
    targets[:, 1:3, 1:3] = 0.2
    base = health.constant_baselines(targets, np.ones(3, np.float32))
    assert set(base) == {"background", "mean"}
    assert health.classify_run(base["background"] + 0.01, base, [0.1]) == "collapsed"
    assert health.classify_run(base["mean"] + 0.04, base, [0.1]) == "collapsed"
    assert health.classify_run(max(base.values()) + 5, base, [0.1, 0.05]) == "ok"
    assert health.classify_run(30.0, base, [0.1, float("nan")]) == "diverged"


def test_forced_collapse_is_detected(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=1)
    assert rep.model is not None
    with torch.no_grad():  # a constant model: zero density everywhere shows only the background
        last = rep.model.mlp[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, -50.0]))
    test = [int(i) for i in sphere_captures.test]
    preds = np.stack([rep.render(sphere_captures.cameras[i])[0] for i in test])
    targets = np.stack([sphere_captures.target_rgb(i) for i in test])
    base = health.constant_baselines(targets, sphere_captures.background)
    assert health.classify_run(health.psnr(preds, targets), base, rep.history.loss) == "collapsed"


def test_forced_nan_is_diverged(sphere_captures: CaptureSet, monkeypatch: pytest.MonkeyPatch) -> None:
    def nan_init(self: TinyNeRF) -> None:
        for p in self.parameters():
            torch.nn.init.constant_(p, math.nan)

    monkeypatch.setattr(TinyNeRF, "reset_parameters", nan_init)
    rep = _build(sphere_captures, iterations=10)
    assert rep.history.status == "diverged"
    assert len(rep.history.loss) == 1 and math.isnan(rep.history.loss[0])
    assert rep.build_info()["status"] == "diverged"


def test_build_info_reports_the_run(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, iterations=20)
    info = rep.build_info()
    assert info["status"] == rep.history.status and info["steps"] == 20
    assert info["final_loss"] == rep.history.loss[-1] and math.isfinite(info["final_loss"])
    assert set(info["baselines"]) == {"background", "mean"}


def test_profiles() -> None:
    assert TinyNeRFMap.profile_params("paper").iterations == 5000
    assert TinyNeRFMap.profile_params("paper").num_freqs == 9
    with pytest.raises(InputError):
        TinyNeRFMap.profile_params("nope")


def test_fast_mode_without_hull(sphere_captures: CaptureSet) -> None:
    rep = _build(sphere_captures, hull=False, iterations=5)
    assert rep.scene is not None and rep.scene.grid is None
    assert all(math.isfinite(x) for x in rep.history.loss)


def test_bf16_detection_is_a_bool() -> None:
    from repbench.plugins._neural import bf16_supported

    assert isinstance(bf16_supported(torch.device("cpu")), bool)
