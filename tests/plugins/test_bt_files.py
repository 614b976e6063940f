"""Hostile .bt and .ot files: refused with InputError before OctoMap's reader, never a crash (issue 10).

Loads of crafted files run in a child process (`loadcheck`), so a SIGSEGV is a failed test
with the file named, not a dead pytest.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from loadcheck import load_in_child

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins._bt import check_tree, parse_header, validate_bt, validate_ot
from repbench.plugins.octree import Octree


@pytest.fixture(scope="module")
def bt_bytes(sphere_captures: CaptureSet) -> bytes:
    """A plain OcTree .bt (what ROS and octovis exchange) of one view's depth."""
    import octomap

    tree = octomap.OcTree(0.1)
    cam = sphere_captures.cameras[0]
    pts, _ = cam.unproject(sphere_captures.depth[0])
    tree.insertPointCloud(pts, cam.origin, -1.0, True, False)
    return bytes(tree.writeBinary())


def _header_of(data: bytes) -> bytes:
    return data[: parse_header(data, "x").data_offset]


def test_our_file_validates(bt_bytes: bytes) -> None:
    header = validate_bt(bt_bytes, "map.bt")
    assert header.tree_id == "OcTree" and header.resolution == pytest.approx(0.1)
    assert header.size > 1 and header.data_offset < len(bt_bytes)


def test_walk_counts_nodes_exactly() -> None:
    # root: child 0 inner, child 1 occupied leaf; child 0: child 7 free leaf -> 4 nodes
    root = (0b11 | (0b10 << 2)).to_bytes(2, "little")
    inner = (0b01 << 14).to_bytes(2, "little")
    head = b"# Octomap OcTree binary file\nid OcTree\nsize 4\nres 0.5\ndata\n"
    validate_bt(head + root + inner, "t.bt")
    with pytest.raises(InputError, match="3 nodes"):  # child 0 turns out to have no children
        check_tree(head + root + b"\x00\x00", parse_header(head, "t"), "t")
    with pytest.raises(InputError, match="says 5"):
        validate_bt(head.replace(b"size 4", b"size 5") + root + inner, "t.bt")
    with pytest.raises(InputError, match="after its tree"):
        validate_bt(head + root + inner + b"\x00", "t.bt")


def test_depth_bound() -> None:
    # a chain of inner nodes as deep as 16 levels: the 16th inner node is one too many
    head = b"# Octomap OcTree binary file\nid OcTree\nsize 17\nres 0.5\ndata\n"
    chain = b"\x03\x00" * 15 + b"\x02\x00"  # 15 inner levels, then an occupied leaf at depth 16
    validate_bt(head + chain, "deep.bt")
    with pytest.raises(InputError, match="deeper"):
        validate_bt(head.replace(b"size 17", b"size 18") + b"\x03\x00" * 16 + b"\x02\x00", "deep.bt")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (b"res ", b"res -", "res"),
        (b"res ", b"res nan", "res"),
        (b"id OcTree", b"id ColorOcTree", "id"),
        (b"size ", b"size -", "size"),
    ],
)
def test_header_fields_refused(bt_bytes: bytes, old: bytes, new: bytes, match: str) -> None:
    with pytest.raises(InputError, match=match):
        validate_bt(bt_bytes.replace(old, new, 1), "m.bt")


def test_no_data_line() -> None:
    with pytest.raises(InputError, match="data"):
        validate_bt(b"# Octomap OcTree binary file\nid OcTree\n" + b"x" * 5000, "m.bt")


def test_hostile_files_refused_in_child(bt_bytes: bytes, tmp_path: Path) -> None:
    head = _header_of(bt_bytes)
    rng = np.random.default_rng(0)
    body = bt_bytes[len(head) :]
    cases = {
        "ff.bt": head + b"\xff" * 200_000,  # the SIGSEGV
        "ff_bigsize.bt": head.replace(b"size ", b"size 9") + b"\xff" * 200_000,
        "half.bt": bt_bytes[: len(head) + len(body) // 2],
        "one_byte.bt": bt_bytes[: len(head) + 1],
        "no_tree.bt": head,
        "garbage.bt": head + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
    }
    paths = []
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        paths.append(tmp_path / name)
    good = tmp_path / "good.bt"
    good.write_bytes(bt_bytes)
    out = load_in_child("octree", [*paths, good])
    for o in out[:-1]:
        assert o.status == "input_error", (o.path.name, o.status, o.message)
        assert o.path.name in o.message
    assert out[-1].status == "ok", out[-1]


def test_load_refuses_ff_in_process(bt_bytes: bytes, tmp_path: Path) -> None:
    # the validator runs before OctoMap: safe to call here (without it this test would crash)
    path = tmp_path / "ff.bt"
    path.write_bytes(_header_of(bt_bytes) + b"\xff" * 200_000)
    with pytest.raises(InputError, match=r"ff\.bt"):
        Octree.load(path)


@pytest.fixture(scope="module")
def ot_bytes(sphere_captures: CaptureSet) -> bytes:
    rep = Octree(Octree.Params(resolution=0.1))
    rep.build(sphere_captures)
    return rep._file


def test_ot_validates_and_hostile_ot_refused(ot_bytes: bytes, tmp_path: Path) -> None:
    header = validate_ot(ot_bytes, "map.ot")
    assert header.tree_id == "ColorOcTree" and len(ot_bytes) - header.data_offset == 8 * header.size
    head = ot_bytes[: header.data_offset]
    n = header.size
    cases = {
        "ff.ot": head + b"\xff" * (8 * n),  # every node claims 8 children
        "short.ot": ot_bytes[:-8],
        "big.ot": head.replace(b"size %d" % n, b"size %d" % (n + 1)) + ot_bytes[len(head) :] + bytes(8),
        "garbage.ot": head + np.random.default_rng(1).integers(0, 256, 8 * n, dtype=np.uint8).tobytes(),
    }
    for name, data in cases.items():
        with pytest.raises(InputError, match=re.escape(name)):
            validate_ot(data, name)
    paths = []
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        paths.append(tmp_path / name)
    good = tmp_path / "good.ot"
    good.write_bytes(ot_bytes)
    out = load_in_child("octree", [*paths, good])
    assert [o.status for o in out] == ["input_error"] * len(cases) + ["ok"], out


def test_far_apart_leaves_refused_before_indexing(tmp_path: Path) -> None:
    # two occupied 1 cm leaves 600 m apart: a dense index of them would be 60000^3 cells
    import octomap

    tree = octomap.OcTree(0.01)
    for x in (-300.0, 300.0):
        tree.updateNode(np.array([x, x, x]), True)
    tree.updateInnerOccupancy()
    path = tmp_path / "far.bt"
    path.write_bytes(bytes(tree.writeBinary()))
    out = load_in_child("octree", [path])
    assert out[0].status == "input_error" and "cells" in out[0].message, out[0]
