"""The bounded readers of untrusted capture files: exact sizes, the JSON cap, PLY counts."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from repbench.core.errors import CaptureError
from repbench.datasets.safe_read import ply_element_counts, read_json, read_npy, read_npz

JSON_CAP = 64 * 2**20  # the documented limit, written out: a changed constant must fail here


# ----------------------------------------------------------------------------- .npy / .npz
def test_npy_with_trailing_bytes_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "depth.npy"
    np.save(path, np.zeros((4, 4), np.float32))
    np.testing.assert_array_equal(read_npy(path, ndim=2, expect=(4, 4)), np.zeros((4, 4)))
    with path.open("ab") as f:
        f.write(b"\0" * 8)  # a payload the header does not declare
    with pytest.raises(
        CaptureError, match=r"depth\.npy: header declares shape \(4, 4\) .*\(64 bytes\) but the file holds 72"
    ):
        read_npy(path, ndim=2)


SPEC = {"poses": {"kinds": "f", "ndim": 1, "expect": None}}


def test_npz_member_with_trailing_bytes_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.save(buf, np.arange(6, dtype=np.float64))
    path = tmp_path / "data.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("poses.npy", buf.getvalue())
    assert read_npz(path, SPEC)["poses"].tolist() == list(range(6))
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("poses.npy", buf.getvalue() + b"\0" * 3)
    with pytest.raises(CaptureError, match=r"array 'poses'.*\(48 bytes\) but the file holds 51"):
        read_npz(path, SPEC)


# ----------------------------------------------------------------------------- JSON
def test_json_over_the_cap_is_refused_by_its_size(tmp_path: Path) -> None:
    path = tmp_path / "transforms.json"
    with path.open("wb") as f:
        f.truncate(JSON_CAP + 1)  # sparse: its size is what is checked, before any byte is read
    with pytest.raises(
        CaptureError, match=rf"transforms\.json: {JSON_CAP + 1} bytes is larger than the {JSON_CAP} allowed"
    ):
        read_json(path)


def test_json_at_the_cap_is_read(tmp_path: Path) -> None:
    path = tmp_path / "transforms.json"
    doc = b'{"frames": []}'
    path.write_bytes(doc + b" " * (JSON_CAP - len(doc)))
    assert read_json(path) == {"frames": []}


# ----------------------------------------------------------------------------- PLY
def _ply(path: Path, header: list[str], body: bytes) -> Path:
    path.write_bytes(("\n".join(["ply", *header, "end_header"]) + "\n").encode() + body)
    return path


BINARY_VERTICES = ["format binary_little_endian 1.0", "element vertex 10"]


def test_ply_counts_of_a_real_mesh(tmp_path: Path) -> None:
    mesh = trimesh.creation.box()
    path = tmp_path / "mesh.ply"
    path.write_bytes(mesh.export(file_type="ply"))
    assert ply_element_counts(path) == {"vertex": len(mesh.vertices), "face": len(mesh.faces)}


def test_ply_counts_need_a_byte_per_property(tmp_path: Path) -> None:
    xyz = [*BINARY_VERTICES, "property float x", "property float y", "property float z"]
    # 10 vertices of 3 floats: 120 bytes; 30 (one per property) is the least any encoding needs
    full = _ply(tmp_path / "full.ply", xyz, np.zeros((10, 3), np.float32).tobytes())
    assert ply_element_counts(full) == {"vertex": 10}
    # 12 bytes (and the header's newline) hold 10 one-property vertices, not 10 three-property ones
    short = _ply(tmp_path / "short.ply", xyz, b"\0" * 12)
    with pytest.raises(
        CaptureError, match=r"short\.ply: header declares \{'vertex': 10\} elements, more than its 13 bytes"
    ):
        ply_element_counts(short)
    one = _ply(tmp_path / "one.ply", [*BINARY_VERTICES, "property float x"], b"\0" * 12)
    assert ply_element_counts(one) == {"vertex": 10}


def test_ply_counts_add_up_over_elements(tmp_path: Path) -> None:
    header = [
        "format ascii 1.0",
        "element vertex 4",
        "property float x",
        "property float y",
        "element face 3",
        "property list uchar int vertex_indices",
    ]
    # 4 x 2 + 3 x 1 = 11 bytes at least: 11 is enough, 10 is not
    assert ply_element_counts(_ply(tmp_path / "ok.ply", header, b"0" * 10)) == {"vertex": 4, "face": 3}
    with pytest.raises(CaptureError, match=r"more than its 10 bytes"):
        ply_element_counts(_ply(tmp_path / "bad.ply", header, b"0" * 9))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"PLY\nend_header\n", r"not a PLY file"),
        (b"ply\nformat ascii 1.0\nelement vertex 3\n", r"not a PLY file"),  # the header never ends
        (b"ply\nelement vertex -3\nend_header\n", r"element 'vertex' has count '-3'"),
    ],
)
def test_ply_bad_headers_are_named(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(CaptureError, match=message):
        ply_element_counts(path)


@pytest.mark.parametrize("suffix", [".json", ".npy", ".npz", ".ply"])
def test_a_fifo_is_refused_without_blocking(tmp_path: Path, suffix: str) -> None:
    from repbench.datasets import safe_read

    path = tmp_path / f"x{suffix}"
    os.mkfifo(path)
    read = {
        ".json": lambda: safe_read.read_json(path),
        ".npy": lambda: safe_read.read_npy(path, ndim=2),
        ".npz": lambda: safe_read.read_npz(path, {}),
        ".ply": lambda: safe_read.ply_element_counts(path),
    }[suffix]
    with pytest.raises(CaptureError, match=r"not a regular file \(a FIFO"):
        read()


def test_a_fifo_among_a_run_s_results_is_refused(tmp_path: Path) -> None:
    from repbench.bench.results import RunFolder
    from repbench.core.errors import InputError

    (tmp_path / "results").mkdir()
    os.mkfifo(tmp_path / "results" / "octree.json")
    with pytest.raises(InputError, match=r"octree\.json.*not a regular file"):
        RunFolder(tmp_path).read_rows()
