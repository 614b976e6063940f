"""`repbench capture`: size caps, bad OUT, progress, stale temporary folders, the cache lock."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.atomic import atomic_dir
from repbench.core.captures import CaptureSet
from repbench.datasets import cache
from repbench.datasets.formats import TRANSFORMS, remove_stale_temps, save_captures
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--size", "100000"], r"width=100000: image size must be an integer in 8\.\.4096 pixels \(--size\)"),
        (["--views", "100000"], r"views=100000: must be an integer in 1\.\.10000 \(--views\)"),
        (["--views", "10000", "--size", "4096"], r"167772160000 pixels in all is over the 134217728 limit"),
        (["--views", "0"], r"views=0"),
    ],
)
def test_sizes_beyond_the_caps_exit_2_before_any_work(tmp_path: Path, args: list[str], message: str) -> None:
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "cap"), *args])
    assert res.exit_code == 2, res.output
    assert re.search(message, res.output), res.output
    assert not (tmp_path / "cap").exists()


def test_out_under_a_file_exits_2(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    for out in (tmp_path / "f", tmp_path / "f" / "deeper" / "cap"):
        res = CliRunner().invoke(main, ["capture", str(out), "--views", "2", "--size", "8", "--force"])
        assert res.exit_code == 2, res.output
        assert "is a file" in res.output and "Traceback" not in res.output


def test_progress_reports_each_view_and_is_quiet_off_a_terminal(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    opts = CaptureOptions(views=3, width=8, height=8, gt_samples=200, gt_grid=4)
    generate_captures(opts, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "cap"), "--views", "3", "--size", "8"])
    assert res.exit_code == 0, res.output  # click >= 8.2 keeps stderr apart
    assert "render" not in res.stderr and "view/s" not in res.stderr


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temp_folders_of_killed_saves_are_cleaned(tmp_path: Path, box_captures: CaptureSet) -> None:
    dead = tmp_path / f".cap.{_dead_pid()}.abc123"
    live = tmp_path / f".cap.{os.getpid()}.def456"
    legacy_old = tmp_path / ".cap.zz9xq_"
    legacy_new = tmp_path / ".cap.aa1bb_"
    other = tmp_path / f".capture.{_dead_pid()}.abc"  # another folder's: not ours to remove
    for d in (dead, live, legacy_old, legacy_new, other):
        (d / "images").mkdir(parents=True)
    hour_ago = time.time() - 3600
    os.utime(legacy_old, (hour_ago, hour_ago))
    save_captures(box_captures, tmp_path / "cap")
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {"cap", live.name, legacy_new.name, other.name}
    assert remove_stale_temps(tmp_path / "cap") == []


def test_atomic_dir_names_its_temp_folder_with_the_pid(tmp_path: Path) -> None:
    with atomic_dir(tmp_path / "cap") as tmp:
        assert tmp.name.startswith(f".cap.{os.getpid()}.")


def test_killed_save_then_next_save_cleans_up(tmp_path: Path) -> None:
    # a child starts a save into tmp/cap and is killed with SIGKILL in the middle of it
    code = (
        "import os, signal, numpy as np\n"
        "from repbench.core.analytic import analytic_captures\n"
        "from repbench.datasets import formats\n"
        "cs = analytic_captures('box', views=4, width=8, height=8)\n"
        "real = np.save\n"
        "def die(*a, **k):\n"
        "    real(*a, **k); os.kill(os.getpid(), signal.SIGKILL)\n"
        "np.save = die\n"
        f"formats.save_captures(cs, {str(tmp_path / 'cap')!r})\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], check=False)
    assert proc.returncode == -9
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".cap.")]
    assert len(leftovers) == 1 and not (tmp_path / "cap").exists()
    from repbench.core.analytic import analytic_captures

    save_captures(analytic_captures("box", views=4, width=8, height=8), tmp_path / "cap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]


def test_two_processes_share_one_cache_generation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, box_captures: CaptureSet
) -> None:
    monkeypatch.setenv("REPBENCH_CACHE", str(tmp_path))
    calls: list[int] = []

    def slow_generate(opts: Any, **kwargs: Any) -> CaptureSet:  # kwargs: the render workers
        calls.append(1)
        time.sleep(0.5)  # widens the window in which an unlocked second caller would also start
        return box_captures

    import repbench.datasets.pybullet_capture as pc

    monkeypatch.setattr(pc, "generate_captures", slow_generate)
    out: list[Path] = []
    threads = [
        threading.Thread(target=lambda: out.append(cache.cached_capture_dir(views=4))) for _ in range(2)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    assert len(out) == 2 and out[0] == out[1] and (out[0] / TRANSFORMS).is_file()


def test_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    # a new pty is 0 columns wide, in which tqdm draws an empty bar; a terminal has a size
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    chunks: list[bytes] = []

    def drain() -> None:  # read while the child writes: a pty drops what is left at close
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain)
    reader.start()
    code = "import sys; from repbench.cli.main import main; sys.exit(main())"
    args = ["capture", str(tmp_path / "cap"), "--views", "3", "--size", "8"]
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], stderr=slave, stdout=subprocess.PIPE, timeout=120, check=False
    )
    os.close(slave)
    reader.join(timeout=10)
    os.close(master)
    assert proc.returncode == 0
    err = b"".join(chunks).decode(errors="replace")
    assert "render" in err and "3/3" in err, err


def test_two_real_processes_generate_the_cache_once(tmp_path: Path) -> None:
    # each child replaces the generator by a slow fake that logs its call, then asks the cache
    code = (
        "import sys, time\n"
        "from repbench.core.analytic import analytic_captures\n"
        "import repbench.datasets.pybullet_capture as pc\n"
        "from repbench.datasets import cache\n"
        "def fake(opts, **kwargs):\n"
        f"    open({str(tmp_path / 'calls.log')!r}, 'a').write('x')\n"
        "    time.sleep(1.0)\n"
        "    return analytic_captures('box', views=4, width=8, height=8)\n"
        "pc.generate_captures = fake\n"
        "print(cache.cached_capture_dir(views=4))\n"
    )
    env = {**os.environ, "REPBENCH_CACHE": str(tmp_path / "cache")}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert [p.returncode for p in procs] == [0, 0]
    assert outs[0] == outs[1] and (Path(outs[0]) / TRANSFORMS).is_file()
    assert (tmp_path / "calls.log").read_text() == "x"
