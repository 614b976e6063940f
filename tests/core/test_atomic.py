"""Atomic writes: all or nothing, and ordinary permissions."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from repbench.core.atomic import atomic_dir, atomic_path, write_bytes, write_json, write_text


def test_write_json_is_strict_and_world_readable(tmp_path: Path) -> None:
    path = write_json(tmp_path / "r.json", {"a": float("nan"), "b": [float("inf"), 1.0]})
    assert json.loads(path.read_text()) == {"a": None, "b": [None, 1.0]}
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "map.ply"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        assert tmp.suffix == ".ply" and tmp.parent == tmp_path
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert path.read_text() == "old" and sorted(tmp_path.iterdir()) == [path]


def test_atomic_dir_replaces_only_when_complete(tmp_path: Path) -> None:
    out = tmp_path / "cap"
    with atomic_dir(out) as tmp:
        (tmp / "a").write_text("1")
    assert (out / "a").read_text() == "1"
    with pytest.raises(RuntimeError), atomic_dir(out) as tmp:
        (tmp / "b").write_text("2")
        raise RuntimeError("crash")
    assert sorted(p.name for p in out.iterdir()) == ["a"] and sorted(tmp_path.iterdir()) == [out]


def _fail_replace(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, str]]:
    """Make every os.replace fail, as a full disk or a crash before the rename would."""
    calls: list[tuple[str, str]] = []

    def broken(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        calls.append((os.fspath(src), os.fspath(dst)))
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    return calls


@pytest.mark.parametrize(
    ("name", "write", "new"),
    [
        ("map.bin", lambda p: write_bytes(p, b"new bytes"), b"new bytes"),
        ("notes.txt", lambda p: write_text(p, "new text"), b"new text"),
        ("result.json", lambda p: write_json(p, {"new": 1}), b'{\n  "new": 1\n}\n'),
    ],
)
def test_helpers_keep_the_old_file_when_the_rename_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, write: Any, new: bytes
) -> None:
    path = tmp_path / name
    path.write_bytes(b"old")
    calls = _fail_replace(monkeypatch)
    with pytest.raises(OSError, match="No space left"):
        write(path)
    assert path.read_bytes() == b"old"
    assert sorted(tmp_path.iterdir()) == [path], "no temporary file may be left"
    # the helper went through a temporary beside the target, not the target itself
    assert len(calls) == 1 and calls[0][1] == str(path) and Path(calls[0][0]).parent == tmp_path
    monkeypatch.undo()
    write(path)
    assert path.read_bytes() == new and sorted(tmp_path.iterdir()) == [path]


def test_helpers_leave_nothing_when_the_target_is_new(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _fail_replace(monkeypatch)
    with pytest.raises(OSError):
        write_json(tmp_path / "r.json", [1, 2])
    assert list(tmp_path.iterdir()) == []


def test_write_bytes_syncs_the_data_before_the_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # without fsync, a power cut after the rename can leave an empty file under the new name
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync")
        real_fsync(fd)

    def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        events.append("replace")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_bytes(tmp_path / "a.bin", b"x" * 10)
    assert events[:2] == ["fsync", "replace"]


def test_file_in_the_way_names_the_first_non_folder(tmp_path: Path) -> None:
    from repbench.core.atomic import file_in_the_way

    blocker = tmp_path / "f"
    blocker.write_text("x")
    dangling = tmp_path / "link"
    dangling.symlink_to(tmp_path / "nowhere")
    assert file_in_the_way(tmp_path / "new" / "deeper") is None
    assert file_in_the_way(tmp_path) is None
    assert file_in_the_way(blocker) == blocker
    assert file_in_the_way(blocker / "a" / "b") == blocker
    assert file_in_the_way(dangling / "a") == dangling
