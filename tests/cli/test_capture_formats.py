"""`repbench capture --format` writes the sequence layouts; `repbench run` reads them, and
refuses a bad one with exit 2, naming the file and line, before anything is written."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.analytic import analytic_captures
from repbench.datasets.formats import WRITERS, detect_format, load_captures


def test_capture_writes_each_sequence_layout(tmp_path: Path) -> None:
    for fmt in ("tum", "replica", "scannet"):
        out = tmp_path / fmt
        args = ["capture", str(out), "--format", fmt, "--views", "10", "--size", "32x24", "--path", "orbit"]
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
        assert f"format: {fmt}" in res.output and "ground_truth" not in res.output
        assert detect_format(out) == fmt
        c = load_captures(out)
        assert c.image_size == (24, 32) and c.metadata["has_masks"] is False
        # the views off the orbit stay held out: the split file keeps them
        assert c.extrapolation.size == 1 and c.test.size == 1


def test_run_on_a_bad_sequence_exits_2_naming_the_line_and_writes_nothing(tmp_path: Path) -> None:
    cap = WRITERS["tum"](analytic_captures("box", views=4, width=32, height=24), tmp_path / "tum")
    gt = cap / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    words = lines[3].split()
    words[4:8] = ["0", "0", "0.5", "0.5"]  # a quaternion of norm 0.707
    lines[3] = " ".join(words)
    gt.write_text("\n".join(lines) + "\n")
    run_dir = tmp_path / "run"
    res = CliRunner().invoke(
        main, ["run", "--captures", str(cap), "--plugin", "point_cloud", "--out", str(run_dir)]
    )
    assert res.exit_code == 2, res.output
    assert f"{gt}:4: quaternion" in res.output and "not a unit quaternion" in res.output
    assert not run_dir.exists()


def test_run_takes_a_forced_format_and_a_split_file_to_every_child(tmp_path: Path) -> None:
    import json

    cap = WRITERS["replica"](analytic_captures("box", views=6, width=32, height=24), tmp_path / "replica")
    res = CliRunner().invoke(
        main,
        [
            "run",
            "--captures",
            str(cap),
            "--format",
            "tum",
            "--plugin",
            "point_cloud",
            "--out",
            str(tmp_path / "r1"),
        ],
    )
    assert res.exit_code == 2 and "rgb.txt: missing" in res.output and not (tmp_path / "r1").exists()
    split = tmp_path / "split.json"
    (cap / "repbench_split.json").unlink()  # without it every k-th frame: 1 of 6 held out
    names = ["results/frame000001.jpg", "results/frame000002.jpg", "results/frame000004.jpg"]
    split.write_text(json.dumps({"test": names}))
    run_dir = tmp_path / "r2"
    res = CliRunner().invoke(
        main,
        [
            "run",
            "--captures",
            str(cap),
            "--split",
            str(split),
            "--plugin",
            "point_cloud",
            "--out",
            str(run_dir),
        ],
    )
    assert res.exit_code == 0, res.output
    info = json.loads((run_dir / "run.json").read_text())
    assert info["captures"]["test"] == [1, 2, 4] and info["captures"]["metadata"]["split"]["file"] == str(
        split
    )
    row = json.loads(next((run_dir / "results").glob("point_cloud*.json")).read_text())
    assert row["test_views"] == 3  # the child read the same split
    # the held-out depth is scored; the geometry, without ground truth, says it is not available
    assert row["depth_views"] == 3 and 0 < row["depth_coverage"] <= 1 and row["depth_abs_rel"] >= 0
    report = (run_dir / "report.md").read_text()
    assert "**geometry**: not available" in report and "### Held-out depth" in report
    assert report.count("Not available: the capture carries no ground-truth geometry") == 2


def test_a_grid_sweep_reads_a_sequence_with_its_split_and_the_others_refuse_it(tmp_path: Path) -> None:
    import json

    cap = WRITERS["replica"](analytic_captures("box", views=6, width=32, height=24), tmp_path / "replica")
    (cap / "repbench_split.json").unlink()
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"test": ["results/frame000001.jpg", "results/frame000004.jpg"]}))
    base = ["sweep", "point_cloud", "--captures", str(cap), "--profile", "smoke"]
    grid = ["--grid", "voxel_size=0.02,0.04"]
    bad = CliRunner().invoke(main, [*base, *grid, "--format", "tum", "--out", str(tmp_path / "s0")])
    assert bad.exit_code == 2 and "rgb.txt: missing" in bad.output and not (tmp_path / "s0").exists()
    out = tmp_path / "s1"
    res = CliRunner().invoke(main, [*base, *grid, "--split", str(split), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    rows = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert {r["test_views"] for r in rows} == {2}  # the split file's two held-out frames
    for kind in (["--noise", "none,low"], ["--scaling", "--scaling-views", "3,6"]):
        res = CliRunner().invoke(main, [*base, *kind, "--split", str(split), "--out", str(tmp_path / "s2")])
        assert res.exit_code == 2 and "--format and --split are for a grid sweep" in res.output
        assert not (tmp_path / "s2").exists()


def test_a_changed_split_file_changes_the_sweep_key(tmp_path: Path) -> None:
    from repbench.bench.harness.job import MeasureOptions
    from repbench.bench.sweeps.grid import config_key, config_of, make_spec
    from repbench.core.registry import load_registry

    cap = WRITERS["replica"](analytic_captures("box", views=6, width=32, height=24), tmp_path / "replica")
    split = tmp_path / "split.json"
    spec = make_spec(load_registry().get("point_cloud"), {"voxel_size": ["0.02"]}, {}, "smoke")
    keys = []
    for text in ('{"test": [1]}', '{"test": [2]}'):
        split.write_text(text)
        options = MeasureOptions.for_profile("smoke", None, capture_split=str(split))
        keys.append(config_key(config_of(spec, cap, options)))
    assert keys[0] != keys[1]
