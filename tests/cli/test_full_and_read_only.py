"""A full or read-only filesystem: `capture` and `sweep` say where they cannot write and exit 2,
with no half-written capture folder. On a small tmpfs the test mounts itself (skipped, with
the reason, where it cannot mount one)."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.captures import CaptureSet
from repbench.datasets.formats import save_captures


@pytest.fixture
def tiny_capture_dir(tmp_path: Path, box_captures: CaptureSet) -> Path:
    return save_captures(box_captures, tmp_path / "capture")


def _mount(where: Path, *options: str) -> None:
    where.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", ",".join(("size=1m", *options)), "tmpfs", str(where)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or done.returncode})")


@pytest.fixture
def full(tmp_path: Path) -> Iterator[Path]:
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    where = tmp_path / "full"
    _mount(where)
    try:
        (where / "fill").write_bytes(bytes(1000 * 1024))  # 24 KiB left
        yield where
    finally:
        subprocess.run(["umount", str(where)], check=False)


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    where = tmp_path / "ro"
    _mount(where, "ro")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], check=False)


def test_capture_into_a_full_filesystem(full: Path) -> None:
    out = full / "cap"
    res = CliRunner().invoke(main, ["capture", str(out), "--views", "6", "--size", "40x30"])
    assert res.exit_code == 2, res.output
    assert "No space left on device" in res.output and "nothing was written" in res.output
    assert sorted(p.name for p in full.iterdir()) == ["fill"]  # no folder, temp or lock left


def test_capture_into_a_read_only_filesystem(read_only: Path) -> None:
    res = CliRunner().invoke(main, ["capture", str(read_only / "cap"), "--views", "2", "--size", "8"])
    assert res.exit_code == 2, res.output
    assert "cannot write a capture folder there (Read-only file system)" in res.output


def test_sweep_out_on_a_read_only_filesystem(read_only: Path, tiny_capture_dir: Path) -> None:
    args = ["sweep", "point_cloud", "--grid", "voxel_fraction=0.01,0.02", "--captures", str(tiny_capture_dir)]
    res = CliRunner().invoke(main, [*args, "--out", str(read_only / "sw")])
    assert res.exit_code == 2, res.output
    assert "cannot write the sweep folder (Read-only file system)" in res.output


def test_sweep_into_a_full_filesystem_names_the_file(full: Path, tiny_capture_dir: Path) -> None:
    args = ["sweep", "point_cloud", "--grid", "voxel_fraction=0.01,0.02", "--captures", str(tiny_capture_dir)]
    res = CliRunner().invoke(main, [*args, "--out", str(full / "sw")])
    assert res.exit_code == 2, res.output
    assert "No space left on device" in res.output and str(full / "sw") in res.output
    assert "Traceback" not in res.output
