"""The neural plugins' shared kernels: plugins/_neural.py and plugins/_volrend.py."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins import _neural as N
from repbench.plugins._volrend import accumulate


# ------------------------------------------------------------------ device
def test_resolve_device() -> None:
    assert N.resolve_device("cpu") == torch.device("cpu")
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert N.resolve_device("auto").type == want


def test_bf16_detection_is_a_bool() -> None:
    assert isinstance(N.bf16_supported(torch.device("cpu")), bool)


def test_torch_threads_restores() -> None:
    old = torch.get_num_threads()
    with N.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == old
    with pytest.raises(RuntimeError), N.torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == old
    with N.torch_threads(0):  # 0 keeps torch's
        assert torch.get_num_threads() == old


# ------------------------------------------------------------------ files
def test_load_named_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "map.bin"
    f.write_text("x")
    with pytest.raises(FileNotFoundError, match="demo: no such file"):
        N.load_named(tmp_path / "none.bin", "demo", lambda p: 0)

    def bad_input(p: Path) -> int:
        raise InputError("field x is wrong")

    def bad_json(p: Path) -> int:
        return int(json.loads(p.read_text()))

    def named(p: Path) -> int:
        raise InputError(f"{p.name}: already named")

    with pytest.raises(InputError, match=r"^map\.bin: field x is wrong$"):
        N.load_named(f, "demo", bad_input)
    with pytest.raises(InputError, match=r"^map\.bin: cannot read demo file: "):
        N.load_named(f, "demo", bad_json)
    with pytest.raises(InputError, match=r"^map\.bin: already named$"):  # not prefixed twice
        N.load_named(f, "demo", named)
    assert N.load_named(f, "demo", lambda p: p.read_text()) == "x"


def _cam(**kw: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"fx": 20.0, "fy": 20.0, "cx": 8.0, "cy": 6.0, "width": 16, "height": 12}
    d["c2w"] = np.eye(4).tolist()
    return {**d, **kw}


def test_camera_from_dict() -> None:
    cam = N.camera_from_dict(_cam(), 64)
    assert (cam.width, cam.height, cam.fx, cam.cy) == (16, 12, 20.0, 6.0)
    np.testing.assert_array_equal(cam.c2w, np.eye(4))


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"width": 65}, "1..64 pixels"),
        ({"height": 0}, "1..64 pixels"),
        ({"c2w": np.eye(3).tolist()}, "c2w"),
        ({"c2w": [[math.nan] * 4] * 4}, "c2w"),
        ({"fx": 0.0}, "intrinsics"),
        ({"cy": math.inf}, "intrinsics"),
    ],
)
def test_camera_from_dict_rejects(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(InputError, match=match):
        N.camera_from_dict(_cam(**kw), 64)


def test_vec3() -> None:
    np.testing.assert_array_equal(N.vec3([1, 2, 3], "lo"), [1.0, 2.0, 3.0])
    for bad in ([1, 2], [1, 2, math.nan], [[1, 2, 3]]):
        with pytest.raises(InputError, match=r"scene\.lo"):
            N.vec3(bad, "scene.lo")


def test_finite() -> None:
    assert N.finite({"a": [1.0, math.nan], "b": math.inf, "c": "s"}) == {
        "a": [1.0, None],
        "b": None,
        "c": "s",
    }


# ------------------------------------------------------------------ history and health
def test_history_dict_round_trip_and_order() -> None:
    h = N.PsnrHistory()
    h.log_loss(1, 0.5, 0.01)
    h.log_loss(2, 1.0, math.inf)
    assert h.psnr[0] == pytest.approx(20.0) and math.isnan(h.psnr[1])
    d = h.to_dict()
    assert list(d) == ["step", "seconds", "loss", "psnr", "status", "train_psnr", "baselines"]
    back = N.PsnrHistory.from_dict({**d, "unknown": 1})
    assert back.step == [1, 2] and back.psnr[0] == h.psnr[0]
    assert N.TrainHistory.from_dict({"step": [3]}).status == "ok"


def test_verdict_and_build_info() -> None:
    targets = np.zeros((1, 4, 4, 3), np.float32)
    targets[0, :2] = 1.0
    bg = np.ones(3, np.float32)
    h = N.TrainHistory()
    h.log_loss(5, 2.0, 0.1)
    N.judge(h, targets * 0.98 + 0.01, targets, bg)
    assert h.status == "ok" and h.train_psnr > 30
    N.judge(h, np.ones_like(targets), targets, bg)  # the background colour: a collapse
    assert h.status == "collapsed"
    assert N.classify_run(40.0, h.baselines, [0.1, math.nan]) == "diverged"
    assert N.classify_run(math.nan, h.baselines, [0.1]) == "diverged"
    info = N.build_info(h)
    assert info["status"] == "collapsed" and info["final_loss"] == 0.1
    assert (info["steps"], info["train_seconds"]) == (5, 2.0)
    assert N.build_info(N.TrainHistory())["final_loss"] is None


# ------------------------------------------------------------------ training loop
def _loop(losses: list[float]) -> tuple[N.TrainHistory, list[int], list[int]]:
    h = N.TrainHistory()
    stepped: list[int] = []
    called: list[int] = []

    def step(i: int) -> float:
        stepped.append(i)
        return losses[i - 1]

    def cb(i: int, s: float) -> bool:
        called.append(i)
        return False

    N.train_loop(
        h, len(losses), step, h.log_loss, log_every=2, max_seconds=None, report=lambda i, lv: {}, callback=cb
    )
    return h, stepped, called


def test_train_loop_logs_every_and_last() -> None:
    h, stepped, called = _loop([0.5, 0.4, 0.3, 0.2, 0.1])
    assert stepped == [1, 2, 3, 4, 5] and h.step == [2, 4, 5] and h.loss == [0.4, 0.2, 0.1]
    assert called == [2, 4, 5] and h.status == "ok"
    assert all(b >= a >= 0 for a, b in zip(h.seconds, h.seconds[1:], strict=False))


def test_train_loop_stops_on_divergence() -> None:
    h, stepped, _ = _loop([0.5, math.nan, 0.3])
    assert stepped == [1, 2] and h.step == [2] and h.status == "diverged"


def test_train_loop_callback_and_time_limit_stop() -> None:
    h = N.TrainHistory()
    N.train_loop(
        h,
        10,
        lambda i: 0.1,
        h.log_loss,
        log_every=3,
        max_seconds=None,
        report=lambda i, lv: {},
        callback=lambda i, s: i == 6,
    )
    assert h.step == [3, 6]
    h = N.TrainHistory()  # past the limit at once: the step is logged once, then the stop
    N.train_loop(h, 10, lambda i: 0.1, h.log_loss, log_every=3, max_seconds=0.0, report=lambda i, lv: {})
    assert h.step == [1]
    h = N.TrainHistory()
    N.train_loop(h, 10, lambda i: 0.1, h.log_loss, log_every=1, max_seconds=0.0, report=lambda i, lv: {})
    assert h.step == [1]  # logged by the schedule, not again by the limit


# ------------------------------------------------------------------ compositing
def test_accumulate_matches_a_loop() -> None:
    gen = torch.Generator().manual_seed(0)
    alpha = torch.rand(3, 5, generator=gen)
    trans = torch.cumprod(torch.cat([torch.ones(3, 1), 1 - alpha], -1), -1)[:, :-1]
    rgb, t = torch.rand(3, 5, 3, generator=gen), torch.linspace(1, 2, 5).expand(3, 5)
    bg = torch.tensor([1.0, 0.5, 0.0])
    colour, depth, acc = accumulate(alpha, trans, rgb, t, bg)
    for r in range(3):
        left, c, dsum, a = 1.0, torch.zeros(3), 0.0, 0.0
        for k in range(5):
            w = float(alpha[r, k]) * left
            c += w * rgb[r, k]
            dsum += w * float(t[r, k])
            a += w
            left *= 1 - float(alpha[r, k])
        torch.testing.assert_close(colour[r], c + (1 - a) * bg)
        assert float(acc[r]) == pytest.approx(a, rel=1e-5)
        assert float(depth[r]) == pytest.approx(dsum / a, rel=1e-5)


def test_judge_train_views(sphere_captures: CaptureSet) -> None:
    train = sphere_captures.train_set()
    seen: list[int] = []

    def render(cam: Camera) -> tuple[np.ndarray, None]:
        seen.append(cam.width)
        return np.ones((cam.height, cam.width, 3), np.float32), None  # the background: collapsed

    h = N.TrainHistory(loss=[0.1])
    N.judge_train_views(h, render, train)
    assert (
        len(seen) == N.JUDGE_VIEWS and h.status == "collapsed" and set(h.baselines) == {"background", "mean"}
    )
    h = N.TrainHistory(loss=[math.nan], status="diverged")
    N.judge_train_views(h, render, train)
    assert len(seen) == N.JUDGE_VIEWS and h.status == "diverged" and math.isnan(h.train_psnr)


def test_lr_factor() -> None:
    assert N.lr_factor(0, 100, 10, 0.1) == pytest.approx(0.1)  # the warm-up starts at 10 %
    assert N.lr_factor(5, 100, 10, 1.0) == pytest.approx(0.55)
    assert N.lr_factor(100, 100, 10, 0.1) == pytest.approx(0.1)  # the decay ends at lr_final
    assert N.lr_factor(50, 100, 0, 0.01) == pytest.approx(0.1)  # no warm-up: the decay alone
