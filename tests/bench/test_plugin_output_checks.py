"""What the run does with a plugin that returns what its contract forbids: the conformance suite's
own checks (`core.outputs`), so the row says what came and what was expected, and nothing wrong
is cast, clipped or left in the run folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _mistake_plugins import Float64Render, GoodBall, SidecarSave, SwappedRender, Uint8Render

from repbench.bench.harness.child import save_alone
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.measurements import image_metrics
from repbench.bench.harness.parent import run_plugin
from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.outputs import PluginOutputError
from repbench.core.representation import Representation
from repbench.datasets.formats import save_captures

#: one capture, not square, for every test here: (height, width) 24 x 32
SIZE = (24, 32)


@pytest.fixture(scope="module")
def captures() -> CaptureSet:
    return analytic_captures("sphere", size=0.5, views=12, width=SIZE[1], height=SIZE[0])


def _built(cls: type[Representation], captures: CaptureSet) -> Representation:
    rep = cls(cls.Params())
    rep.build(captures.train_set())
    return rep


@pytest.mark.parametrize(
    ("cls", "got"),
    [
        (Uint8Render, "rgb of dtype uint8, shape (H, W, 3) = (24, 32, 3)"),
        (Float64Render, "rgb of dtype float64, shape (H, W, 3) = (24, 32, 3)"),
        (SwappedRender, "rgb of dtype float32, shape (H, W, 3) = (32, 24, 3)"),
    ],
)
def test_a_wrong_render_is_refused_not_cast_or_clipped(
    cls: type[Representation], got: str, captures: CaptureSet, tmp_path: Path
) -> None:
    with pytest.raises(PluginOutputError) as info:
        image_metrics(_built(cls, captures), captures, tmp_path, cls.name, MeasureOptions(saved_renders=0))
    assert str(info.value).startswith(
        f"render() returned {got}; expected float32 in [0, 1] of shape (24, 32, 3) (height, width, 3)"
    )


def test_a_good_render_is_scored(captures: CaptureSet, tmp_path: Path) -> None:
    out = image_metrics(
        _built(GoodBall, captures), captures, tmp_path, "good_ball", MeasureOptions(saved_renders=0)
    )
    assert out["test_views"] == len(captures.test) and np.isfinite(out["psnr"])


def test_save_lands_alone_in_the_maps_folder(captures: CaptureSet, tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    saved = save_alone(_built(GoodBall, captures), maps, "good_ball.npy")
    assert saved == maps / "good_ball.npy" and GoodBall.load(saved).ball.shape == (10,)
    assert [p.name for p in maps.iterdir()] == ["good_ball.npy"]  # the private folder is gone


def test_a_sidecar_fails_the_save_and_stays_out_of_the_run_folder(
    captures: CaptureSet, tmp_path: Path
) -> None:
    maps = tmp_path / "maps"
    with pytest.raises(
        PluginOutputError, match=r"save\(sidecar_save\.npy\) also wrote sidecar_save\.json beside it"
    ):
        save_alone(_built(SidecarSave, captures), maps, "sidecar_save.npy")
    assert list(maps.iterdir()) == []


@pytest.fixture(scope="module")
def captures_dir(captures: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(captures, folder)
    return folder


@pytest.mark.parametrize(
    ("cls", "stage", "error"),
    [
        (
            Uint8Render,
            "render",
            "render: PluginOutputError: render() returned rgb of dtype uint8, shape (H, W, 3) = (24, 32, 3); "
            "expected float32 in [0, 1] of shape (24, 32, 3) (height, width, 3) (0-255 colours? return "
            "float32 / 255)",
        ),
        (
            SidecarSave,
            "save",
            "save: PluginOutputError: save(sidecar_save.npy) also wrote sidecar_save.json beside it: load() "
            "is given the saved path alone, so a map is that one file (or one directory holding all its files)",
        ),
    ],
)
def test_the_row_fails_at_the_stage_with_the_message(
    cls: type[Representation], stage: str, error: str, captures_dir: Path, tmp_path: Path
) -> None:
    job = PluginJob.from_class(cls, cls.Params())
    options = MeasureOptions(
        timeout_s=120, query_points=1000, surface_points=1000, gt_points=1000, saved_renders=0
    )
    row = run_plugin(job, captures_dir, tmp_path, options)
    assert (row["status"], row["stage"], row["error"]) == ("failed", stage, error)
    assert not any(p.name.endswith(".json") for p in (tmp_path / "maps").iterdir())
