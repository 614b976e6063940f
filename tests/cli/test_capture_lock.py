"""One writer per capture folder, and one Ctrl-C rule: a second `repbench capture OUT` while
another is writing OUT stops at once (exit 2, naming the other's pid); an interrupted capture
exits 130 like run and sweep, with nothing written."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.datasets.formats import output_lock


def test_a_second_capture_into_the_same_folder_stops(tmp_path: Path) -> None:
    out = tmp_path / "cap"
    with output_lock(out):  # as a first capture, still rendering, holds it
        res = CliRunner().invoke(main, ["capture", str(out), "--views", "2", "--size", "8"])
    assert res.exit_code == 2, res.output
    assert f"another repbench capture (pid {os.getpid()}) is writing this folder" in res.output
    assert not out.exists()
    assert not (tmp_path / ".cap.lock").exists()  # the holder removed it


def test_the_lock_is_free_again_after_a_capture(tmp_path: Path) -> None:
    out = tmp_path / "cap"
    with output_lock(out):
        pass
    with output_lock(out):  # not held: a finished (or killed) writer leaves it free
        pass


def test_ctrl_c_during_a_capture_exits_130_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import repbench.datasets.pybullet_capture as pc

    def interrupted(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(pc, "generate_captures", interrupted)
    out = tmp_path / "cap"
    res = CliRunner().invoke(main, ["capture", str(out), "--views", "2", "--size", "8"])
    assert res.exit_code == 130, res.output
    assert "interrupted: nothing was written" in res.output
    assert not out.exists() and not (tmp_path / ".cap.lock").exists()
