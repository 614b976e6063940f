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
