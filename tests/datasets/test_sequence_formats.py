"""The RGB-D sequence layouts (TUM RGB-D, Replica / NICE-SLAM, ScanNet export) and foreign
nerfstudio files: written and read back, their conventions against independent statements of
them, the association rule against TUM's associate.py, and bad input refused by file and line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats import WRITERS, detect_format, load_captures
from repbench.datasets.formats._sequence import matrix_quaternion, quaternion_matrix
from repbench.datasets.formats.tum import associate

SCALES = {"tum": 5000.0, "replica": 6553.5, "scannet": 1000.0}


@pytest.fixture(scope="module")
def seq() -> CaptureSet:
    """An analytic cube seen by 6 cameras of 32x24 (not square)."""
    return analytic_captures("box", size=0.4, views=6, width=32, height=24, test_fraction=0.34)


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_round_trip_keeps_cameras_and_depth_to_the_formats_precision(
    fmt: str, seq: CaptureSet, tmp_path: Path
) -> None:
    out = WRITERS[fmt](seq, tmp_path / fmt)
    assert detect_format(out) == fmt
    c = load_captures(out)
    assert c.num_views == seq.num_views and c.image_size == (24, 32)
    for a, b in zip(c.cameras, seq.cameras, strict=True):
        np.testing.assert_allclose(a.c2w, b.c2w, rtol=0, atol=1e-12)
        assert (a.fx, a.fy, a.width, a.height) == (b.fx, b.fy, b.width, b.height)
        assert a.cx == pytest.approx(b.cx, abs=1e-12) and a.cy == pytest.approx(b.cy, abs=1e-12)
    known = np.isfinite(seq.depth)
    np.testing.assert_array_equal(np.isfinite(c.depth), known)
    # the PNG keeps round(d * scale): within half a unit, in float32
    err = np.abs(c.depth[known].astype(np.float64) - seq.depth[known])
    assert err.max() <= 0.5 / SCALES[fmt] + 1e-6
    if fmt == "tum":
        np.testing.assert_array_equal(c.rgb, seq.rgb)  # PNG: lossless
    else:
        assert np.abs(c.rgb.astype(int) - seq.rgb).mean() < 4  # JPEG quality 95
    assert c.train.tolist() == seq.train.tolist() and c.test.tolist() == seq.test.tolist()
    assert c.mask.all() and c.metadata["has_masks"] is False and c.ground_truth is None
    assert c.metadata["format"] == fmt and c.metadata["split"]["rule"] == "split file"


def test_without_a_split_file_every_kth_frame_is_held_out(seq: CaptureSet, tmp_path: Path) -> None:
    out = WRITERS["tum"](seq, tmp_path / "tum")
    (out / "repbench_split.json").unlink()
    c = load_captures(out)
    assert c.test.tolist() == [3]  # round(6 * 0.1) = 1 view, at floor(0.5 * 6 / 1): mid-path
    assert c.metadata["split"]["rule"] == "every k-th frame held out"
    # a split file elsewhere, by the frame names the layout lists
    names = [
        line.split()[1] for line in (out / "rgb.txt").read_text().splitlines() if not line.startswith("#")
    ]
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"test": [names[0], names[4]]}))
    c = load_captures(out, split=split)
    assert c.test.tolist() == [0, 4] and c.train.tolist() == [1, 2, 3, 5]
    # with "train" only the listed frames are read
    split.write_text(json.dumps({"train": [names[1], names[3]], "test": [names[2]]}))
    c = load_captures(out, split=split)
    assert c.num_views == 3 and c.train.tolist() == [0, 2] and c.test.tolist() == [1]
    np.testing.assert_allclose(c.cameras[1].c2w, seq.cameras[2].c2w, atol=1e-12)
    assert c.metadata["split"]["frames_not_listed"] == 3
    # a stride reads every s-th frame of a long sequence
    split.write_text(json.dumps({"stride": 2, "test_fraction": 0.34}))
    c = load_captures(out, split=split)
    assert c.num_views == 3 and c.test.tolist() == [1]
    np.testing.assert_allclose(c.cameras[2].c2w, seq.cameras[4].c2w, atol=1e-12)
    for bad, match in (
        ({"stride": 0}, "'stride' must be"),
        ({"train": [], "test": [names[0]]}, "train split"),
    ):
        split.write_text(json.dumps(bad))
        with pytest.raises(CaptureError, match=match):
            load_captures(out, split=split)


def test_tum_poses_are_opencv_camera_to_world(tmp_path: Path) -> None:
    # a TUM camera at (1, 2, 3) with the identity orientation looks along +z of the world,
    # its image's y axis pointing along +y of the world (OpenCV: y down in the image)
    folder = _tum_folder(tmp_path, gt_lines=["1.0 1 2 3 0 0 0 1", "1.1 1 2 3 0 0 0 1"])
    c = load_captures(folder)
    cam = c.cameras[0]
    uv, z = cam.project(np.array([[1.0, 2.0, 5.0], [1.0, 2.5, 5.0]]))
    assert z[0] == pytest.approx(2.0)
    # OpenCV's cx = 15.5 is the centre of pixel 15, at 15.5 + 0.5 in repbench's coordinates
    np.testing.assert_allclose(uv[0], [16.0, 12.0])
    assert uv[1, 1] > uv[0, 1]  # world +y is down the image


def test_quaternions_round_trip_and_match_a_rotation_about_z() -> None:
    half = math.radians(30) / 2
    r = quaternion_matrix(np.array([0, 0, math.sin(half), math.cos(half)]), "q")
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(r, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = -q if q[3] < 0 else q
        np.testing.assert_allclose(matrix_quaternion(quaternion_matrix(q, "q")), q, atol=1e-12)


def _associate_py(
    first: list[float], second: list[float], max_difference: float
) -> list[tuple[float, float]]:
    """TUM's associate.py (offset 0), as published."""
    first_keys, second_keys = list(first), list(second)
    potential = [(abs(a - b), a, b) for a in first_keys for b in second_keys if abs(a - b) < max_difference]
    potential.sort()
    matches = []
    for _, a, b in potential:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


