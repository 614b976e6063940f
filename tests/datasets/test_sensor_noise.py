"""The sensor noise model: its measured statistics match its parameters; `--noise none` is main's bytes."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import cast

import numpy as np
import pytest
from _golden import require_reference_machine
from click.testing import CliRunner
from numpy.typing import NDArray

from repbench.cli.main import main
from repbench.core.camera import Camera, look_at
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.datasets import sensor_noise as N
from repbench.datasets.formats import save_captures
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

# only the axial term of the Kinect preset: what Nguyen et al. measure on a flat wall
AXIAL_ONLY = dataclasses.replace(
    N.KINECT,
    lateral_px=0.0,
    lateral_angle_px=0.0,
    edge_dropout=0.0,
    quant_disparity=0.0,
    min_range=0.0,
    max_range=None,
    rgb_read=0.0,
    rgb_shot=0.0,
    pose_rot_deg=0.0,
    pose_trans=0.0,
)
OFF = N.SensorNoise(name="off")


def nguyen_sigma(z: NDArray[np.float64], theta: float) -> NDArray[np.float64]:
    """Nguyen, Izadi, Lovell 2012: axial sigma in metres at depth z (m), angle theta (rad)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(z) * theta**2 / (math.pi / 2 - theta) ** 2


def camera(width: int, height: int, fov_deg: float = 40.0) -> Camera:
    return Camera.from_fov(fov_deg, width, height, np.eye(4))


def rng(view: int = 0) -> np.random.Generator:
    return N.noise_rng(7, view, N.DEPTH_STREAM)


# ----------------------------------------------------------------------------- depth
@pytest.mark.parametrize("z", [0.6, 1.0, 2.0, 3.5])
def test_flat_wall_std_matches_nguyen(z: float) -> None:
    wall = np.full((128, 128), z)
    out = N.noisy_depth(AXIAL_ONLY, wall, camera(128, 128), rng())
    assert np.isfinite(out).all()
    measured = float(np.std(out.astype(np.float64) - z))
    expected = float(nguyen_sigma(np.array(z), 0.0))
    assert measured == pytest.approx(expected, rel=0.03), (measured, expected)
    assert abs(float(np.mean(out - z))) < 4 * expected / 128  # unbiased: 4 standard errors


def tilted_plane(cam: Camera, z0: float, theta: float) -> NDArray[np.float64]:
    """(H, W) depth of a plane through depth z0 on the axis, its normal tilted by theta about y."""
    x = cam.pixel_dirs_camera()[..., 0]
    return z0 * math.cos(theta) / (math.cos(theta) - x * math.sin(theta))


def test_tilted_wall_follows_the_angle_term() -> None:
    cam, theta = camera(160, 160, fov_deg=30.0), math.radians(60.0)
    plane = tilted_plane(cam, 1.5, theta)
    est = N.normal_angle(plane, cam, 0.05)
    np.testing.assert_allclose(est, theta, atol=1e-6)
    out = N.noisy_depth(AXIAL_ONLY, plane, cam, rng())
    z = (out - plane) / nguyen_sigma(plane, theta)
    assert float(np.std(z)) == pytest.approx(1.0, rel=0.03)
    # the angle term is ~10 % of sigma here: leaving it out would be seen
    without = (out - plane) / nguyen_sigma(plane, 0.0)
    assert float(np.std(without)) > 1.06


def test_lateral_noise_moves_samples_by_rounded_gaussian_pixels() -> None:
    """A vertical step edge: a pixel k columns right of it reads the left side with
    probability P(round(N(0, s)) <= -k) = Phi((0.5 - k) / s)."""
    s = 0.8
    model = dataclasses.replace(OFF, lateral_px=s)
    h, w, edge = 4096, 16, 8
    wall = np.where(np.arange(w) < edge, 1.0, 1.2)[None, :].repeat(h, 0)
    out = N.noisy_depth(model, wall, camera(w, h, fov_deg=60.0), rng())
    for k in (1, 2):
        read_left = float(np.mean(out[:, edge - 1 + k] == 1.0))
        expected = 0.5 * math.erfc(-(0.5 - k) / s / math.sqrt(2))
        assert read_left == pytest.approx(expected, abs=0.02), (k, read_left, expected)
    assert np.all(out[:, edge + 4 :] == np.float32(1.2))  # 4.4 sigma from the edge: never moved


