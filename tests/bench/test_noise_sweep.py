"""`repbench sweep --noise`: one capture per level, the plugins on each, resume, report and figure."""

from __future__ import annotations

import json
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.report import noise_figure as NF
from repbench.bench.sweep_folder import SweepFolder
from repbench.bench.sweeps import noise as NS
from repbench.bench.sweeps.executors import Task
from repbench.bench.sweeps.grid import SweepInterrupted
from repbench.cli.main import main
from repbench.core.errors import InputError
from repbench.core.registry import load_registry
from repbench.datasets.formats import load_captures, save_captures
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

OPTIONS = MeasureOptions(
    timeout_s=300.0, query_points=2000, surface_points=2000, gt_points=2000, saved_renders=1
)
BASE = CaptureOptions(views=10, width=24, height=24, gt_grid=8, gt_samples=2000)
PLUGINS = ("point_cloud", "voxel_carving")


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory: pytest.TempPathFactory) -> Generator[Path, None, None]:
    """A noise-free repbench capture (10 views of 24 x 24 of R2D2); levels cache beside it."""
    root = tmp_path_factory.mktemp("noise-sweep")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("REPBENCH_CACHE", str(root / "cache"))
        save_captures(generate_captures(BASE), root / "base")
        yield root / "base"


def sweep_of(levels: str, plugins: tuple[str, ...] = PLUGINS) -> NS.NoiseSweep:
    registry = load_registry()
    classes = {p: registry.get(p) for p in plugins}
    return NS.make_noise_sweep(classes, NS.parse_levels([levels]), {}, "smoke")


def fake_executor(log: list[str]) -> Any:
    """Rows without children: PSNR falls with the level's index, so the tables have numbers."""

    def run(
        tasks: list[Task], captures_dir: Path, options: Any, workers: int, memory_limit: int | None
    ) -> Generator[tuple[Task, dict[str, Any]], None, None]:
        for t in tasks:
            log.append(f"{t.run_id}@{Path(captures_dir).name}")
            named = ["none", "low", "high"]
            level = named.index(t.factors["noise"]) if t.factors["noise"] in named else 0
            yield t, {"name": t.factors["plugin"], "status": "ok", "psnr": 20.0 - 2 * level, "fscore": 0.9}

    return run


# ----------------------------------------------------------------------------- levels
def test_parse_levels_splits_models_and_keeps_overrides_together(tmp_path: Path) -> None:
    levels = NS.parse_levels(["none,kinect:scale=2,max_range=none,high", "low"])
    assert [lv.name for lv in levels] == ["none", "kinect:scale=2,max_range=none", "high", "low"]
    (tmp_path / "mine.json").write_text('{"preset": "low"}')
    assert [lv.name for lv in NS.parse_levels([f"none,{tmp_path / 'mine.json'}"])] == ["none", "mine.json"]
    assert levels[0].model is None and levels[1].model is not None and levels[1].model.max_range is None
    for texts, message in (
        ([""], "an empty level"),
        (["low,low"], "given twice"),
        (["nope"], "unknown noise preset"),
    ):
        with pytest.raises(InputError, match=message):
            NS.parse_levels(texts)


def test_levels_are_the_base_capture_rendered_with_each_model(base_dir: Path) -> None:
    dirs = NS.level_captures(base_dir, NS.parse_levels(["none,high"]))
    assert dirs["none"] == base_dir.resolve() and dirs["high"] != dirs["none"]
    base, high = load_captures(dirs["none"]), load_captures(dirs["high"])
    assert high.metadata["noise"]["name"] == "high" and "noise" not in base.metadata
    assert high.metadata["options"] == base.metadata["options"]
    for i in base.test:  # the references are the same in every level
        assert np.array_equal(base.rgb[i], high.rgb[i])
    assert not np.array_equal(base.rgb[base.train], high.rgb[high.train])
    assert NS.level_captures(base_dir, NS.parse_levels(["high"]))["high"] == dirs["high"]  # cached


def test_a_base_that_cannot_be_rendered_again_is_refused(tmp_path: Path, base_dir: Path) -> None:
    from repbench.core.analytic import analytic_captures

    save_captures(analytic_captures("sphere", size=0.5, views=4, width=8, height=8, grid=4), tmp_path / "ana")
    with pytest.raises(InputError, match="needs a folder made by `repbench capture`"):
        NS.base_options(tmp_path / "ana")
    noisy = NS.level_captures(base_dir, NS.parse_levels(["low"]))["low"]
    with pytest.raises(InputError, match="has sensor noise already"):
        NS.base_options(noisy)


# ----------------------------------------------------------------------------- running
def test_sweep_runs_each_level_on_its_capture_and_resumes(base_dir: Path, tmp_path: Path) -> None:
    out, log = tmp_path / "sw", []
    res = NS.run_noise_sweep(sweep_of("none,high"), base_dir, out, OPTIONS, executor=fake_executor(log))
    assert len(res.ran) == 4 and res.skipped == []
    info = SweepFolder(out).read_info()
    assert info["factors"] == {"noise": ["none", "high"], "plugin": list(PLUGINS)}
    assert info["levels"]["none"] is None and info["levels"]["high"]["name"] == "high"
    assert [entry.split("@")[1] for entry in log] == [
        "base",
        "base",
        *[Path(info["level_captures"]["high"]).name] * 2,
    ]
    log.clear()
    again = NS.run_noise_sweep(sweep_of("none,high"), base_dir, out, OPTIONS, executor=fake_executor(log))
    assert again.ran == [] and len(again.skipped) == 4 and log == []
    more = NS.run_noise_sweep(
        sweep_of("none,low,high", ("point_cloud",)), base_dir, out, OPTIONS, executor=fake_executor(log)
    )
    assert more.ran == ["noise=low__plugin=point_cloud"] and log[0].startswith(
        "noise=low__plugin=point_cloud@"
    )
    info = SweepFolder(out).read_info()
    assert info["factors"]["noise"] == ["none", "high", "low"] and set(info["levels"]) == {
        "none",
        "low",
        "high",
    }
    paths = NF.write_noise_report(out)
    recs = json.loads(json.dumps(NF.noise_records(SweepFolder(out).read_rows(), info)))
    pc = [r for r in recs if r["plugin"] == "point_cloud"]
    assert [r["noise"] for r in pc] == ["none", "high", "low"]
    assert [r["psnr_change"] for r in pc] == [None, -4.0, -2.0]
    assert paths["figure"].stat().st_size > 0 and "Quality against noise" in paths["report"].read_text()


