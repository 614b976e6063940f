"""A saved capture read the way nerfstudio's own dataparser reads it.

The reading logic below follows nerfstudio at commit 50e0e3c70c775e89333256213363badbf074f29d:
`nerfstudio/data/dataparsers/nerfstudio_dataparser.py` (frames sorted by file name, lines
126-133; `mask_path` and `depth_file_path` per frame, lines 171-183; the split lists, lines
194-206, which raise "The dataset's list of filenames for split val is missing" when any list
is given but not that one; `depth_unit_scale_factor = 1e-3`, line 74) and
`nerfstudio/data/utils/data_utils.py::get_depth_image_from_path` (lines 93-120: a depth PNG is
read with cv2.IMREAD_ANYDEPTH, multiplied by the scale factor; 0 means no depth). cv2 is not a
dependency here, so PIL reads the 16-bit PNG (the same integers).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from repbench.core.captures import CaptureSet
from repbench.datasets.formats import depth_to_mm, load_captures, save_captures

DEPTH_UNIT_SCALE_FACTOR = 1e-3  # NerfstudioDataParserConfig.depth_unit_scale_factor


def nerfstudio_parse(data_dir: Path, split: str) -> dict[str, Any]:
    """What `Nerfstudio._generate_dataparser_outputs(split)` picks from transforms.json."""
    meta = json.loads((data_dir / "transforms.json").read_text())
    frames = sorted(meta["frames"], key=lambda fr: str(data_dir / fr["file_path"]))
    images = [data_dir / fr["file_path"] for fr in frames]
    masks = [data_dir / fr["mask_path"] for fr in frames if "mask_path" in fr]
    depths = [data_dir / fr["depth_file_path"] for fr in frames if "depth_file_path" in fr]
    assert len(masks) in (0, len(images)) and len(depths) in (0, len(images))
    has_split_files_spec = any(f"{s}_filenames" in meta for s in ("train", "val", "test"))
    if f"{split}_filenames" in meta:
        names = {data_dir / x for x in meta[f"{split}_filenames"]}
        if names.difference(images):
            raise RuntimeError(f"Some filenames for split {split} were not found")
        indices = [i for i, p in enumerate(images) if p in names]
    elif has_split_files_spec:
        raise RuntimeError(f"The dataset's list of filenames for split {split} is missing.")
    else:
        raise AssertionError("repbench always writes split lists")
    return {
        "images": [images[i] for i in indices],
        "masks": [masks[i] for i in indices] if masks else [],
        "depths": [depths[i] for i in indices] if depths else [],
        "poses": [np.asarray(frames[i]["transform_matrix"]) for i in indices],
        "size": (meta["h"], meta["w"]),
    }


def nerfstudio_depth(path: Path) -> np.ndarray:
    """get_depth_image_from_path for a PNG: integers times the scale factor, in metres."""
    with Image.open(path) as im:
        return np.asarray(im).astype(np.float32) * DEPTH_UNIT_SCALE_FACTOR


@pytest.fixture
def saved(tmp_path: Path, box_captures: CaptureSet) -> Path:
    return save_captures(box_captures, tmp_path / "cap")


def test_every_split_nerfstudio_asks_for_is_there(saved: Path, box_captures: CaptureSet) -> None:
    for split, want in (
        ("train", box_captures.train),
        ("val", box_captures.test),
        ("test", box_captures.test),
    ):
        out = nerfstudio_parse(saved, split)
        assert [p.name for p in out["images"]] == [f"frame_{i:05d}.png" for i in sorted(want)]
    train = set(nerfstudio_parse(saved, "train")["images"])
    assert not train & set(nerfstudio_parse(saved, "val")["images"])


def test_nerfstudio_trains_on_every_pixel_and_reads_depth_in_metres(
    saved: Path, box_captures: CaptureSet
) -> None:
    out = nerfstudio_parse(saved, "train")
    assert out["masks"] == []  # no "pixels to ignore": the ground and sky are not ignored
    for i, path in zip(sorted(box_captures.train), out["depths"], strict=True):
        d = nerfstudio_depth(path)
        truth = box_captures.depth[i]
        known = np.isfinite(truth)
        assert known.any()
        np.testing.assert_array_equal(d[~known], 0.0)  # 0 = unknown, as nerfstudio skips it
        np.testing.assert_allclose(d[known], truth[known], atol=0.5e-3 + 1e-6)  # 1 mm steps
    for i, pose in zip(sorted(box_captures.train), out["poses"], strict=True):
        np.testing.assert_array_equal(pose, box_captures.cameras[i].c2w)


def test_depth_to_mm_unknown_and_out_of_range_are_zero() -> None:
    d = np.array([[np.nan, 0.0, 0.0004, 0.0015], [1.2344, 65.535, 65.6, np.inf]], np.float32)
    assert depth_to_mm(d).tolist() == [[0, 0, 0, 2], [1234, 65535, 0, 0]]


def test_repbench_reads_its_own_fields_exactly(saved: Path, box_captures: CaptureSet) -> None:
    c = load_captures(saved)
    np.testing.assert_array_equal(c.depth, box_captures.depth)  # the float32 copy, NaN kept
    np.testing.assert_array_equal(c.mask, box_captures.mask)  # the object masks, own key


def test_without_the_float_copy_the_millimetre_png_is_read(saved: Path, box_captures: CaptureSet) -> None:
    path = saved / "transforms.json"
    doc = json.loads(path.read_text())
    for fr in doc["frames"]:
        del fr["repbench"]["depth_path"]
    path.write_text(json.dumps(doc))
    c = load_captures(saved)
    known = np.isfinite(box_captures.depth)
    np.testing.assert_array_equal(np.isfinite(c.depth), known)
    np.testing.assert_allclose(c.depth[known], box_captures.depth[known], atol=0.5e-3 + 1e-6)


def test_format_1_captures_still_read(saved: Path, box_captures: CaptureSet) -> None:
    # format 1: the object mask in mask_path and float metres in depth_file_path (.npy)
    path = saved / "transforms.json"
    doc = json.loads(path.read_text())
    for fr in doc["frames"]:
        own = fr.pop("repbench")
        fr.update(mask_path=own["mask_path"], depth_file_path=own["depth_path"])
    doc["repbench"]["format_version"] = 1
    del doc["val_filenames"]
    path.write_text(json.dumps(doc))
    c = load_captures(saved)
    np.testing.assert_array_equal(c.depth, box_captures.depth)
    np.testing.assert_array_equal(c.mask, box_captures.mask)