def square_with_step(n: int = 32) -> NDArray[np.float64]:
    """NaN background, a square [8, n-8) seen, its right half 50 % deeper (a discontinuity)."""
    z = np.full((n, n), np.nan)
    z[8 : n - 8, 8 : n - 8] = 1.0
    z[8 : n - 8, n // 2 : n - 8] = 1.5
    return z


def test_dropout_near_edges_only() -> None:
    n = 32
    z = square_with_step(n)
    always = dataclasses.replace(OFF, edge_dropout=1.0, edge_width=2)
    out = N.noisy_depth(always, z, camera(n, n), rng())
    expected = np.zeros((n, n), bool)  # within 2 px of the rim or of the step, inside the square
    expected[8 : n - 8, 8 : n - 8] = True
    expected[10 : n - 10, 10 : n // 2 - 2] = False
    expected[10 : n - 10, n // 2 + 2 : n - 10] = False
    np.testing.assert_array_equal(np.isfinite(z) & np.isnan(out), expected)
    big = np.where(np.isfinite(np.kron(square_with_step(n), np.ones((8, 8)))), 1.0, np.nan)
    half = dataclasses.replace(OFF, edge_dropout=0.5, edge_width=1)
    out = N.noisy_depth(half, big, camera(8 * n, 8 * n), rng())
    ring = N.near_edges(big, 1, 0.05) & np.isfinite(big)
    assert float(np.mean(np.isnan(out[ring]))) == pytest.approx(0.5, abs=0.04)
    assert not np.isnan(out[np.isfinite(big) & ~ring]).any()


def test_range_limit_drops_everything_outside_it() -> None:
    cam = camera(32, 32)
    for z, kept in ((0.3, False), (1.5, True), (3.9, True), (4.2, False)):
        out = N.noisy_depth(
            dataclasses.replace(AXIAL_ONLY, min_range=0.5, max_range=4.0), np.full((32, 32), z), cam, rng()
        )
        assert np.isfinite(out).all() if kept else np.isnan(out).all(), z


def test_disparity_quantisation_step_grows_with_z_squared() -> None:
    k = N.KINECT.quant_disparity
    for z0 in (1.0, 2.0, 4.0):
        ramp = np.linspace(z0 - 0.05, z0 + 0.05, 20_001)
        levels = np.unique(N.quantise(ramp, k, 0.0))
        step = np.median(np.diff(levels))
        assert step == pytest.approx(k * z0**2, rel=0.03), (z0, step)
        assert np.abs(N.quantise(ramp, k, 0.0) - ramp).max() <= 0.51 * k * (z0 + 0.05) ** 2
    fixed = N.quantise(np.linspace(0.5, 0.6, 1001), 0.0, 0.001)
    np.testing.assert_allclose(fixed / 0.001, np.rint(fixed / 0.001), atol=1e-9)
    assert len(np.unique(np.round(fixed, 9))) == 101


# ----------------------------------------------------------------------------- rgb, pose
def test_rgb_noise_std_is_shot_and_read() -> None:
    model = dataclasses.replace(OFF, rgb_read=0.02, rgb_shot=0.01)
    for level in (64, 128):
        img = np.full((128, 128, 3), level, np.uint8)
        out = N.noisy_rgb(model, img, N.noise_rng(0, 0, N.RGB_STREAM))
        i = level / 255
        # rounding to uint8 adds a uniform error of variance 1 / 12 (in counts)
        expected = math.sqrt((0.02**2 + 0.01 * i) * 255**2 + 1 / 12)
        assert float(np.std(out.astype(np.float64))) == pytest.approx(expected, rel=0.03)
    white, black = np.full((64, 64, 3), 255, np.uint8), np.zeros((64, 64, 3), np.uint8)
    assert np.array_equal(N.noisy_rgb(model, white, N.noise_rng(0, 0, 1)), white)  # saturated
    dark = N.noisy_rgb(model, black, N.noise_rng(0, 0, 1))
    assert dark.min() == 0 and 0 < dark.mean() < 0.02 * 255  # clipped at 0, not wrapped


def test_pose_noise_magnitudes() -> None:
    model = dataclasses.replace(OFF, pose_rot_deg=0.5, pose_trans=0.01)
    cam = camera(16, 16)
    rot, trans = [], []
    for i in range(3000):
        noisy = N.noisy_camera(model, cam, N.noise_rng(0, i, N.POSE_STREAM))
        delta = np.linalg.inv(cam.c2w) @ noisy.c2w
        rot.append(np.degrees(N.rotation_vector(delta[:3, :3])))
        trans.append(delta[:3, 3])
    np.testing.assert_allclose(np.std(rot, axis=0), 0.5, rtol=0.05)
    np.testing.assert_allclose(np.std(trans, axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(
        N.rotation_vector(N.rotation_matrix(np.array([0.1, -0.2, 0.3]))), [0.1, -0.2, 0.3]
    )


class _Draws:
    """A stand-in generator whose standard normal draws are given: the rotation vector's, then
    the translation's (the order `noisy_camera` draws them in)."""

    def __init__(self, *draws: list[float]) -> None:
        self._draws = [np.asarray(d, np.float64) for d in draws]

    def standard_normal(self, size: int) -> NDArray[np.float64]:
        out = self._draws.pop(0)
        assert out.shape == (size,)
        return out


def _tilted_camera() -> Camera:
    # away from the world origin and rotated, so that the world and camera frames differ
    c2w = look_at(np.array([2.0, -1.0, 1.5]), np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 1.0]))
    return Camera.from_fov(40.0, 24, 16, c2w)


def test_rotation_noise_turns_the_camera_about_its_own_centre() -> None:
    model = dataclasses.replace(OFF, pose_rot_deg=5.0)
    cam = _tilted_camera()
    for i in range(20):
        noisy = N.noisy_camera(model, cam, N.noise_rng(0, i, N.POSE_STREAM))
        np.testing.assert_allclose(noisy.origin, cam.origin, atol=1e-12)  # it stays where it is
        delta = np.linalg.inv(cam.c2w) @ noisy.c2w
        assert 0 < np.degrees(np.linalg.norm(N.rotation_vector(delta[:3, :3]))) < 30


def test_translation_noise_is_along_the_camera_s_axes() -> None:
    """t ~ N(0, pose_trans^2) per camera axis: a draw t moves the centre by c2w's R @ t."""
    model = dataclasses.replace(OFF, pose_trans=0.01)
    cam = _tilted_camera()
    t = np.array([1.0, -2.0, 0.5])
    noisy = N.noisy_camera(model, cam, cast(np.random.Generator, _Draws([0, 0, 0], list(t))))
    np.testing.assert_allclose(noisy.origin, cam.origin + cam.c2w[:3, :3] @ (0.01 * t), atol=1e-12)
    np.testing.assert_allclose(noisy.c2w[:3, :3], cam.c2w[:3, :3], atol=1e-12)
    # along the optical axis: a draw (0, 0, 1) moves the camera backwards (OpenGL: it looks along -z)
    back = N.noisy_camera(model, cam, cast(np.random.Generator, _Draws([0, 0, 0], [0, 0, 1])))
    forward = -cam.c2w[:3, 2]
    assert np.dot(back.origin - cam.origin, forward) == pytest.approx(-0.01)


def test_relative_units_are_scale_free() -> None:
    """The same relative model on a scene s times larger: the same draws, s times the depth."""
    cam, z = camera(64, 64), tilted_plane(camera(64, 64), 1.0, 0.4)
    z[:, :10] = np.nan
    small = N.noisy_depth(N.HIGH.in_metres(0.05), 0.05 * z, cam, rng())
    large = N.noisy_depth(N.HIGH.in_metres(3.0), 3.0 * z, cam, rng())
    np.testing.assert_array_equal(np.isnan(small), np.isnan(large))
    np.testing.assert_allclose(large / 3.0, small / 0.05, rtol=1e-5)
    assert np.nanstd(large / 3.0 - z) > 0


# ----------------------------------------------------------------------------- parsing
def test_parse_presets_overrides_scale_and_files(tmp_path: Path) -> None:
    assert N.parse_noise("none") is None and N.parse_noise("") is None
    assert N.parse_noise("kinect") == N.KINECT
    twice = N.parse_noise("kinect:scale=2,max_range=none,edge_width=3")
    assert twice is not None and twice.name == "kinect:scale=2,max_range=none,edge_width=3"
    assert (twice.axial_base, twice.lateral_px, twice.rgb_shot) == (0.0024, 1.6, pytest.approx(0.008))
    assert (twice.max_range, twice.edge_width, twice.min_range) == (None, 3, N.KINECT.min_range)
    f = tmp_path / "mine.json"
    f.write_text(json.dumps({"preset": "high", "scale": 0.5, "quant_step": 0.01}))
    mine = N.parse_noise(str(f))
    assert mine is not None and mine.name == "mine.json" and mine.units == "relative"
    assert (mine.axial_quad, mine.quant_step) == (N.HIGH.axial_quad / 2, 0.01)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("nope", "unknown noise preset 'nope'; known: none, kinect"),
        ("kinect:foo=1", "unknown noise field 'foo'"),
        ("kinect:axial_base=x", "axial_base='x': expected a number"),
        ("kinect:axial_base=-1", "axial_base=-1.0: must be a finite number >= 0"),
        ("kinect:edge_dropout=2", "edge_dropout=2.0: is a probability"),
        ("kinect:edge_width=1.5", "edge_width='1.5': must be a whole number"),
        ("kinect:max_range=0.2", "max_range=0.2: must be > min_range"),
        ("kinect:units=mm", "units='mm': must be one of m, relative"),
        ("kinect:scale=nan", "scale=nan: must be a finite number"),
        ("kinect:scale", "expected NAME:field=value"),
    ],
)
def test_parse_errors_name_the_field(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(".", r"\.")):
        N.parse_noise(text)


def test_bad_json_files_are_named(tmp_path: Path) -> None:
    for content, message in (("[1]", "expected a JSON object"), ("{", "not valid JSON")):
        f = tmp_path / "bad.json"
        f.write_text(content)
        with pytest.raises(InputError, match=f"--noise {f}: {message}"):
            N.parse_noise(str(f))
    with pytest.raises(InputError, match="no such file"):
        N.parse_noise(str(tmp_path / "absent.json"))
    f.write_text('{"preset": "nope"}')
    with pytest.raises(InputError, match="field 'preset': unknown noise preset 'nope'"):
        N.parse_noise(str(f))


def test_cli_bad_noise_exits_2_and_writes_nothing(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["capture", str(tmp_path / "cap"), "--noise", "kinect:nope=1"])
    assert res.exit_code == 2 and "unknown noise field 'nope'" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "cap").exists()


