"""`repbench capture` options out of any meaningful range exit 2 before anything is rendered,
naming the option (a digit that int() refuses, a negative seed, a height of 1e308, an edge
width of 1e12 pixels)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from repbench.cli.main import main


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--size", "²"], r"--size.*expected N or WxH"),
        (["--size", "3x²"], r"--size.*expected N or WxH"),
        (["--seed", "-1"], r"seed=-1: must be an integer in 0\.\.2\^32-1"),
        (
            ["--path", "mobile", "--camera-height", "1e308"],
            r"camera_height=1e\+308: must be a finite height within 1000 m",
        ),
        (["--noise", "kinect:edge_width=1e12"], r"edge_width=1000000000000: must be at most 4096 pixels"),
        (["--noise", "kinect:axial_base=1e30"], r"axial_base=1e\+30: must be at most 1e\+06"),
    ],
)
def test_absurd_capture_options_exit_2_before_rendering(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "cap"
    res = CliRunner().invoke(main, ["capture", str(out), "--views", "2", "--size", "8", *args])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    import re

    assert re.search(message, res.output), res.output
    assert not out.exists()
