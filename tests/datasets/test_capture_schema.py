"""The kinds of value the capture schema refuses (repbench.datasets.capture_schema): each gives
a CaptureError naming transforms.json and the JSON path of the field, never a traceback."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats import load_captures, save_captures

MARK = 123456789  # a number the edits put in a field, then replaced by raw JSON text


@pytest.fixture
def saved(tmp_path: Path, box_captures: CaptureSet) -> Path:
    return save_captures(box_captures, tmp_path / "cap")


def _raw(folder: Path, fn: Callable[[dict[str, Any]], Any], raw: str | None = None) -> None:
    """Edit transforms.json; `raw` then replaces the JSON text of the number MARK (for values
    that Python's json module cannot write: 5000-digit integers, 1e400)."""
    path = folder / "transforms.json"
    doc = json.loads(path.read_text())
    fn(doc)
    text = json.dumps(doc)
    if raw is not None:
        assert str(MARK) in text
        text = text.replace(str(MARK), raw)
    path.write_text(text)


def _deep(n: int) -> Any:
    out: Any = 1
    for _ in range(n):
        out = {"a": out}
    return out


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], Any]:
    return lambda d: d.update({key: value})


KINDS: list[tuple[str, Callable[[dict[str, Any]], Any], str | None, str]] = [
    ("5000-digit integer", _set("w", MARK), "3" * 5000, r"not valid JSON \(number out of range"),
    (
        "10**400 as an integer",
        _set("fl_x", MARK),
        "1" + "0" * 400,
        r"fl_x: .*got an integer of about 401 digits",
    ),
    ("1e400", _set("fl_x", MARK), "1e400", r"fl_x: input should be a finite number"),
    (
        "2**70 as a view index",
        lambda d: d["repbench"].update(test=[MARK]),
        str(2**70),
        r"repbench\.test\[0\]: .*less than",
    ),
    (
        "absurdly small focal",
        _set("fl_x", 1e-300),
        None,
        r"fl_x: input should be greater than or equal to 0\.001",
    ),
    ("absurd principal point", _set("cx", 1e308), None, r"cx: input should be less than or equal to"),
    (
        "translation 1e300",
        lambda d: d["frames"][2]["transform_matrix"][0].__setitem__(3, 1e300),
        None,
        r"frames\[2\]\.transform_matrix\[0\]\[3\]: input should be less than or equal to 1000000",
    ),
    (
        "bounds of 1e-300 m",
        lambda d: d["repbench"].update(bounds=[[0, 0, 0], [1e-300, 1, 1]]),
        None,
        r"repbench\.bounds must be .* at least 1e-06 m above its min",
    ),
    ("empty train list", lambda d: d["repbench"].update(train=[]), None, r"the train split is empty"),
    (
        "NUL in a path",
        lambda d: d["frames"][0].update(file_path="images/a\x00b.png"),
        None,
        r"frames\[0\]\.file_path: .*NUL",
    ),
    (
        "a list as a path",
        lambda d: d["frames"][1].update(file_path=["images"]),
        None,
        r"frames\[1\]\.file_path: input should be a valid string",
    ),
    (
        "nesting 900 deep",
        lambda d: d["repbench"].update(metadata=_deep(900)),
        None,
        r"not valid JSON \(recursion limit exceeded",
    ),
    ("a boolean width", _set("w", True), None, r"\bw: input should be a valid integer \(got True\)"),
    (
        "near of zero",
        lambda d: d["repbench"].update(near=0),
        None,
        r"repbench\.near: input should be greater than 0",
    ),
]


@pytest.mark.parametrize(("kind", "edit", "raw", "message"), KINDS, ids=[k[0] for k in KINDS])
def test_each_kind_of_bad_value_is_refused_by_name(
    saved: Path, kind: str, edit: Callable[[dict[str, Any]], Any], raw: str | None, message: str
) -> None:
    _raw(saved, edit, raw)
    with pytest.raises(CaptureError, match=message) as info:
        load_captures(saved)
    assert "transforms.json" in str(info.value)
    assert len(str(info.value)) < 400  # a 5000-digit value is not echoed whole


def test_depth_beyond_any_measurement_is_refused(saved: Path) -> None:
    depth = np.load(saved / "depth" / "frame_00001.npy")
    depth[np.isfinite(depth)] = 1e30
    np.save(saved / "depth" / "frame_00001.npy", depth)
    with pytest.raises(
        CaptureError,
        match=r"frames\[1\]\.repbench\.depth_path: depth .* must be NaN .* got values in \[1e\+30",
    ):
        load_captures(saved)


def test_a_symlink_loop_in_a_path_is_refused(saved: Path) -> None:
    os.symlink("loop", saved / "loop")
    _raw(saved, lambda d: d["frames"][0].update(file_path="loop/frame.png"))
    with pytest.raises(
        CaptureError, match=r"frames\[0\]\.file_path: path 'loop/frame\.png' cannot be resolved"
    ):
        load_captures(saved)


def test_an_npz_with_no_views_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "tiny_nerf_data.npz"
    np.savez(path, images=np.zeros((0, 8, 8, 3), np.float32), poses=np.zeros((0, 4, 4)), focal=np.float64(10))
    with pytest.raises(CaptureError, match=r"hold 0 view\(s\)"):
        load_captures(path)


def test_the_cli_exits_2_with_the_field(saved: Path, tmp_path: Path) -> None:
    _raw(saved, _set("fl_x", MARK), "1" + "0" * 400)
    res = CliRunner().invoke(
        main, ["run", "--captures", str(saved), "--out", str(tmp_path / "r"), "--profile", "smoke"]
    )
    assert res.exit_code == 2, res.output
    assert "fl_x" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "r").exists()


def test_an_occupancy_grid_larger_than_the_generator_writes_is_refused_before_inflating(saved: Path) -> None:
    # 600^3 voxels (the generator writes at most 512^3): refused from the npy header in the zip
    import zipfile

    path = saved / "ground_truth" / "occupancy.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("occupancy.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(
                f, {"descr": "|b1", "fortran_order": False, "shape": (600, 600, 600)}
            )
            chunk = bytes(1 << 24)
            for _ in range(600**3 // len(chunk)):
                f.write(chunk)
            f.write(bytes(600**3 % len(chunk)))
        for name, arr in (("origin", np.zeros(3)), ("voxel", np.float64(0.01))):
            with z.open(f"{name}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(arr))
    with pytest.raises(CaptureError, match=r"occupancy.* 216000000 elements, over the 134217728"):
        load_captures(saved)