def test_association_is_tum_associate_py() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 2, 40))
        b = np.sort(rng.uniform(0, 2, 50))
        got = [(float(a[i]), float(b[j])) for i, j in associate(a, b, 0.02)]
        assert got == _associate_py(a.tolist(), b.tolist(), 0.02)


def _tum_folder(
    tmp: Path,
    rgb_lines: list[str] | None = None,
    depth_lines: list[str] | None = None,
    gt_lines: list[str] | None = None,
    depth_dtype: type = np.uint16,
    depth_hw: tuple[int, int] = (24, 32),
) -> Path:
    """A TUM folder of two 32x24 frames at 1.0 and 1.1 s (depth 2 m), the given lists."""
    folder = tmp / "rgbd_dataset"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    for t in ("1.0", "1.1"):
        Image.fromarray(np.full((24, 32, 3), 100, np.uint8)).save(folder / f"rgb/{t}.png")
        Image.fromarray(np.full(depth_hw, 10000 if depth_dtype == np.uint16 else 200, depth_dtype)).save(
            folder / f"depth/{t}.png"
        )
    rgb_lines = rgb_lines or ["1.0 rgb/1.0.png", "1.1 rgb/1.1.png"]
    depth_lines = depth_lines or ["1.005 depth/1.0.png", "1.1 depth/1.1.png"]
    gt_lines = gt_lines or ["0.99 0 0 0 0 0 0 1", "1.1 0 0 1 0 0 0 1"]
    (folder / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("# timestamp filename\n" + "\n".join(depth_lines) + "\n")
    (folder / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt_lines) + "\n")
    (folder / "calibration.txt").write_text("30 30 15.5 11.5\n")
    return folder