# ----------------------------------------------------------------------------- captures
# sha256 of every file of a capture made on main at 70c45d9 (before the sensor model existed),
# on this project's machine (pybullet 3.2.x TinyRenderer, numpy, Pillow): GOLDEN_API from
# save_captures(generate_captures(GOLDEN_OPTIONS)), GOLDEN_CLI from
# `repbench capture OUT --views 4 --size 32` (default ground-truth sizes): the files it changes.
GOLDEN_OPTIONS = CaptureOptions(views=4, width=32, height=32, gt_grid=8, gt_samples=500)
GOLDEN_API = {
    "depth/frame_00000.npy": "d0ef6a98e7d0090eb73ea0fac021528a106780f569c11a6100dccd513b56c3c1",
    "depth/frame_00000.png": "946d821df52a4f033d5d6cfa46a0ffdc25e6ca599f27fd757baf29553a8042bf",
    "depth/frame_00001.npy": "71c80f4803d5ce5d0ccc2e6d6bda38c3b14726f426df1aeb4af1e0444aadbfc6",
    "depth/frame_00001.png": "120bc403b0177f72fdea38091a00a5a00338a6cff4cf0e2345b9673a4034eb64",
    "depth/frame_00002.npy": "9a5da0bf9908f2ebf8278babd78cc4cb65b4ab0fc078d3597371562b87b376c9",
    "depth/frame_00002.png": "d0d285470c55163dc74bbc79dea68e3011414e79dd3003248e81aef6ee2210c9",
    "depth/frame_00003.npy": "218cf770e51e73c005cc14b192589369e497ff39ce43615b31cc82f6c503092a",
    "depth/frame_00003.png": "b2d9079edafe2e840fdf01f03f65f35bffad87c318172ea66215acf489197384",
    "ground_truth/mesh.ply": "1471823bbb9eda06c2302e2238607c308b027cabb43caf26aa3c6da9f7033a7a",
    "ground_truth/occupancy.npz": "4c38fd06a91b47294bc95717f8fbb455413259b47cdffa8a511635ad2a3e0627",
    "ground_truth/surface_points.npy": "ade8b91ffe5d9a4fe8dd7af6ebb1d8271f79fc9c25461d775c2ff5e7cdc694fc",
    "ground_truth/visible_points.npy": "ca3149236b4fa67ee44853b98525c6b4dea4dafe3f3f0695177a3e28323ba580",
    "images/frame_00000.png": "a5506747fa0ada2610ece357f7ba1157862d280e2302e9e4ec3dd6e694b135eb",
    "images/frame_00001.png": "5926d4841554e65a54e0e38c495f79b6fa911f3652c343904d5a289bb22f85ce",
    "images/frame_00002.png": "68ed371ee10d100a9fb182d51458d0870b120a1265a7ca6fd537ed609ba1188f",
    "images/frame_00003.png": "9014b2e157ff271273e3a57d1968aa986c269ce16d64166fc9d4c2d8b165c9e8",
    "masks/frame_00000.png": "a643f5a285c1deae0696da1a5cd19f79c14a6ba75789c30238de058600b3eea7",
    "masks/frame_00001.png": "341ea735142b6a21d69e4a36ac6927a46abfb4076bbe173182bbac91db148d81",
    "masks/frame_00002.png": "7cddab7f954e491b230af2aedb43dd76d17cfcb64ec99a28f75ea34283aaef74",
    "masks/frame_00003.png": "cdd60e8472e28997e510c9aca3fe269f20458a55c1f3be0376889a035f659c83",
    "transforms.json": "72280741d826fa67cc69678275d349654b1cb004ad4faf3fc736b651dafc957b",
}
GOLDEN_CLI = GOLDEN_API | {
    "ground_truth/occupancy.npz": "742237123cf6ca04de4bbb9987f379b6f4dbef3ad26035d719594cbb3344c80f",
    "ground_truth/surface_points.npy": "c29d962b071b269ca31ae2e0ad88ef2e3ca98e8d235008da20b98fc4ad4c4e7b",
    "ground_truth/visible_points.npy": "3176898f3e87855a61359891aebeedf6bdd1a65b96756e4372c6e2b8d3e9dc9b",
    "transforms.json": "0aac604d406c160077b0654627880fb2161c66e8b76bc2fe17983a6c3e06da4a",
}


