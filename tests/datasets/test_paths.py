"""Camera paths: orbit, mobile base and wrist beside the paper's hemisphere, their frames' times,
the every-k-th interpolation split and the extrapolation views off the path."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _depth_on_gt import footprint_distances
from _golden import require_reference_machine
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError, InputError
from repbench.core.poses import interval_split
from repbench.datasets.formats import TRANSFORMS, load_captures, save_captures
from repbench.datasets.paths import PathOptions, PathScene, camera_path, is_room, path_info, path_kind
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures, stored_options

# 12 path frames (2 test, every 6th) and 2 extrapolation views: 14 views of 32 x 32
TINY = CaptureOptions(views=12, width=32, height=32, test_fraction=0.2, gt_samples=20_000, gt_grid=32)
PATH_KINDS = ("orbit", "mobile", "wrist")


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> dict[str, CaptureSet]:
    """Each path's capture as written to disk and read back (the stored cameras)."""
    out = {}
    for kind in PATH_KINDS:
        folder = save_captures(
            generate_captures(replace(TINY, path=kind)), tmp_path_factory.mktemp(kind) / "cap"
        )
        out[kind] = load_captures(folder)
    return out


def _forward(cs: CaptureSet) -> np.ndarray:
    """(N, 3) optical axes of the views (OpenGL cameras look down -z)."""
    return np.stack([-c.c2w[:3, 2] for c in cs.cameras])


@pytest.mark.parametrize("kind", PATH_KINDS)
def test_each_path_gives_the_same_bytes(tmp_path: Path, kind: str) -> None:
    opts = CaptureOptions(views=4, width=16, height=16, gt_samples=2000, gt_grid=16, path=kind)
    a = save_captures(generate_captures(opts), tmp_path / "a")
    b = save_captures(generate_captures(opts), tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file()) and len(files) > 10
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


@pytest.mark.parametrize("kind", PATH_KINDS)
def test_depth_through_the_stored_cameras_lands_on_the_surface(
    stored: dict[str, CaptureSet], kind: str
) -> None:
    cs = stored[kind]
    for i, d in footprint_distances(cs).items():  # a view that turned away is left out
        # measured: medians <= 0.07, p95 <= 0.39 pixel footprints
        assert np.median(d) < 0.1 and d.mean() < 0.25 and np.percentile(d, 95) < 1.0, (kind, i)
    assert (cs.mask.sum((1, 2)) > 0)[: cs.num_views - cs.extrapolation.size].all(), "every path frame sees it"


@pytest.mark.parametrize("kind", PATH_KINDS)
def test_frames_in_path_order_with_monotone_timestamps(stored: dict[str, CaptureSet], kind: str) -> None:
    cs = stored[kind]
    assert cs.timestamps is not None and cs.timestamps.shape == (cs.num_views,)
    n = TINY.views
    # path frames first, at the stated frame rate; then the extrapolation views
    np.testing.assert_allclose(cs.timestamps[:n], np.arange(n) / TINY.frame_rate_hz, rtol=0, atol=1e-12)
    assert (np.diff(cs.timestamps[:n]) > 0).all()
    assert np.array_equal(cs.extrapolation, np.arange(n, cs.num_views))
    # path order: consecutive camera centres are closer than the path's average stride would allow
    # a random order to be (a lattice jumps about; a path moves a little each frame)
    eyes = np.stack([c.origin for c in cs.cameras[:n]])
    steps = np.linalg.norm(np.diff(eyes, axis=0), axis=1)
    assert steps.max() < 2.5 * np.median(steps), steps
    md = cs.metadata["path"]
    assert path_info(cs.metadata) == md and md["kind"] == kind and md["frame_rate_hz"] == TINY.frame_rate_hz
    assert md["speed_mps"] == pytest.approx(steps.sum() * TINY.frame_rate_hz / (n - 1), rel=1e-5)