def test_tum_drops_and_states_frames_without_depth_or_pose(tmp_path: Path) -> None:
    folder = _tum_folder(
        tmp_path,
        rgb_lines=["1.0 rgb/1.0.png", "1.1 rgb/1.1.png", "1.2 rgb/1.1.png", "1.3 rgb/1.0.png"],
        depth_lines=["1.005 depth/1.0.png", "1.1 depth/1.1.png", "1.31 depth/1.0.png"],
        gt_lines=["0.99 0 0 0 0 0 0 1", "1.1 0 0 1 0 0 0 1", "1.2 0 0 1 0 0 0 1"],
    )
    c = load_captures(folder)
    assert c.num_views == 2  # 1.2 has no depth within 20 ms, 1.3 no pose
    dropped = c.metadata["dropped"]
    assert list(dropped.values()) == [1, 1]
    np.testing.assert_allclose(c.timestamps, [0.0, 0.1])
    np.testing.assert_allclose(c.depth[np.isfinite(c.depth)], 2.0)
    assert c.cameras[1].origin.tolist() == [0.0, 0.0, 1.0]


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"rgb_lines": ["rgb/1.0.png", "1.1 rgb/1.1.png"]}, r"rgb\.txt:2: expected 2 fields"),
        (
            {"rgb_lines": ["1.0 rgb/1.0.png", "soon rgb/1.1.png"]},
            r"rgb\.txt:3: timestamp 'soon' is not a number",
        ),
        ({"rgb_lines": ["nan rgb/1.0.png", "1.1 rgb/1.1.png"]}, r"rgb\.txt:2: timestamp 'nan' is not finite"),
        (
            {"depth_lines": ["1.0 depth/1.0.png", "1.0 depth/1.1.png"]},
            r"depth\.txt:3: timestamp 1\.0 is also on",
        ),
        ({"depth_hw": (24, 31)}, r"rgb\.txt:2 \(depth: .*depth\.txt:2\): image 1\.0\.png is 24x31"),
        ({"depth_dtype": np.uint8}, r"rgb\.txt:2 .*: depth image 1\.0\.png has 8-bit pixels"),
        (
            {"gt_lines": ["1.0 0 0 0 0 0 0.5 1", "1.1 0 0 0 0 0 0 1"]},
            r"groundtruth\.txt:2: quaternion .* not a unit",
        ),
        (
            {"gt_lines": ["1.0 0 0 0 0 0 0 1", "1.1 0 nan 0 0 0 0 1"]},
            r"groundtruth\.txt:3: position .* not finite",
        ),
        ({"gt_lines": ["1.0 0 0 0 nan 0 0 1"]}, r"groundtruth\.txt:2: quaternion"),
        ({"gt_lines": ["5.0 0 0 0 0 0 0 1"]}, r"groundtruth\.txt: no pose within 20 ms of any RGB frame"),
        ({"rgb_lines": ["1.0 ../outside.png", "1.1 rgb/1.1.png"]}, r"rgb\.txt:2: image: path .* escapes"),
    ],
)
def test_bad_tum_input_names_the_file_and_line(edit: dict, match: str, tmp_path: Path) -> None:
    folder = _tum_folder(tmp_path, **edit)
    with pytest.raises(CaptureError, match=match):
        load_captures(folder)