def file_hashes(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_no_noise_is_mains_bytes(tmp_path: Path) -> None:
    captures = generate_captures(GOLDEN_OPTIONS)
    assert "noise" not in captures.metadata and "noise" not in captures.metadata["options"]
    save_captures(captures, tmp_path / "api")
    require_reference_machine()
    assert file_hashes(tmp_path / "api") == GOLDEN_API


def test_cli_noise_none_is_the_default_capture(tmp_path: Path) -> None:
    """`--noise none` writes the bytes of a capture without the option (made now, on this
    machine), and those of 70c45d9 where this machine reproduces the reference's floats."""
    base = ["capture", "--views", "4", "--size", "32"]
    for name, extra in (("cli", ["--noise", "none"]), ("plain", [])):
        res = CliRunner().invoke(main, [base[0], str(tmp_path / name), *base[1:], *extra])
        assert res.exit_code == 0, res.output
    assert file_hashes(tmp_path / "cli") == file_hashes(tmp_path / "plain")
    require_reference_machine()
    assert file_hashes(tmp_path / "cli") == GOLDEN_CLI


BOX = dict(views=16, width=32, height=32, gt_grid=8, gt_samples=2000)
BOX_NOISE = dataclasses.replace(AXIAL_ONLY, name="box-test", pose_rot_deg=0.3, pose_trans=0.004)


@pytest.fixture(scope="module")
def box_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[CaptureSet, CaptureSet]:
    """The same box (0.4 x 0.3 x 0.2 m, cameras about 2 m away) without and with noise."""
    import trimesh

    path = tmp_path_factory.mktemp("box") / "box.obj"
    trimesh.creation.box(extents=(0.4, 0.3, 0.2)).export(path)
    clean = generate_captures(CaptureOptions(object=str(path), **BOX))  # type: ignore[arg-type]
    noisy = generate_captures(CaptureOptions(object=str(path), noise=BOX_NOISE, **BOX))  # type: ignore[arg-type]
    return clean, noisy


def test_box_capture_depth_noise_matches_the_model(box_pair: tuple[CaptureSet, CaptureSet]) -> None:
    clean, noisy = box_pair
    residuals = []
    for i in clean.train:
        z = clean.depth[i].astype(np.float64)
        theta = N.normal_angle(z, clean.cameras[i], 0.05)
        ok = np.isfinite(z) & (theta < math.radians(60))  # a face seen well, not grazing
        residuals.append((noisy.depth[i][ok] - z[ok]) / nguyen_sigma(z[ok], theta[ok]))
    r = np.concatenate(residuals)
    assert len(r) > 2000
    assert float(np.std(r)) == pytest.approx(1.0, rel=0.05)


def test_box_capture_keeps_held_out_views_and_ground_truth_exact(
    box_pair: tuple[CaptureSet, CaptureSet],
) -> None:
    clean, noisy = box_pair
    assert np.array_equal(clean.train, noisy.train) and np.array_equal(clean.test, noisy.test)
    assert np.array_equal(clean.mask, noisy.mask)
    for i in clean.test:
        assert np.array_equal(clean.rgb[i], noisy.rgb[i])
        np.testing.assert_array_equal(clean.depth[i], noisy.depth[i])
        np.testing.assert_array_equal(clean.cameras[i].c2w, noisy.cameras[i].c2w)
    moved = [np.linalg.norm(clean.cameras[i].origin - noisy.cameras[i].origin) for i in clean.train]
    assert 0 < np.median(moved) < 5 * 0.004 * math.sqrt(3)
    cg, ng = clean.ground_truth, noisy.ground_truth
    assert cg is not None and ng is not None and cg.visible_points is not None
    np.testing.assert_array_equal(cg.visible_points, ng.visible_points)  # from the exact cameras
    np.testing.assert_array_equal(cg.surface_points, ng.surface_points)
    meta = noisy.metadata["noise"]
    assert meta["name"] == "box-test" and meta["axial_quad"] == 0.0019 and meta["length_unit_m"] == 1.0
    assert "noise" not in noisy.metadata["options"]


def test_noisy_captures_are_deterministic(tmp_path: Path) -> None:
    opts = dataclasses.replace(GOLDEN_OPTIONS, noise=N.HIGH)
    save_captures(generate_captures(opts), tmp_path / "a")
    save_captures(generate_captures(opts), tmp_path / "b")
    a, b = file_hashes(tmp_path / "a"), file_hashes(tmp_path / "b")
    assert a == b
    # the noise has its own stream: the ground truth and the masks are the noise-free capture's
    # (4 views: all train)
    save_captures(generate_captures(GOLDEN_OPTIONS), tmp_path / "clean")
    clean = file_hashes(tmp_path / "clean")
    same = {k for k in a if a[k] == clean.get(k)}
    assert {"ground_truth/mesh.ply", "ground_truth/surface_points.npy", "masks/frame_00000.png"} <= same
    assert a["images/frame_00001.png"] != clean["images/frame_00001.png"]  # a train view
    doc = json.loads((tmp_path / "a" / "transforms.json").read_text())["repbench"]
    assert doc["metadata"]["noise"]["name"] == "high" and doc["metadata"]["noise"]["units"] == "relative"
    assert doc["metadata"]["noise"]["length_unit_m"] == pytest.approx(doc["metadata"]["radius"])


def test_default_options_keep_mains_record_and_cache_key() -> None:
    """The cache key hashes `stored_options`: main's 13 fields, no `noise` key at its default."""
    from repbench.datasets.pybullet_capture import stored_options

    mains = {
        "object": "r2d2.urdf",
        "views": 106,
        "width": 100,
        "height": 100,
        "fov_deg": 17.70,
        "radius": None,
        "ground": True,
        "test_fraction": 0.1,
        "seed": 0,
        "min_elevation_deg": 10.0,
        "max_elevation_deg": 90.0,
        "gt_grid": 64,
        "gt_samples": 200_000,
    }
    assert stored_options(CaptureOptions()) == mains
    assert stored_options(CaptureOptions(noise=N.LOW))["noise"] == N.LOW.to_dict()


def test_cli_capture_with_noise_records_the_model(tmp_path: Path) -> None:
    args = [
        "capture",
        str(tmp_path / "cap"),
        "--views",
        "4",
        "--size",
        "16",
        "--noise",
        "low:scale=2",
        "--json",
    ]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["noise"].startswith("low:scale=2")
    meta = json.loads((tmp_path / "cap" / "transforms.json").read_text())["repbench"]["metadata"]
    assert meta["noise"]["name"] == "low:scale=2" and meta["noise"]["axial_quad"] == 2 * N.LOW.axial_quad
