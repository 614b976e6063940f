"""Not-applicable rows: a plugin that cannot work on a capture says why, and nothing breaks.

The rule of the mask-based plugins (cameras outside the scene, masks that leave background) on
analytic captures of an object and of a room seen from inside, at 5 cm and 3 m; the harness's
row, the report's words, `repbench run`'s exit code and a sweep's resume; tiny_nerf's fast
mode without masks.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, ClassVar

import _harness_plugins as hp
import numpy as np
import pytest
from click.testing import CliRunner

from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.parent import run_plugin
from repbench.bench.report.run_report import format_table, render_markdown
from repbench.bench.results import RunFolder, is_failure
from repbench.bench.sweep_folder import SweepFolder, run_status
from repbench.core.analytic import analytic_captures
from repbench.core.analytic_room import room_captures
from repbench.core.captures import CaptureSet
from repbench.datasets.formats import save_captures
from repbench.plugins._carving import FULL_MASK_FRACTION, silhouette_problem
from repbench.plugins.voxel_carving import VoxelCarving

OPTIONS = MeasureOptions(
    timeout_s=120.0, query_points=1000, surface_points=500, gt_points=500, saved_renders=1
)


class OutdoorBall(hp.BallMap):
    """BallMap that refuses a capture whose cameras stand inside the bounds (its reason)."""

    name: ClassVar[str] = "outdoor_ball"

    @classmethod
    def not_applicable(cls, captures: CaptureSet) -> str | None:
        lo, hi = captures.bounds
        inside = [c for c in captures.cameras if ((c.origin > lo) & (c.origin < hi)).all()]
        return f"  {len(inside)} cameras\n inside  " if inside else None


class BadAnswer(hp.BallMap):
    """A plugin whose not_applicable answers neither None nor a reason: a plugin fault."""

    name: ClassVar[str] = "bad_answer"

    @classmethod
    def not_applicable(cls, captures: CaptureSet) -> str | None:
        return 42  # type: ignore[return-value]


@pytest.fixture(scope="module")
def room_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("room") / "captures"
    save_captures(room_captures(size=2.0, views=8, width=16, height=16, grid=8), folder)
    return folder


def _full_masks(captures: CaptureSet) -> CaptureSet:
    return dataclasses.replace(captures, mask=np.ones_like(captures.mask))


# ----------------------------------------------------------------------------- the rule
@pytest.mark.parametrize("size", [0.05, 3.0])
def test_a_room_seen_from_inside_is_not_carvable_at_any_scale(size: float) -> None:
    room = room_captures(size=size, views=6, width=12, height=12, grid=8).train_set()
    reason = VoxelCarving.not_applicable(room)
    assert reason is not None
    assert f"{room.num_views} of {room.num_views} train cameras are inside the scene bounds" in reason


@pytest.mark.parametrize("size", [0.05, 3.0])
def test_an_object_seen_from_outside_is_carvable_at_any_scale(size: float) -> None:
    sphere = analytic_captures("sphere", size=size, radius=6 * size, views=6, width=16, height=16, grid=8)
    assert VoxelCarving.not_applicable(sphere.train_set()) is None


def test_masks_over_the_whole_frame_or_none_leave_nothing_to_carve(sphere_captures: CaptureSet) -> None:
    train = sphere_captures.train_set()
    full = silhouette_problem(_full_masks(train))
    assert full is not None and "cover 100% of the train pixels" in full
    empty = silhouette_problem(dataclasses.replace(train, mask=np.zeros_like(train.mask)))
    assert empty is not None and "no train view has any object (mask) pixel" in empty
    # just below the threshold is still an object with background around it
    m = np.zeros(train.mask.size, bool)
    m[: int(np.ceil(FULL_MASK_FRACTION * m.size)) - 1] = True
    assert silhouette_problem(dataclasses.replace(train, mask=m.reshape(train.mask.shape))) is None


# ----------------------------------------------------------------------------- the harness
def test_the_harness_writes_a_reason_and_builds_nothing(room_dir: Path, tmp_path: Path) -> None:
    job = PluginJob.from_class(VoxelCarving, VoxelCarving.profile_params("smoke"))
    row = run_plugin(job, room_dir, tmp_path, OPTIONS)
    assert row["status"] == "not_applicable", row.get("error")
    assert "train cameras are inside the scene bounds" in row["reason"]
    assert row["error"] is None and not is_failure(row)
    # no build, so no number and no file
    for key in ("build_s", "size_bytes", "query_rate", "psnr", "chamfer_l1", "map_file"):
        assert key not in row
    assert not (tmp_path / "maps").exists() or not any((tmp_path / "maps").iterdir())


def test_a_reason_is_one_line_and_a_bad_answer_fails_the_row(room_dir: Path, tmp_path: Path) -> None:
    row = run_plugin(
        PluginJob.from_class(OutdoorBall, OutdoorBall.Params()), room_dir, tmp_path / "a", OPTIONS
    )
    assert (row["status"], row["reason"]) == ("not_applicable", "6 cameras inside")  # the 6 train views
    bad = run_plugin(PluginJob.from_class(BadAnswer, BadAnswer.Params()), room_dir, tmp_path / "b", OPTIONS)
    assert bad["status"] == "failed" and bad["stage"] == "applicability"
    assert "must return None or a reason, got 42" in bad["error"]


# ----------------------------------------------------------------------------- reports and exit codes
def _rows() -> list[dict[str, Any]]:
    ok = {"name": "ball_map", "status": "ok", "size_bytes": 100, "build_s": 0.5, "psnr": 20.0}
    na = {"name": "voxel_carving", "status": "not_applicable", "reason": "cameras inside", "error": None}
    return [ok, na]


def test_the_tables_say_not_applicable_with_the_reason(tmp_path: Path) -> None:
    text = format_table(_rows())
    assert "voxel_carving not applicable: cameras inside" in text
    assert "failed" not in text and "FAILED" not in text
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_run_info({"plugins": [{"name": "ball_map"}, {"name": "voxel_carving"}], "captures": {}})
    for row in _rows():
        folder.write_result(row)
    md = render_markdown(folder, {})
    assert "| voxel_carving | not applicable: cameras inside |" in md  # the Cost table's status
    assert "| voxel_carving | not applicable |" in md  # the tables without a status column
    assert "- `voxel_carving`: not applicable: cameras inside" in md
    assert "Failed:" not in md


def test_repbench_run_exits_0_with_a_not_applicable_row(room_dir: Path, tmp_path: Path) -> None:
    from repbench.cli.main import main

    out = tmp_path / "run"
    res = CliRunner().invoke(
        main,
        [
            "run",
            "--captures",
            str(room_dir),
            "--plugin",
            "voxel_carving",
            "--profile",
            "smoke",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "voxel_carving not applicable: silhouette carving needs cameras outside the scene" in res.output
    row = json.loads((out / "results" / "voxel_carving.json").read_text())
    assert row["status"] == "not_applicable"
    assert "not applicable: silhouette carving" in (out / "report.md").read_text()


def test_a_sweep_counts_a_not_applicable_run_as_done(tmp_path: Path) -> None:
    folder = SweepFolder(tmp_path / "sweep")
    folder.open({"key": "k", "config": {}, "factors": {}})
    na = {"run_id": "b=1", "name": "voxel_carving", "status": "not_applicable", "reason": "room"}
    failed = {"run_id": "b=2", "name": "voxel_carving", "status": "failed", "error": "boom"}
    for row in (na, failed):
        folder.write_row(row)
    assert run_status(na) == "not_applicable"
    # --retry-failed runs again what failed, never what answered "not applicable"
    assert folder.finished_ids(include_failed=False) == {"b=1"}


# ----------------------------------------------------------------------------- tiny_nerf without masks
def test_tiny_nerf_fast_mode_samples_without_masks_in_a_room(sphere_captures: CaptureSet) -> None:
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    params = dataclasses.replace(TinyNeRFMap.profile_params("smoke"), iterations=3, device="cpu")
    room = TinyNeRFMap(params)
    room.build(room_captures(size=2.0, views=8, width=16, height=16, grid=8))
    info = room.build_info()
    assert info["masks_used"] is False
    assert "the masks were not used: silhouette carving needs cameras outside the scene" in info["sampling"]
    assert room.scene is not None and room.scene.grid is None
    assert np.isfinite(room.render(room.cameras[0])[0]).all()
    sphere = TinyNeRFMap(params)
    sphere.build(sphere_captures)
    assert sphere.build_info()["masks_used"] is True
    assert sphere.build_info()["sampling"].startswith("inside the visual hull of the train masks")
