"""Capture folders that are well-formed files but meaningless input: refused at load, by name."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from PIL import Image

from repbench.cli.main import main
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats import load_captures, save_captures
from repbench.datasets.safe_read import read_json, read_npy


@pytest.fixture
def saved(tmp_path: Path, box_captures: CaptureSet) -> Path:
    return save_captures(box_captures, tmp_path / "cap")


def _edit(folder: Path, fn: Callable[[dict[str, Any]], Any]) -> None:
    path = folder / "transforms.json"
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _pose(scale: float = 1.0, det: float = 1.0) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3] *= scale
    m[2, 2] *= det
    m[:3, 3] = [0, 0, 3]
    return m.tolist()


def _rotated(deg: float) -> list[list[float]]:
    m = np.eye(4)
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    m[:2, :2] = [[c, -s], [s, c]]
    return m.tolist()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["frames"][0].update(transform_matrix=np.zeros((4, 4)).tolist()),
            r"frames\[0\]: transform_matrix",
        ),
        (
            lambda d: d["frames"][1].update(transform_matrix=_pose(scale=1000.0)),
            r"frames\[1\]: .*not orthonormal",
        ),
        (lambda d: d["frames"][2].update(transform_matrix=_pose(det=-1.0)), r"frames\[2\]: .*determinant -1"),
        (lambda d: d["frames"][0].update(transform_matrix=_pose(scale=1.001)), r"not orthonormal"),
        (lambda d: d.update(w=32.5), r"transforms\.json: w: input should be a valid integer \(got 32\.5\)"),
        (lambda d: d.update(h="32"), r"transforms\.json: h: input should be a valid integer \(got '32'\)"),
        (lambda d: d["repbench"].update(test=d["repbench"]["train"][:1]), r"train and test splits share"),
        (
            lambda d: (
                d["repbench"].pop("train"),
                d["repbench"].pop("test"),
                d.update(val_filenames=d["train_filenames"][:2]),
            ),
            r"train and val splits share",
        ),
        (
            lambda d: d["repbench"].update(background="white"),
            r"repbench\.background: input should be a valid list \(got 'white'\)",
        ),
        (
            lambda d: d["repbench"].update(background=[2, 0, 0]),
            r"repbench\.background\[0\]: input should be less than or equal to 1 \(got 2\)",
        ),
        (
            lambda d: d["repbench"].update(metadata=[1, 2]),
            r"repbench\.metadata: input should be a valid dictionary",
        ),
        (lambda d: d["repbench"].update(train=[0, 0, 1]), r"repbench\.train lists a view more than once"),
        (
            lambda d: d["repbench"].update(train=["0"]),
            r"repbench\.train\[0\]: input should be a valid integer \(got '0'\)",
        ),
        (
            lambda d: d.update(frames=[d["frames"][0]] * 10001),
            r"frames: list should have at most 10000 items .*\(got a list of 10001 items\)",
        ),
        (lambda d: d.update(w=5000), r"w: input should be less than or equal to 4096 \(got 5000\)"),
    ],
)
def test_meaningless_transforms_are_refused(saved: Path, edit: Any, message: str) -> None:
    _edit(saved, edit)
    with pytest.raises(CaptureError, match=message) as info:
        load_captures(saved)
    assert "transforms.json" in str(info.value)


def test_a_slightly_rounded_rotation_is_accepted(saved: Path) -> None:
    m = np.round(np.asarray(_rotated(30.0)), 6)  # 6 digits, as a hand-written file has them
    _edit(saved, lambda d: d["frames"][0].update(transform_matrix=m.tolist()))
    assert load_captures(saved).cameras[0].c2w[0, 0] == m[0, 0]


@pytest.mark.parametrize(
    ("array", "message"),
    [
        (np.zeros((32, 32), np.complex64), r"dtype complex64 is not allowed"),
        (np.full((32, 32), "a"), r"dtype <U1 is not allowed"),
        (np.zeros((32, 31), np.float32), r"shape \(32, 31\), expected \(32, 32\)"),
        (np.zeros((32, 32, 1), np.float32), r"expected 2 dimensions"),
    ],
)
def test_bad_depth_arrays_are_refused(saved: Path, array: np.ndarray, message: str) -> None:
    np.save(saved / "depth" / "frame_00003.npy", array)
    with pytest.raises(CaptureError, match=r"frames\[3\]\.repbench\.depth_path: .*" + message):
        load_captures(saved)


def test_a_grey_image_says_what_is_wrong(saved: Path) -> None:
    Image.new("L", (32, 32)).save(saved / "images" / "frame_00004.png")
    with pytest.raises(
        CaptureError, match=r"frame_00004\.png has 1 channel\(s\) \(mode L\), expected 3 or 4"
    ):
        load_captures(saved)


def _gt(folder: Path) -> Path:
    return folder / "ground_truth"


def _occupancy(folder: Path, occ: np.ndarray, voxel: float = 0.1) -> None:
    np.savez_compressed(
        _gt(folder) / "occupancy.npz", occupancy=occ, origin=np.zeros(3), voxel=np.float64(voxel)
    )


def _mesh(folder: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    (_gt(folder) / "mesh.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))


TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda f: _occupancy(f, np.ones((1, 1, 1), bool)), r"occupancy grid \(1, 1, 1\) needs at least 2"),
        (lambda f: _occupancy(f, np.ones((4, 4, 4), bool), voxel=0.0), r"voxel must be a finite length > 0"),
        (
            lambda f: np.save(_gt(f) / "surface_points.npy", np.zeros((0, 3), np.float32)),
            r"no surface points",
        ),
        (
            lambda f: np.save(_gt(f) / "visible_points.npy", np.full((5, 3), np.nan, np.float32)),
            r"must be finite",
        ),
        (
            lambda f: _mesh(f, np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])),
            r"vertices must be finite",
        ),
        (lambda f: _mesh(f, TRI, np.array([[0, 1, 7]])), r"face indices must be in 0\.\.2"),
        (lambda f: _mesh(f, TRI, np.zeros((0, 3), np.int64)), r"mesh has no (vertices|triangles)"),
    ],
)
def test_bad_ground_truth_is_refused(saved: Path, damage: Any, message: str) -> None:
    damage(saved)
    with pytest.raises(CaptureError, match=message):
        load_captures(saved)


def test_npy_header_is_checked_before_allocating(tmp_path: Path) -> None:
    # a 128-byte header that claims 100000 x 100000 float32 (37 GiB), followed by nothing
    path = tmp_path / "huge.npy"
    with path.open("wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<f4", "fortran_order": False, "shape": (100000, 100000)}
        )
    with pytest.raises(CaptureError, match=r"would need 40000000000 bytes"):
        read_npy(path, ndim=2)
    with pytest.raises(CaptureError, match=r"expected \(32, 32\)"):
        read_npy(path, ndim=2, expect=(32, 32))
    with path.open("wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (100, 100)})
    with pytest.raises(CaptureError, match=r"40000 bytes\) but the file holds 0"):
        read_npy(path, ndim=2)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe\x00\x01binary", r"not UTF-8 text"),
        (b"[" * 100_000 + b"]" * 100_000, r"nested too deeply|not valid JSON"),
        (b'{"a": 1', r"not valid JSON"),
    ],
)
def test_bounded_json(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "transforms.json"
    path.write_bytes(content)
    with pytest.raises(CaptureError, match=message):
        read_json(path)


def test_deeply_nested_transforms_exit_2(saved: Path, tmp_path: Path) -> None:
    (saved / "transforms.json").write_text('{"frames": ' + "[" * 50_000 + "]" * 50_000 + "}")
    with pytest.raises(CaptureError, match=r"transforms\.json"):
        load_captures(saved)
    (saved / "transforms.json").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CaptureError, match="not UTF-8"):
        load_captures(saved)


def test_the_cli_turns_a_bad_capture_into_exit_2(saved: Path, tmp_path: Path) -> None:
    # `repbench report`/`run` read captures through load_captures; capture's own OUT checks too
    (tmp_path / "file").write_text("x")
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "file" / "cap"), "--views", "2", "--size", "8"])
    assert res.exit_code == 2, res.output
    assert "which is a file" in res.output


def test_tiny_nerf_npz_declaring_a_huge_array_is_refused_unread(tmp_path: Path) -> None:
    import io
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f4", "fortran_order": False, "shape": (100000, 1000, 1000, 3)}
    )
    with zipfile.ZipFile(tmp_path / "tiny_nerf_data.npz", "w") as z:
        z.writestr("images.npy", header.getvalue())  # 1.2 TB declared, no data
        z.writestr("poses.npy", b"")
        z.writestr("focal.npy", b"")
    with pytest.raises(CaptureError, match=r"array 'images'.* has 300000000000 elements, over the 402653184"):
        load_captures(tmp_path)


def test_tiny_nerf_npz_with_a_singular_pose_is_refused(tmp_path: Path) -> None:
    poses = np.zeros((3, 4, 4))
    np.savez(
        tmp_path / "tiny_nerf_data.npz", images=np.zeros((3, 8, 8, 3), np.float32), poses=poses, focal=10.0
    )
    with pytest.raises(CaptureError, match=r"poses\[0\] rotation is not orthonormal|poses\[0\] last row"):
        load_captures(tmp_path)


def test_an_image_declaring_a_huge_size_is_refused_before_decoding(saved: Path) -> None:
    import struct
    import zlib

    path = saved / "images" / "frame_00002.png"
    data = bytearray(path.read_bytes())
    data[16:24] = struct.pack(">II", 5000, 5000)  # under PIL's own bomb limit
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    path.write_bytes(bytes(data))
    with pytest.raises(CaptureError, match=r"frame_00002\.png is 5000x5000 pixels, over the 4096 limit"):
        load_captures(saved)
