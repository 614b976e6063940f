"""Capture files: the transforms.json round trip, the Blender and tiny_nerf readers, bad input."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats import load_captures, save_captures


@pytest.fixture
def saved(tmp_path: Path, box_captures: CaptureSet) -> Path:
    return save_captures(box_captures, tmp_path / "cap")


def test_round_trip_is_exact(saved: Path, box_captures: CaptureSet) -> None:
    c = load_captures(saved)
    assert np.array_equal(c.rgb, box_captures.rgb) and np.array_equal(c.mask, box_captures.mask)
    assert np.array_equal(c.depth, box_captures.depth, equal_nan=True)
    assert [cam.c2w.tolist() for cam in c.cameras] == [cam.c2w.tolist() for cam in box_captures.cameras]
    assert c.cameras[0].fx == box_captures.cameras[0].fx
    assert c.train.tolist() == box_captures.train.tolist() and c.test.tolist() == box_captures.test.tolist()
    assert (c.near, c.far) == (box_captures.near, box_captures.far)
    gt, gt0 = c.ground_truth, box_captures.ground_truth
    assert gt is not None and gt0 is not None
    assert np.array_equal(gt.occupancy, gt0.occupancy) and gt.occupancy_voxel == gt0.occupancy_voxel
    np.testing.assert_array_equal(gt.surface_points, gt0.surface_points)
    np.testing.assert_allclose(gt.vertices, gt0.vertices, atol=1e-6)  # PLY stores float32


def test_nerfstudio_fields_and_determinism(saved: Path, box_captures: CaptureSet, tmp_path: Path) -> None:
    doc = json.loads((saved / "transforms.json").read_text())
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "frames", "train_filenames", "test_filenames"} <= set(doc)
    fr = doc["frames"][0]
    # no mask_path: nerfstudio reads it as the pixels to train on, not as the object
    assert set(fr) == {"file_path", "depth_file_path", "transform_matrix", "repbench"}
    assert set(fr["repbench"]) == {"mask_path", "depth_path"}
    again = save_captures(box_captures, tmp_path / "again")
    files = sorted(p.relative_to(saved) for p in saved.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for rel in files:
        assert (saved / rel).read_bytes() == (again / rel).read_bytes(), rel


def test_failed_save_leaves_no_folder(tmp_path: Path, box_captures: CaptureSet, monkeypatch) -> None:
    def boom(*a, **k):  # type: ignore[no-untyped-def]
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        save_captures(box_captures, tmp_path / "cap")
    assert list(tmp_path.iterdir()) == []


def _edit(folder: Path, fn) -> Path:  # type: ignore[no-untyped-def]
    path = folder / "transforms.json"
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["frames"][2].update(file_path="../../etc/passwd"),
            r"frames\[2\]\.file_path: path '\.\./\.\./etc/passwd' escapes",
        ),
        (lambda d: d["frames"][1].update(file_path="/etc/passwd"), r"frames\[1\]\.file_path: absolute path"),
        (
            lambda d: d["frames"][0].update(file_path="images/nope.png"),
            r"frames\[0\]: image file .*nope\.png does not exist",
        ),
        (
            lambda d: d["frames"][0].update(transform_matrix=[[1, 2]]),
            r"frames\[0\]\.transform_matrix\[0\]: list should have at least 4 items",
        ),
        (lambda d: d.pop("fl_x"), r"frames\[0\]: camera field 'fl_x' missing"),
        (lambda d: d.update(frames=[]), r"frames: list should have at least 1 item"),
        (lambda d: d["repbench"].update(near=5.0, far=1.0), r"repbench\.near/far must satisfy"),
        (lambda d: d["repbench"].update(test=[999]), r"repbench\.test has an index outside"),
        (
            lambda d: d["frames"][3]["repbench"].update(depth_path="images/frame_00003.png"),
            r"frames\[3\]\.repbench\.depth_path: depth file .* must be a float32 \.npy",
        ),
        (
            lambda d: (
                d["frames"][3]["repbench"].pop("depth_path"),
                d["frames"][3].update(depth_file_path="images/frame_00003.png"),
            ),
            r"frames\[3\]\.depth_file_path: image frame_00003\.png has 3 channel\(s\) \(mode RGB\), expected 1",
        ),
    ],
)
def test_bad_transforms_name_the_file_and_field(saved: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    _edit(saved, edit)
    with pytest.raises(CaptureError, match=message) as info:
        load_captures(saved)
    assert "transforms.json" in str(info.value)


def test_malformed_json_names_the_file(saved: Path) -> None:
    (saved / "transforms.json").write_text("{not json")
    with pytest.raises(CaptureError, match=r"transforms\.json: not valid JSON"):
        load_captures(saved)


def test_symlink_escape_is_refused(saved: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside.png"
    Image.new("RGB", (32, 32)).save(outside)
    os.symlink(outside, saved / "images" / "link.png")
    _edit(saved, lambda d: d["frames"][0].update(file_path="images/link.png"))
    with pytest.raises(CaptureError, match="escapes the capture folder"):
        load_captures(saved)


def test_mismatched_image_size_names_the_image(saved: Path) -> None:
    Image.new("RGB", (16, 16)).save(saved / "images" / "frame_00004.png")
    with pytest.raises(
        CaptureError, match=r"frames\[4\]: image frame_00004\.png is 16x16 pixels \(HxW\), expected 32x32"
    ):
        load_captures(saved)


def test_corrupt_image_names_the_file(saved: Path) -> None:
    (saved / "masks" / "frame_00001.png").write_bytes(b"garbage")
    with pytest.raises(CaptureError, match=r"cannot read image .*frame_00001\.png"):
        load_captures(saved)


def test_missing_folder_and_unknown_layout(tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match="no such capture folder"):
        load_captures(tmp_path / "nope")
    with pytest.raises(CaptureError, match=r"found neither transforms\.json"):
        load_captures(tmp_path)


def _write_blender(folder: Path, caps: CaptureSet, size: tuple[int, int] | None = None) -> None:
    angle = 2 * math.atan(0.5 * caps.cameras[0].width / caps.cameras[0].fx)
    for split, idx in (("train", caps.train), ("test", caps.test)):
        frames = []
        for i in idx:
            rgba = np.concatenate([caps.rgb[i], caps.mask[i][..., None].astype(np.uint8) * 255], -1)
            (folder / split).mkdir(parents=True, exist_ok=True)
            img = Image.fromarray(rgba, "RGBA")
            if size is not None and i == idx[0]:
                img = img.resize(size)
            img.save(folder / split / f"r_{i}.png")
            frames.append({"file_path": f"./{split}/r_{i}", "transform_matrix": caps.cameras[i].c2w.tolist()})
        (folder / f"transforms_{split}.json").write_text(
            json.dumps({"camera_angle_x": angle, "frames": frames})
        )


def test_blender_layout(tmp_path: Path, box_captures: CaptureSet) -> None:
    _write_blender(tmp_path, box_captures)
    c = load_captures(tmp_path)
    assert c.num_views == box_captures.num_views
    assert len(c.train) == len(box_captures.train) and len(c.test) == len(box_captures.test)
    order = np.concatenate([box_captures.train, box_captures.test])
    np.testing.assert_array_equal(c.mask, box_captures.mask[order])
    np.testing.assert_array_equal(c.rgb[c.mask], box_captures.rgb[order][c.mask])
    assert (c.rgb[~c.mask] == 255).all()  # composited on white
    assert abs(c.cameras[0].fx - box_captures.cameras[0].fx) < 1e-9


def test_blender_mismatched_sizes(tmp_path: Path, box_captures: CaptureSet) -> None:
    _write_blender(tmp_path, box_captures, size=(16, 16))
    with pytest.raises(CaptureError, match="images have different sizes"):
        load_captures(tmp_path)


def test_tiny_nerf_npz(tmp_path: Path, box_captures: CaptureSet) -> None:
    path = tmp_path / "tiny_nerf_data.npz"
    poses = np.stack([c.c2w for c in box_captures.cameras]).astype(np.float32)
    np.savez(
        path,
        images=box_captures.rgb.astype(np.float32) / 255,
        poses=poses,
        focal=np.float64(box_captures.cameras[0].fx),
    )
    c = load_captures(tmp_path)
    assert c.num_views == 16 and c.test.tolist() == [11, 12, 13, 14, 15]
    np.testing.assert_array_equal(c.rgb, box_captures.rgb)
    np.savez(path, images=box_captures.rgb, poses=poses[:3], focal=1.0)
    with pytest.raises(CaptureError, match=r"tiny_nerf_data\.npz: poses must be \(16, 4, 4\)"):
        load_captures(path)
    np.savez(path, images=box_captures.rgb)
    with pytest.raises(CaptureError, match="missing array 'poses'"):
        load_captures(path)
