"""`bench.sweeps.capture_pack`: a folder as checksummed bytes and back, nothing written outside the target."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.sweeps.capture_pack import pack_folder, safe_target, unpack
from repbench.core.errors import InputError


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    root = tmp_path / "captures"
    (root / "images").mkdir(parents=True)
    (root / "transforms.json").write_text('{"frames": []}')
    (root / "images" / "a.png").write_bytes(bytes(range(256)))
    (root / ".lock").write_text("")  # hidden: a lock file is not data
    (root / "images" / ".a.tmp.png").write_text("half")
    return root


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_folder_round_trips_without_its_hidden_files(folder: Path, tmp_path: Path) -> None:
    pack = pack_folder(folder)
    assert sorted(pack["files"]) == ["images/a.png", "transforms.json"]
    assert pack["bytes"] == 256 + len('{"frames": []}')
    assert pack["sha256"]["images/a.png"] == hashlib.sha256(bytes(range(256))).hexdigest()
    out = unpack(pack, tmp_path / "out")
    assert out == tmp_path / "out"
    assert _tree(out) == {k: v for k, v in _tree(folder).items() if not Path(k).name.startswith(".")}


def test_a_single_file_round_trips_under_its_name(tmp_path: Path) -> None:
    src = tmp_path / "tiny_nerf_data.npz"
    src.write_bytes(b"npz bytes")
    out = unpack(pack_folder(src), tmp_path / "node")
    assert out == tmp_path / "node" / "tiny_nerf_data.npz" and out.read_bytes() == b"npz bytes"


def test_an_empty_folder_packs_to_nothing(tmp_path: Path) -> None:
    (tmp_path / "run").mkdir()
    pack = pack_folder(tmp_path / "run")
    assert pack["files"] == {} and pack["bytes"] == 0
    assert unpack(pack, tmp_path / "dest").is_dir()


def test_the_size_cap_names_the_folder(folder: Path) -> None:
    with pytest.raises(InputError, match=r"captures: more than 100 bytes to pack"):
        pack_folder(folder, max_bytes=100)


def test_a_link_out_of_the_folder_is_refused(folder: Path, tmp_path: Path) -> None:
    (tmp_path / "secret").write_text("x")
    os.symlink(tmp_path / "secret", folder / "images" / "b.png")
    with pytest.raises(InputError, match=r"b.png: a link out of"):
        pack_folder(folder)


def test_a_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope: no such file or folder"):
        pack_folder(tmp_path / "nope")


@pytest.mark.parametrize(
    "rel", ["../evil", "/etc/passwd", "a/../../evil", "a//b", "./a", "a\\..\\b", "", "a/./b"]
)
def test_paths_that_leave_the_target_are_refused(rel: str, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"pack path"):
        safe_target(tmp_path, rel)


def test_a_link_inside_the_target_cannot_lead_out(tmp_path: Path) -> None:
    dest = tmp_path / "dest"
    dest.mkdir()
    os.symlink(tmp_path, dest / "up")
    with pytest.raises(InputError, match=r"leaves"):
        safe_target(dest, "up/evil")


def _damaged(pack: dict[str, Any], how: str) -> dict[str, Any]:
    pack = {**pack, "files": dict(pack["files"]), "sha256": dict(pack["sha256"])}
    if how == "bytes":
        pack["files"]["images/a.png"] = b"other"
    elif how == "path":
        pack["files"]["../evil"] = b"x"
        pack["sha256"]["../evil"] = hashlib.sha256(b"x").hexdigest()
        pack["bytes"] += 1
    elif how == "total":
        pack["bytes"] += 1
    elif how == "digest":
        del pack["sha256"]["transforms.json"]
    elif how == "format":
        pack["format"] = 99
    return pack


@pytest.mark.parametrize(
    ("how", "message"),
    [
        ("bytes", r"images/a.png: sha256 does not match"),
        ("path", r"pack path '../evil'"),
        ("total", r"the pack says"),
        ("digest", r"do not match one to one"),
        ("format", r"not a capture pack of format 1"),
    ],
)
def test_a_damaged_pack_writes_nothing(folder: Path, tmp_path: Path, how: str, message: str) -> None:
    dest = tmp_path / "dest"
    with pytest.raises(InputError, match=message):
        unpack(_damaged(pack_folder(folder), how), dest)
    assert not dest.exists()
    assert not (tmp_path / "evil").exists()
