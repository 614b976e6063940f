"""Captures rendered by worker processes: the same bytes as one process's, whatever the count."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.datasets.formats import save_captures
from repbench.datasets.parallel_render import PARALLEL_MIN_PIXELS, default_workers
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

# non-square, few views, a small ground truth: the render is what is compared
TINY = CaptureOptions(views=7, width=40, height=30, gt_grid=8, gt_samples=500)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*")) if f.is_file()}


def _assert_same_files(a: Path, b: Path) -> None:
    fa, fb = _files(a), _files(b)
    assert sorted(fa) == sorted(fb)
    differ = [name for name in fa if fa[name] != fb[name]]
    assert not differ, differ


@pytest.mark.parametrize(
    "opts",
    [TINY, CaptureOptions(scene="tabletop", views=5, width=36, height=28, gt_grid=8, gt_samples=500)],
    ids=["r2d2", "tabletop"],
)
def test_workers_give_the_serial_files(tmp_path: Path, opts: CaptureOptions) -> None:
    """Two workers (more chunks than workers, so each renders several) against one process."""
    seen: list[tuple[int, int]] = []
    save_captures(generate_captures(opts, workers=1), tmp_path / "serial")
    parallel = generate_captures(opts, progress=lambda d, t: seen.append((d, t)), workers=2)
    save_captures(parallel, tmp_path / "parallel")
    _assert_same_files(tmp_path / "serial", tmp_path / "parallel")
    assert seen == [(i + 1, opts.views) for i in range(opts.views)]  # every view, in order


def test_cli_workers_option(tmp_path: Path) -> None:
    args = ["--views", "4", "--size", "24x16"]
    for name, workers in (("one", "1"), ("two", "2")):
        res = CliRunner().invoke(main, ["capture", str(tmp_path / name), *args, "--workers", workers])
        assert res.exit_code == 0, res.output
    _assert_same_files(tmp_path / "one", tmp_path / "two")
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "zero"), *args, "--workers", "0"])
    assert res.exit_code == 2 and "--workers" in res.output, res.output


def test_small_captures_render_in_this_process() -> None:
    assert default_workers(PARALLEL_MIN_PIXELS - 1) == 1
    assert default_workers(PARALLEL_MIN_PIXELS) == len(os.sched_getaffinity(0))