def test_a_level_whose_model_changed_is_refused(base_dir: Path, tmp_path: Path) -> None:
    model = tmp_path / "mine.json"
    model.write_text(json.dumps({"preset": "low"}))
    out = tmp_path / "sw"
    NS.run_noise_sweep(
        sweep_of(str(model), ("point_cloud",)), base_dir, out, OPTIONS, executor=fake_executor([])
    )
    model.write_text(json.dumps({"preset": "low", "scale": 3}))
    with pytest.raises(InputError, match=r"noise level .*mine\.json.* ran here with other settings"):
        NS.run_noise_sweep(
            sweep_of(str(model), ("point_cloud",)), base_dir, out, OPTIONS, executor=fake_executor([])
        )


def test_an_interrupt_names_the_runs_of_every_level_left(base_dir: Path, tmp_path: Path) -> None:
    def stop(tasks: list[Task], *_: Any) -> Generator[tuple[Task, dict[str, Any]], None, None]:
        yield tasks[0], {"name": "point_cloud", "status": "ok", "psnr": 1.0}
        raise KeyboardInterrupt

    with pytest.raises(SweepInterrupted) as exc:
        NS.run_noise_sweep(sweep_of("none,high"), base_dir, tmp_path / "sw", OPTIONS, executor=stop)
    assert exc.value.left == [
        "noise=none__plugin=voxel_carving",
        "noise=high__plugin=point_cloud",
        "noise=high__plugin=voxel_carving",
    ]
    assert SweepFolder(tmp_path / "sw").finished_ids() == {"noise=none__plugin=point_cloud"}


def test_real_plugins_degrade_with_noise(base_dir: Path, tmp_path: Path) -> None:
    """point_cloud and voxel_carving built in their children on none and high."""
    res = NS.run_noise_sweep(sweep_of("none,high"), base_dir, tmp_path / "sw", OPTIONS, workers=2)
    info = SweepFolder(res.folder).read_info()
    recs = {(r["plugin"], r["noise"]): r for r in NF.noise_records(res.rows, info)}
    assert {r["status"] for r in recs.values()} == {"ok"}, [r["error"] for r in recs.values()]
    for plugin in PLUGINS:
        none, high = recs[(plugin, "none")], recs[(plugin, "high")]
        assert none["psnr"] is not None and none["fscore"] is not None and none["distance_mae"] is not None
        assert high["fscore"] < none["fscore"], plugin  # the noisy depth and poses cost geometry
    paths = NF.write_noise_report(res.folder)
    assert paths["figure"].stat().st_size > 0 and (res.folder / "noise.csv").read_text().count("\n") == 5


# ----------------------------------------------------------------------------- figure, CLI
def test_figure_leaves_failed_runs_out_and_says_when_nothing_was_measured(tmp_path: Path) -> None:
    info = {"factors": {"noise": ["none", "high"], "plugin": ["a"]}}
    rows = [
        {"factors": {"noise": "none", "plugin": "a"}, "status": "ok", "fscore": 0.8},
        {"factors": {"noise": "high", "plugin": "a"}, "status": "failed", "error": "boom"},
    ]
    recs = NF.noise_records(rows, info)
    assert [r["status"] for r in recs] == ["ok", "failed"] and recs[1]["fscore_change"] is None
    assert NF.figure_noise(recs, ["none", "high"], tmp_path / "f.png") is not None
    empty = [{**r, "fscore": None} for r in recs]
    assert NF.figure_noise(empty, ["none", "high"], tmp_path / "g.png") is None
    assert "boom" not in NF.noise_markdown(recs) and "| a | high | failed |" in NF.noise_markdown(recs)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--noise", "none,low"], "name the PLUGINs"),
        (["point_cloud", "--noise", "nope"], "unknown noise preset 'nope'"),
        (["point_cloud", "--noise", "low", "--grid", "voxel=1"], "leave out --grid"),
        (["nope", "--noise", "low"], "unknown plugin 'nope'"),
    ],
)
def test_cli_bad_noise_sweeps_exit_2(args: list[str], message: str, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        main, ["sweep", *args, "--captures", str(tmp_path), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_cli_refuses_a_base_it_cannot_render_again_and_writes_nothing(tmp_path: Path) -> None:
    from repbench.core.analytic import analytic_captures

    save_captures(analytic_captures("sphere", size=0.5, views=4, width=8, height=8, grid=4), tmp_path / "ana")
    args = [
        "sweep",
        "point_cloud",
        "--noise",
        "none,low",
        "--captures",
        str(tmp_path / "ana"),
        "--out",
        str(tmp_path / "o"),
    ]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and "needs a folder made by `repbench capture`" in res.output
    assert not (tmp_path / "o").exists()