@pytest.mark.parametrize("kind", PATH_KINDS)
def test_test_views_are_every_kth_frame_and_extrapolation_is_apart(
    stored: dict[str, CaptureSet], kind: str
) -> None:
    cs = stored[kind]
    assert cs.test.tolist() == [3, 9]  # 12 frames, 2 held out: the middles of two stretches of 6
    assert cs.train.tolist() == [i for i in range(12) if i not in (3, 9)]
    assert cs.extrapolation.size == 2
    assert not set(cs.extrapolation.tolist()) & (set(cs.train.tolist()) | set(cs.test.tolist()))
    assert cs.train_set().num_views == 10, "the build never sees the extrapolation views"
    path_poses = np.stack([c.c2w for c in cs.cameras[:12]])
    turn = math.radians(cs.metadata["path"]["extrapolation"]["turn_deg"])
    for j in cs.extrapolation.tolist():
        c2w = cs.cameras[j].c2w
        # off the path: no path frame looks the same way (every one differs by the turn or more)
        cos = np.einsum("ij,nij->n", c2w[:3, :3], path_poses[:, :3, :3])  # trace(R^T R_n)
        angle = np.arccos(np.clip((cos - 1) / 2, -1, 1))
        assert angle.min() >= turn - 1e-6, (kind, j, angle.min(), turn)
        assert abs(c2w[2, 2] - path_poses[:, 2, 2]).min() < 1e-9, "a turn about the vertical keeps the pitch"


def test_mobile_cameras_at_the_stated_height_with_a_fixed_mount(stored: dict[str, CaptureSet]) -> None:
    cs = stored["mobile"]
    gt = cs.ground_truth
    assert gt is not None
    heights = [c.origin[2] for c in cs.cameras]
    # the default height is scale-free: the top of the object
    np.testing.assert_allclose(heights, gt.vertices[:, 2].max(), rtol=0, atol=1e-6)  # PLY: float32
    assert cs.metadata["path"]["camera_height_m"] == pytest.approx(gt.vertices[:, 2].max(), abs=1e-6)
    # looking ahead and to the side at one angle to the heading (the mount is fixed on the base)
    n = TINY.views
    eyes = np.stack([c.origin for c in cs.cameras[:n]])
    heading = np.roll(eyes, -1, axis=0) - np.roll(eyes, 1, axis=0)  # the base drives a loop
    fwd = _forward(cs)[:n]
    side = np.degrees(
        np.arctan2(
            heading[:, 0] * fwd[:, 1] - heading[:, 1] * fwd[:, 0], (heading[:, :2] * fwd[:, :2]).sum(1)
        )
    )
    assert np.ptp(side) < 1e-6 and 45 < side[0] < 90, side
    # as far ahead as keeps the object whole in view: no path frame's object touches the border
    m = cs.mask[:n]
    assert not (m[:, :, 0].any() or m[:, :, -1].any() or m[:, 0, :].any() or m[:, -1, :].any())
    at = CaptureOptions(
        views=3, width=16, height=16, gt_samples=200, gt_grid=4, path="mobile", camera_height=0.25
    )
    np.testing.assert_allclose([c.origin[2] for c in generate_captures(at).cameras], 0.25, atol=1e-12)


def test_wrist_views_look_down_from_close(stored: dict[str, CaptureSet]) -> None:
    cs = stored["wrist"]
    fwd = _forward(cs)
    np.testing.assert_allclose(fwd[:, 2], -math.sin(math.radians(TINY.wrist_tilt_deg)), atol=1e-9)
    hemisphere_distance = cs.metadata["radius"]
    eyes = np.stack([c.origin for c in cs.cameras])
    assert (np.linalg.norm(eyes - cs.bounds.mean(0), axis=1) < hemisphere_distance).all(), (
        "closer than the paper's"
    )
    assert cs.mask.mean() > 0.2, "close range: the object fills much of each view"


def test_orbit_is_a_ring_at_the_stated_elevation() -> None:
    scene = PathScene(
        np.array([0.0, 0.0, 0.5]), 0.5, 3.0, np.array([-0.3, -0.3, 0.0]), np.array([0.3, 0.3, 1.0]), 30.0
    )
    path = camera_path(scene, PathOptions(kind="orbit", views=8, orbit_elevation_deg=20.0))
    rel = path.poses[:, :3, 3] - scene.centre
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), 3.0, atol=1e-12)
    np.testing.assert_allclose(rel[:, 2], 3.0 * math.sin(math.radians(20.0)), atol=1e-12)
    phi = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    np.testing.assert_allclose(np.diff(phi), 2 * math.pi / 8, atol=1e-12)  # counter-clockwise, even


def test_mobile_in_a_room_drives_inside_it() -> None:
    lo, hi = np.array([-2.0, -3.0, 0.0]), np.array([2.0, 3.0, 2.7])
    scene = PathScene((lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2), 10.0, lo, hi, 60.0, room=True)
    path = camera_path(scene, PathOptions(kind="mobile", views=20))
    eyes = path.poses[:, :3, 3]
    assert (eyes[:, :2] > lo[:2]).all() and (eyes[:, :2] < hi[:2]).all()
    np.testing.assert_allclose(eyes[:, 2], 0.45 * 2.7, atol=1e-12)
    assert path.info["inside"] == "room"
    fwd = -path.poses[:, :3, 2]
    outwards = eyes[:, :2] - scene.centre[:2]
    assert ((fwd[:, :2] * outwards).sum(1) > 0).all(), "the camera looks towards the walls"
    assert is_room({"name": "kitchen", "kind": "room"}) and not is_room({"name": "t", "kind": "tabletop"})
    assert not is_room(None) and path_kind(None, {"kind": "room", "default_path": "mobile"}) == "mobile"
    assert path_kind("wrist", {"default_path": "mobile"}) == "wrist" and path_kind(None, None) == "hemisphere"