def test_scannet_drops_lost_tracking_and_resizes_larger_colour(seq: CaptureSet, tmp_path: Path) -> None:
    out = WRITERS["scannet"](seq, tmp_path / "scannet")
    (out / "pose/3.txt").write_text("\n".join(["-inf -inf -inf -inf"] * 4) + "\n")
    (out / "repbench_split.json").unlink()
    for i in range(seq.num_views):  # colour at twice the depth's size, as ScanNet's is larger
        Image.fromarray(np.repeat(np.repeat(seq.rgb[i], 2, 0), 2, 1)).save(out / f"color/{i}.jpg", quality=95)
    c = load_captures(out)
    assert c.num_views == seq.num_views - 1 and c.image_size == (24, 32)
    assert c.metadata["dropped"] == {"frames whose pose is -inf (lost tracking)": 1}
    assert c.metadata["color_resized"] == {"from_hw": [48, 64], "to_hw": [24, 32]}
    np.testing.assert_allclose(c.cameras[3].c2w, seq.cameras[4].c2w, atol=1e-12)
    (out / "pose/2.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(CaptureError, match=r"pose/2\.txt: the pose holds NaN"):
        load_captures(out)


def test_replica_without_camera_file_needs_nice_slams_image_size(seq: CaptureSet, tmp_path: Path) -> None:
    out = WRITERS["replica"](seq, tmp_path / "replica")
    (out / "cam_params.json").unlink()
    with pytest.raises(CaptureError, match=r"no cam_params\.json .* 24x32, not NICE-SLAM's Replica 680x1200"):
        load_captures(out)
    traj = (out / "traj.txt").read_text().splitlines()
    (out / "traj.txt").write_text("\n".join(traj[:3]) + "\n")
    with pytest.raises(CaptureError, match=r"traj\.txt: 3 poses, but frame000005\.jpg needs line 6"):
        load_captures(out)


def test_a_forced_format_and_an_unknown_layout(seq: CaptureSet, tmp_path: Path) -> None:
    out = WRITERS["replica"](seq, tmp_path / "replica")
    with pytest.raises(CaptureError, match=r"rgb\.txt: missing"):
        load_captures(out, fmt="tum")
    with pytest.raises(CaptureError, match="format 'colmap' is not one of"):
        load_captures(out, fmt="colmap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(
        CaptureError, match=r"found neither transforms\.json .* rgb\.txt \+ depth\.txt \(TUM RGB-D\)"
    ):
        load_captures(tmp_path / "empty")


def test_a_colmap_transforms_json_is_a_scene_without_masks(tmp_path: Path) -> None:
    # what ns-process-data writes from COLMAP: intrinsics with distortion, no depth, no masks,
    # no split lists, no repbench block
    from repbench.core.camera import look_at

    (tmp_path / "images").mkdir()
    frames = []
    for i in range(10):
        a = i / 10 * 2 * np.pi
        c2w = look_at(np.array([2 * np.cos(a), 2 * np.sin(a), 1.0]), np.zeros(3), np.array([0, 0, 1.0]))
        Image.fromarray(np.full((24, 32, 3), 20 * i, np.uint8)).save(
            tmp_path / f"images/frame_{i + 1:05d}.png"
        )
        frames.append({"file_path": f"images/frame_{i + 1:05d}.png", "transform_matrix": c2w.tolist()})
    doc = {"w": 32, "h": 24, "fl_x": 30.0, "fl_y": 30.0, "cx": 16.0, "cy": 12.0, "k1": 0.01, "p1": 0.0}
    doc.update(camera_model="OPENCV", frames=frames)
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    c = load_captures(tmp_path)
    assert c.test.tolist() == [5] and c.train.size == 9  # every k-th frame, not all trained on
    assert c.metadata["has_masks"] is False and c.metadata["distortion_ignored"] == {"k1": 0.01}
    lo, hi = c.bounds
    assert (lo < 0).all() and (hi > 0).all()  # the cameras look at the origin: it is inside
    assert c.ground_truth is None and np.isnan(c.depth).all()


@pytest.mark.parametrize(
    ("fmt", "image"), [("replica", "results/frame000001.jpg"), ("scannet", "color/1.jpg")]
)
def test_a_symlinked_image_may_not_leave_the_folder(
    fmt: str, image: str, seq: CaptureSet, tmp_path: Path
) -> None:
    out = WRITERS[fmt](seq, tmp_path / fmt)
    outside = tmp_path / "outside.jpg"
    (out / image).rename(outside)
    (out / image).symlink_to(outside)
    with pytest.raises(CaptureError, match="escapes the capture folder"):
        load_captures(out)
