"""`repbench run --online`: rows, the per-frame series, the report section, bad options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.analytic import analytic_captures
from repbench.core.errors import EXIT_BAD_INPUT
from repbench.datasets.formats import load_captures, save_captures


@pytest.fixture(scope="module")
def path_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10 Hz path of 14 views of 40x30 (the timestamps survive the file)."""
    caps = analytic_captures("box", size=0.4, views=14, width=40, height=30)
    caps.timestamps = np.arange(14) * 0.1
    folder = tmp_path_factory.mktemp("captures") / "path"
    save_captures(caps, folder)
    assert load_captures(folder).timestamps is not None
    return folder


def test_an_online_run_streams_each_plugin_and_reports_it(path_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["run", "--online", "--captures", str(path_dir), "--profile", "smoke", "--out", str(out)]
    args += ["--plugin", "point_cloud", "--plugin", "tiny_nerf", "--checkpoint-every", "5", "--json"]
    res = CliRunner().invoke(main, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rows = {r["name"]: r for r in json.loads(res.stdout)["results"]}
    cloud, nerf = rows["point_cloud"], rows["tiny_nerf"]
    assert nerf["status"] == "not_applicable" and nerf["reason"].startswith("no online mode")
    online = cloud["online"]
    assert set(online) >= {"fast", "realtime", "series_file", "batch", "final", "delta"}
    train = len(load_captures(path_dir).train)
    assert online["fast"]["frames_kept"] == online["fast"]["frames_total"] == train
    # the build time of an online map is the sum of its frames' latencies
    series = json.loads((out / online["series_file"]).read_text())
    assert cloud["build_s"] == pytest.approx(sum(f["latency_s"] for f in series["realtime"]["frames"]))
    assert [c["frames"] for c in series["fast"]["checkpoints"]][-1] == train
    report = (out / "report.md").read_text()
    assert "## Online mapping" in report and "figures/online.png" in report
    assert (out / "maps" / "point_cloud.ply").is_file()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--clock", "fast"], "--clock only apply to an online run"),
        (["--fps", "5", "--no-batch-baseline"], "--fps, --batch-baseline/--no-batch-baseline only apply"),
        (["--online", "--fps", "0"], "0.01<=x<=10000"),
    ],
)
def test_online_options_without_online_or_out_of_range_are_bad_input(
    path_dir: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    args = [
        "run",
        "--captures",
        str(path_dir),
        "--plugin",
        "point_cloud",
        "--out",
        str(tmp_path / "r"),
        *extra,
    ]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == EXIT_BAD_INPUT and message in res.output
    assert not (tmp_path / "r").exists()


def test_a_sweep_streams_each_run_with_online(path_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    args = ["sweep", "point_cloud", "--grid", "voxel_fraction=0.02", "--online", "--clock", "fast"]
    args += ["--no-batch-baseline", "--captures", str(path_dir), "--profile", "smoke", "--out", str(out)]
    res = CliRunner().invoke(main, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    (run,) = (out / "runs").glob("*.json")
    row = json.loads(run.read_text())
    row = row.get("row", row)
    assert set(row["online"]) >= {"fast", "series_file"} and "realtime" not in row["online"]


def test_frames_an_online_map_would_refuse_are_bad_input_before_any_build(tmp_path: Path) -> None:
    caps = analytic_captures("box", size=0.4, views=8, width=40, height=30)
    caps.timestamps = np.array([0.0, 0.1, 0.1, 0.3, 0.4, 0.5, 0.6, 0.7])  # two frames at 0.1 s
    folder = tmp_path / "dup"
    save_captures(caps, folder)
    assert {1, 2} <= set(load_captures(folder).train.tolist())  # the two are train frames
    out = tmp_path / "run"
    args = ["run", "--online", "--captures", str(folder), "--plugin", "point_cloud", "--out", str(out)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert "frame 2: timestamp 0.1 s is not after the previous frame's 0.1 s" in res.output
    assert not out.exists()