def test_paths_are_scale_free() -> None:
    """The same scene at 1/20 the size gives the same path at 1/20 the size."""
    base = PathScene(
        np.array([0.0, 0.0, 0.5]), 0.6, 4.0, np.array([-0.3, -0.4, 0.0]), np.array([0.3, 0.4, 1.0]), 17.7
    )
    small = PathScene(
        base.centre / 20, base.sphere_radius / 20, base.radius / 20, base.lo / 20, base.hi / 20, 17.7
    )
    for kind in PATH_KINDS:
        opts = PathOptions(kind=kind, views=10, extrapolation_views=3)
        a, b = camera_path(base, opts), camera_path(small, opts)
        np.testing.assert_allclose(b.poses[:, :3, 3], a.poses[:, :3, 3] / 20, atol=1e-12)
        np.testing.assert_allclose(b.poses[:, :3, :3], a.poses[:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(b.extrapolation[:, :3, 3], a.extrapolation[:, :3, 3] / 20, atol=1e-12)
        np.testing.assert_allclose(b.extrapolation[:, :3, :3], a.extrapolation[:, :3, :3], atol=1e-12)


def test_interval_split() -> None:
    assert [a.tolist() for a in interval_split(10, 0.2)] == [[0, 1, 3, 4, 5, 6, 8, 9], [2, 7]]
    assert interval_split(5, 0.0)[1].size == 0 and interval_split(2, 0.9)[1].tolist() == [1]
    with pytest.raises(ValueError, match="test_fraction"):
        interval_split(4, 1.0)


def test_the_default_hemisphere_capture_is_unchanged(tmp_path: Path) -> None:
    """No path field in a hemisphere capture: the files are those of 70c45d9 (before paths)."""
    opts = CaptureOptions(views=6, width=24, height=20, gt_samples=3000, gt_grid=16)
    assert list(stored_options(opts)) == [
        "object", "views", "width", "height", "fov_deg", "radius", "ground", "test_fraction",
        "seed", "min_elevation_deg", "max_elevation_deg", "gt_grid", "gt_samples",
    ]  # fmt: skip
    cs = generate_captures(opts)
    assert cs.timestamps is None and cs.extrapolation.size == 0 and "path" not in cs.metadata
    assert path_info(cs.metadata) == {"kind": "hemisphere"} and path_info({})["kind"] == "unknown"
    folder = save_captures(cs, tmp_path / "cap")
    doc = json.loads((folder / TRANSFORMS).read_text())
    assert "extrapolation_filenames" not in doc
    assert not {"timestamps", "extrapolation"} & set(doc["repbench"])
    # transforms.json of these options as 70c45d9 wrote it (poses, split, metadata, GT spec)
    digest = hashlib.sha256((folder / TRANSFORMS).read_bytes()).hexdigest()
    require_reference_machine()
    assert digest == BASE_TRANSFORMS_SHA256, digest


# sha256 of transforms.json from `save_captures(generate_captures(opts))` for the options of
# test_the_default_hemisphere_capture_is_unchanged, made with the tree of commit 70c45d9
BASE_TRANSFORMS_SHA256 = "256fcccc92a7fe36586d5ad2e0983dd8751e933c56cd692d5cae375bad5703be"


def test_old_captures_load_with_no_path_fields(tmp_path: Path, box_captures: CaptureSet) -> None:
    back = load_captures(save_captures(box_captures, tmp_path / "cap"))
    assert back.timestamps is None and back.extrapolation.size == 0


def test_stored_path_fields_read_back_and_bad_ones_are_refused(
    stored: dict[str, CaptureSet], tmp_path: Path
) -> None:
    cs = stored["orbit"]
    folder = save_captures(cs, tmp_path / "cap")
    doc = json.loads((folder / TRANSFORMS).read_text())
    names = [doc["frames"][i]["file_path"] for i in cs.extrapolation]
    assert doc["extrapolation_filenames"] == names and not set(names) & set(doc["train_filenames"])
    back = load_captures(folder)
    assert np.array_equal(back.extrapolation, cs.extrapolation) and np.array_equal(
        back.timestamps, cs.timestamps
    )
    for change, message in [
        ({"timestamps": [0.0]}, "repbench.timestamps"),
        ({"timestamps": ["x"] * cs.num_views}, "repbench.timestamps"),
        ({"extrapolation": [0]}, "train and extrapolation splits share"),
        ({"extrapolation": [99]}, "repbench.extrapolation has an index outside"),
    ]:
        bad = json.loads(json.dumps(doc))
        bad["repbench"].update(change)
        (folder / TRANSFORMS).write_text(json.dumps(bad))
        with pytest.raises(CaptureError, match=message.replace(".", r"\.")):
            load_captures(folder)
    # nerfstudio's lists alone (no repbench block split): the extrapolation names are read too
    del doc["repbench"]["train"], doc["repbench"]["test"], doc["repbench"]["extrapolation"]
    (folder / TRANSFORMS).write_text(json.dumps(doc))
    assert np.array_equal(load_captures(folder).extrapolation, cs.extrapolation)


def test_capture_set_refuses_extrapolation_in_the_split(box_captures: CaptureSet) -> None:
    with pytest.raises(ValueError, match="extrapolation views \\[0\\] are also in train/test"):
        replace(box_captures, extrapolation=np.array([0]))
    with pytest.raises(ValueError, match="timestamps"):
        replace(box_captures, timestamps=np.zeros(3))
    cs = replace(box_captures, train=np.zeros(0, np.int64), test=np.zeros(0, np.int64), extrapolation=[15])
    assert cs.train.tolist() == list(range(15)), "the default train split leaves the extrapolation out"


def test_progress_counts_the_extrapolation_views() -> None:
    seen: list[tuple[int, int]] = []
    opts = CaptureOptions(
        views=3, width=8, height=8, gt_samples=200, gt_grid=4, path="orbit", extrapolation_views=2
    )
    generate_captures(opts, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(i, 5) for i in range(1, 6)]


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"path": "circle"}, "path='circle'"),
        ({"path": "orbit", "views": 0}, "views=0"),
        ({"orbit_elevation_deg": 90.0}, "orbit_elevation_deg=90.0"),
        ({"wrist_tilt_deg": 0.0}, "wrist_tilt_deg=0.0"),
        ({"frame_rate_hz": 0.0}, "frame_rate_hz=0.0"),
        ({"camera_height": math.nan}, "camera_height=nan"),
        ({"extrapolation_views": -1}, "extrapolation_views=-1"),
        ({"extrapolation_turn_deg": 0.0}, "extrapolation_turn_deg=0.0"),
    ],
)
def test_bad_path_options_raise_input_error(change: dict[str, object], name: str) -> None:
    with pytest.raises(InputError, match=name.replace(".", r"\.")):
        generate_captures(replace(TINY, **change))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--path", "circle"], "path='circle': unknown camera path; one of hemisphere, orbit, mobile, wrist"),
        (["--path", "mobile", "--views", "0"], "views=0"),
        (["--path", "wrist", "--extrapolation-views", "-2"], "extrapolation_views=-2"),
        (["--size", "64y48"], "Invalid value for '--size'"),
    ],
)
def test_bad_path_and_frame_count_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "cap"), *args])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "cap").exists()


def test_cli_path_and_size(tmp_path: Path) -> None:
    args = ["capture", str(tmp_path / "cap"), "--path", "orbit", "--views", "4", "--size", "24x16"]
    args += ["--extrapolation-views", "1", "--json"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["image"] == [24, 16] and summary["path"] == "orbit"
    assert summary["views"] == 5 and summary["extrapolation"] == 1


def test_nerfstudio_reads_the_path_frames_in_order_and_never_the_extrapolation_views(
    stored: dict[str, CaptureSet], tmp_path: Path
) -> None:
    from test_nerfstudio_interop import nerfstudio_parse  # the same folder: pytest puts it on sys.path

    cs = stored["mobile"]
    folder = save_captures(cs, tmp_path / "cap")
    seen = {split: nerfstudio_parse(folder, split)["images"] for split in ("train", "val", "test")}
    assert [p.name for p in seen["train"]] == [f"frame_{i:05d}.png" for i in cs.train]  # path order
    assert [p.name for p in seen["test"]] == [f"frame_{i:05d}.png" for i in cs.test]
    extrapolation = {f"frame_{i:05d}.png" for i in cs.extrapolation}
    assert not extrapolation & {p.name for images in seen.values() for p in images}
