"""A sensor model applied at capture time: noisy depth, RGB and poses of the train views.

The renderer gives exact images and poses; a robot's sensor does not. `SensorNoise` holds the
parameters of a depth camera (axial noise growing with the square of the distance, lateral
noise, dropout near depth edges and outside a range, quantisation), of its colour camera
(Gaussian shot and read noise, uint8 clipping) and of the pose estimate stored with each view.
`apply_sensor_noise` applies it to the **train views only**: the held-out views stay exact,
because they are the reference every map is scored against, and so do the ground truth and
the rendering itself (a noisy pose is a wrong *label* on an exact image, as odometry drift is).

Depth model, per pixel of a view (z: the exact depth in metres along the optical axis; theta:
the angle between the surface normal, estimated from the exact depth image, and the optical
axis, as Nguyen et al. rotate their target; capped at `MAX_THETA_DEG`):

1. lateral: the pixel reads the depth of a pixel offset by round(N(0, sigma_L)) in u and in v,
   sigma_L = lateral_px + lateral_angle_px * theta / (pi/2 - theta) pixels (Nguyen et al.'s
   lateral model), so edges jitter and spill one or two pixels into the background;
2. axial: z + N(0, sigma_z), sigma_z = axial_base + axial_quad * (z - axial_z0)^2
   + axial_angle / sqrt(z) * theta^2 / (pi/2 - theta)^2 (Nguyen, Izadi and Lovell 2012,
   "Modeling Kinect sensor noise for improved 3D reconstruction and tracking", eq. for 10 to
   80 degrees);
3. quantisation: in disparity (the depth step is quant_disparity * z^2, as a stereo or
   structured-light sensor whose disparity has a fixed sub-pixel step), then to a fixed
   quant_step;
4. dropout: no return (NaN) with probability edge_dropout within edge_width pixels of a depth
   discontinuity (a 4-neighbour with no depth, or one whose depth differs by more than
   edge_jump * z: relative, so it holds at any scale), and always outside
   [min_range, max_range] (checked on the exact depth: the sensor's working range).

RGB: I in [0, 1], I + N(0, sqrt(rgb_read^2 + rgb_shot * I)), rounded and clipped to uint8; a
channel at 255 is saturated (its signal is at or beyond full scale) and stays 255, so the white
background stays the background. Pose: the stored camera-to-world becomes c2w @ [R(w), t] with
the rotation vector w ~ N(0, pose_rot_deg^2) and t ~ N(0, pose_trans^2) per camera axis.

Units: `units="m"` gives every length in metres: real sensors' presets are physics, so they
are in metres and suit objects at their working range (R2D2's cameras at 4.6 m are at the
end of a Kinect's). `units="relative"` gives every length as a multiple of the capture's
camera distance (`length_unit`), so the `low` and `high` presets mean the same at 5 cm and at
3 m. The draws come from their own generator stream (`noise_rng`: the capture seed and a fixed
key), so adding noise never shifts the poses, split or ground-truth samples.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.errors import InputError
from repbench.core.schema import parse_json, validate
from repbench.datasets.scene_schema import NoiseDoc

# the seed sequence's first spawn key: noise draws never share a stream with other draws
NOISE_KEY = 0x6E6F6973  # "nois"
DEPTH_STREAM, RGB_STREAM, POSE_STREAM = 0, 1, 2
MAX_THETA_DEG = 80.0  # Nguyen et al. fit theta up to about 80 degrees; beyond, the term diverges
UNITS = ("m", "relative")
MAX_EDGE_WIDTH_PX = 4096  # the capture's largest image side
MAX_NOISE_VALUE = 1e6
MAX_NOISE_FILE_BYTES = 1 << 16  # a noise file is a preset and a few numbers
# fields that are standard deviations (or a variance gain) and grow with `scale`
_AMPLITUDES = ("axial_base", "axial_quad", "axial_angle", "lateral_px", "lateral_angle_px")
_AMPLITUDES_MORE = ("rgb_read", "pose_rot_deg", "pose_trans")


@dataclass(frozen=True)
class SensorNoise:
    """The sensor model's parameters (see the module docstring for the formulas).

    Attributes:
        name: the preset or file it came from, with its overrides (`kinect:scale=2`).
        units: "m" (lengths in metres) or "relative" (lengths in camera distances).
        axial_base, axial_quad, axial_z0, axial_angle: sigma_z(z, theta) in lengths; axial_quad
            in 1 / length, axial_angle in length^1.5.
        lateral_px, lateral_angle_px: sigma_L in pixels (its constant and its angle term).
        edge_dropout: probability in [0, 1] that a pixel near a depth edge gives no return.
        edge_width: pixels from a depth edge that count as near it (0: no edge dropout).
        edge_jump: relative depth jump |dz| / z that makes a discontinuity.
        min_range, max_range: the working range in lengths; max_range None: unlimited.
        quant_disparity: depth step quant_disparity * z^2 (1 / length); 0: none.
        quant_step: a fixed depth step in lengths (e.g. 0.001 m); 0: none.
        rgb_read: read-noise standard deviation in [0, 1] intensity units.
        rgb_shot: shot-noise variance gain (variance rgb_shot * I at intensity I in [0, 1]).
        pose_rot_deg: per-axis standard deviation of the rotation-vector error, degrees.
        pose_trans: per-axis standard deviation of the translation error, lengths.
    """

    name: str = "custom"
    units: str = "m"
    axial_base: float = 0.0
    axial_quad: float = 0.0
    axial_z0: float = 0.0
    axial_angle: float = 0.0
    lateral_px: float = 0.0
    lateral_angle_px: float = 0.0
    edge_dropout: float = 0.0
    edge_width: int = 0
    edge_jump: float = 0.05
    min_range: float = 0.0
    max_range: float | None = None
    quant_disparity: float = 0.0
    quant_step: float = 0.0
    rgb_read: float = 0.0
    rgb_shot: float = 0.0
    pose_rot_deg: float = 0.0
    pose_trans: float = 0.0

    def __post_init__(self) -> None:
        _validate(self)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def in_metres(self, length_unit: float) -> SensorNoise:
        """The same model with every length in metres (`length_unit`: metres per length unit;
        ignored for units "m")."""
        if self.units == "m":
            return self
        L = float(length_unit)
        return dataclasses.replace(
            self,
            units="m",
            axial_base=self.axial_base * L,
            axial_quad=self.axial_quad / L,  # L * q * (z / L - z0)^2 = (q / L) (z - z0 L)^2
            axial_z0=self.axial_z0 * L,
            axial_angle=self.axial_angle * L**1.5,  # L * a / sqrt(z / L)
            min_range=self.min_range * L,
            max_range=None if self.max_range is None else self.max_range * L,
            quant_disparity=self.quant_disparity / L,
            quant_step=self.quant_step * L,
            pose_trans=self.pose_trans * L,
        )

    def sigma_z(self, z: NDArray[np.floating], theta: NDArray[np.floating]) -> NDArray[np.float64]:
        """Axial standard deviation (lengths) at depth z (lengths) and angle theta (radians)."""
        z = np.asarray(z, np.float64)
        t = np.minimum(np.asarray(theta, np.float64), math.radians(MAX_THETA_DEG))
        angle = self.axial_angle / np.sqrt(np.maximum(z, 1e-12)) * t**2 / (math.pi / 2 - t) ** 2
        return np.asarray(self.axial_base + self.axial_quad * (z - self.axial_z0) ** 2 + angle)

    def sigma_lateral(self, theta: NDArray[np.floating]) -> NDArray[np.float64]:
        """Lateral standard deviation in pixels at angle theta (radians)."""
        t = np.minimum(np.asarray(theta, np.float64), math.radians(MAX_THETA_DEG))
        return np.asarray(self.lateral_px + self.lateral_angle_px * t / (math.pi / 2 - t))

    def scaled(self, factor: float) -> SensorNoise:
        """Every noise amplitude (standard deviations) times `factor`; the shot-noise variance
        gain times factor^2. Ranges, dropout, quantisation and edge settings are unchanged."""
        if not (math.isfinite(factor) and factor >= 0):
            raise InputError(f"noise scale={factor!r}: must be a finite number >= 0")
        changes: dict[str, Any] = {k: getattr(self, k) * factor for k in (*_AMPLITUDES, *_AMPLITUDES_MORE)}
        changes["rgb_shot"] = self.rgb_shot * factor**2
        return dataclasses.replace(self, **changes)


def _validate(model: SensorNoise) -> None:
    """Raises InputError naming the field of a value the model cannot use."""

    def bad(name: str, why: str) -> InputError:
        return InputError(f"noise model {model.name!r}: {name}={getattr(model, name)!r}: {why}")

    if model.units not in UNITS:
        raise bad("units", f"must be one of {', '.join(UNITS)}")
    for f in fields(model):
        v = getattr(model, f.name)
        if f.name in ("name", "units") or (f.name == "max_range" and v is None):
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise bad(f.name, "must be a finite number >= 0")
    if not isinstance(model.edge_width, int):
        raise bad("edge_width", "must be a whole number of pixels")
    if model.edge_width > MAX_EDGE_WIDTH_PX:
        raise bad("edge_width", f"must be at most {MAX_EDGE_WIDTH_PX} pixels (the largest image side)")
    for f in fields(model):  # amplitudes and ranges: no sensor's is anywhere near 1e6 (m or px)
        v = getattr(model, f.name)
        if isinstance(v, float | int) and not isinstance(v, bool) and v > MAX_NOISE_VALUE:
            raise bad(f.name, f"must be at most {MAX_NOISE_VALUE:g}")
    if model.edge_dropout > 1:
        raise bad("edge_dropout", "is a probability, in [0, 1]")
    if model.edge_jump <= 0:
        raise bad("edge_jump", "must be > 0")
    if model.max_range is not None and model.max_range <= model.min_range:
        raise bad("max_range", f"must be > min_range ({model.min_range})")
    if model.rgb_read > 1 or model.rgb_shot > 1:
        raise bad("rgb_read" if model.rgb_read > 1 else "rgb_shot", "is in intensity units, at most 1")


# ----------------------------------------------------------------------------- presets
# Kinect v1 (structured light). Axial and lateral: Nguyen, Izadi, Lovell 2012 (their fits).
# Range 0.5 to 4 m: the sensor's default-mode working range. Quantisation: 1/8-pixel disparity
# with a 7.5 cm baseline and a 580 px focal length, step z^2 / (8 * 0.075 * 580) = 0.00287 z^2
# (Khoshelham and Oude Elberink 2012, 7 cm at 5 m). Edge dropout (shadowed and mixed pixels at
# edges): our assumption, half the pixels within one pixel of an edge. RGB and pose: typical
# magnitudes of a consumer camera and of visual odometry over a short scan, our assumptions.
KINECT = SensorNoise(
    name="kinect",
    axial_base=0.0012,
    axial_quad=0.0019,
    axial_z0=0.4,
    axial_angle=0.0001,
    lateral_px=0.8,
    lateral_angle_px=0.035,
    edge_dropout=0.5,
    edge_width=1,
    min_range=0.5,
    max_range=4.0,
    quant_disparity=0.00287,
    rgb_read=0.01,
    rgb_shot=0.002,
    pose_rot_deg=0.1,
    pose_trans=0.002,
)
# Intel RealSense D435 (active stereo). Axial: Intel's depth RMS error model
# z^2 * subpixel / (focal * baseline), subpixel 0.08, baseline 0.050 m, focal 424 / tan(43.5 deg)
# = 447 px at 848 x 480: 0.0036 z^2 ("Tuning depth cameras for best performance", Intel
# whitepaper). Range 0.3 to 10 m (datasheet); depth unit 1 mm. Stereo matching fails more at
# edges (our assumption: half the pixels within two pixels); lateral 0.5 px, RGB and pose as
# for the Kinect: our assumptions.
REALSENSE = SensorNoise(
    name="realsense",
    axial_quad=0.0036,
    lateral_px=0.5,
    edge_dropout=0.5,
    edge_width=2,
    min_range=0.3,
    max_range=10.0,
    quant_step=0.001,
    rgb_read=0.01,
    rgb_shot=0.002,
    pose_rot_deg=0.1,
    pose_trans=0.002,
)
# A lidar-like range sensor on a dense image (no scan pattern): constant range noise, the
# Velodyne VLP-16 datasheet's "typical accuracy +-3 cm" read as two standard deviations; range
# 100 m; 2 mm range resolution; mixed returns at edges (our assumption: a third of the edge
# pixels); no lateral noise (a narrow beam). Poses from a lidar odometry: our assumption.
LIDAR = SensorNoise(
    name="lidar",
    axial_base=0.015,
    edge_dropout=0.3,
    edge_width=1,
    min_range=0.5,
    max_range=100.0,
    quant_step=0.002,
    pose_rot_deg=0.05,
    pose_trans=0.005,
)
# Scale-free levels for sweeps, lengths in camera distances L: sigma_z = axial_quad * z^2 / L,
# at z = L 0.15 % of the distance (low: a little below the Kinect's 0.19 % at 1 m) and 0.5 %
# (high: the Kinect's 0.47 % at 3 m); no range limit, so the whole object stays in view at any
# scale. The other terms of both levels are our assumptions, in proportion.
LOW = SensorNoise(
    name="low",
    units="relative",
    axial_quad=0.0015,
    lateral_px=0.3,
    edge_dropout=0.2,
    edge_width=1,
    rgb_read=0.005,
    rgb_shot=0.001,
    pose_rot_deg=0.05,
    pose_trans=0.0005,
)
HIGH = SensorNoise(
    name="high",
    units="relative",
    axial_quad=0.005,
    lateral_px=0.8,
    edge_dropout=0.5,
    edge_width=2,
    quant_disparity=0.002,
    rgb_read=0.02,
    rgb_shot=0.01,
    pose_rot_deg=0.2,
    pose_trans=0.002,
)
PRESETS: dict[str, SensorNoise] = {
    "kinect": KINECT,
    "structured_light": dataclasses.replace(KINECT, name="structured_light"),
    "realsense": REALSENSE,
    "stereo": dataclasses.replace(REALSENSE, name="stereo"),
    "lidar": LIDAR,
    "low": LOW,
    "high": HIGH,
}
NONE_NAMES = ("none", "")


# ----------------------------------------------------------------------------- parsing
def parse_noise(text: str) -> SensorNoise | None:
    """The model a `--noise` text names: None for "none" (no noise, today's captures).

    Forms: a preset name (`PRESETS`), a preset with overrides `kinect:scale=2,max_range=3`
    (any field, or `scale` which multiplies the amplitudes, applied after the fields), or a
    JSON file (`*.json`): an object with an optional "preset" to start from, an optional
    "scale" and any fields.

    Raises:
        InputError: an unknown preset or field, an unreadable value or file (named).
    """
    text = text.strip()
    if text.lower() in NONE_NAMES:
        return None
    if text.lower().endswith(".json"):
        return _from_json(Path(text))
    name, _, rest = text.partition(":")
    changes: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--noise {text!r}: expected NAME:field=value,... (got {item!r})")
        changes[key.strip()] = value.strip()
    return _build(_preset(name.strip(), f"--noise {text!r}"), changes, text, f"--noise {text!r}")


def _preset(name: str, where: str) -> SensorNoise:
    if name not in PRESETS:
        raise InputError(f"{where}: unknown noise preset {name!r}; known: none, {', '.join(PRESETS)}")
    return PRESETS[name]


def _build(base: SensorNoise, changes: Mapping[str, Any], name: str, where: str) -> SensorNoise:
    """`base` with `changes` (texts or JSON values) applied, then `scale`; named `name`."""
    known = {f.name: f for f in fields(SensorNoise) if f.name != "name"}
    values: dict[str, Any] = {}
    scale = 1.0
    for key, raw in changes.items():
        if key == "scale":
            scale = _number(raw, f"{where}: scale")
        elif key not in known:
            raise InputError(f"{where}: unknown noise field {key!r}; known: scale, {', '.join(known)}")
        else:
            values[key] = _field_value(key, raw, f"{where}: {key}")
    return dataclasses.replace(base, name=name, **values).scaled(scale)


def _field_value(key: str, raw: Any, where: str) -> Any:
    """A field's value from a CLI text or a JSON value."""
    if key == "units":
        return str(raw)
    if key == "max_range" and (raw is None or (isinstance(raw, str) and raw.lower() in ("none", "inf"))):
        return None
    value = _number(raw, where)
    if key == "edge_width":
        if not float(value).is_integer():
            raise InputError(f"{where}={raw!r}: must be a whole number of pixels")
        return int(value)
    return value


def _number(raw: Any, where: str) -> float:
    if isinstance(raw, bool):
        raise InputError(f"{where}={raw!r}: expected a number")
    try:
        return float(raw)
    except (TypeError, ValueError):
        raise InputError(f"{where}={raw!r}: expected a number") from None


def _from_json(path: Path) -> SensorNoise:
    """The model of a JSON file (see `parse_noise`)."""
    where = f"--noise {path}"
    try:
        if path.exists() and not path.is_file():  # a FIFO would block read_bytes forever
            raise InputError(f"{where}: not a regular file")
        if path.stat().st_size > MAX_NOISE_FILE_BYTES:
            raise InputError(f"{where}: over {MAX_NOISE_FILE_BYTES} bytes; a noise file is a few fields")
        doc = parse_json(path.read_bytes().decode("utf-8"), where)
    except FileNotFoundError:
        raise InputError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: cannot read it as JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a JSON object of noise fields, got {type(doc).__name__}")
    # every field a finite number in range, the preset and name short strings (scene_schema)
    validate(NoiseDoc, doc, where)
    doc = dict(doc)
    preset = doc.pop("preset", None)
    base = SensorNoise() if preset is None else _preset(str(preset), f"{where}: field 'preset'")
    doc.pop("name", None)  # the file names the model
    return _build(base, doc, path.name, where)


# ----------------------------------------------------------------------------- applying
def noise_rng(seed: int, view: int, stream: int) -> np.random.Generator:
    """The generator of one view's `stream` (DEPTH_STREAM, RGB_STREAM or POSE_STREAM): its own
    spawn key, so the noise neither shifts nor depends on any other random draw."""
    return np.random.default_rng(np.random.SeedSequence(seed % 2**64, spawn_key=(NOISE_KEY, view, stream)))


def apply_sensor_noise(
    model: SensorNoise,
    rgb: NDArray[np.uint8],
    depth: NDArray[np.float32],
    cameras: Sequence[Camera],
    views: Sequence[int] | NDArray[np.integer[Any]],
    length_unit: float,
    seed: int,
) -> tuple[NDArray[np.uint8], NDArray[np.float32], list[Camera], dict[str, Any]]:
    """The capture as the sensor would record it: `views` noisy, every other view exact.

    Args:
        model: the sensor model.
        rgb: (N, H, W, 3) uint8 exact images. depth: (N, H, W) float32 exact depth in metres
            along the optical axis, NaN where nothing is seen. cameras: N exact cameras.
        views: indices of the views to make noisy (the train views).
        length_unit: metres per length unit of a "relative" model (the camera distance).
        seed: the capture seed.

    Returns:
        rgb, depth (new arrays), the cameras to store (noisy poses for `views`) and the
        metadata of the model: its fields, the length unit, the model in metres, the views.
    """
    m = model.in_metres(length_unit)
    rgb, depth, cams = rgb.copy(), depth.copy(), list(cameras)
    for i in (int(v) for v in views):
        depth[i] = noisy_depth(m, depth[i], cameras[i], noise_rng(seed, i, DEPTH_STREAM))
        rgb[i] = noisy_rgb(m, rgb[i], noise_rng(seed, i, RGB_STREAM))
        cams[i] = noisy_camera(m, cameras[i], noise_rng(seed, i, POSE_STREAM))
    meta = {
        **model.to_dict(),
        "length_unit_m": float(length_unit) if model.units == "relative" else 1.0,
        "in_metres": {k: v for k, v in m.to_dict().items() if k not in ("name", "units")},
        "applied_to": "train views (held-out views, ground truth and rendering stay exact)",
    }
    return rgb, depth, cams, meta


def noisy_depth(
    m: SensorNoise, depth: NDArray[np.floating], cam: Camera, rng: np.random.Generator
) -> NDArray[np.float32]:
    """One view's depth through the sensor (module docstring, steps 1 to 4).

    Args:
        m: the model in metres. depth: (H, W) exact depth in metres, NaN where nothing is seen.
        cam: its camera (intrinsics for the surface normals). rng: the view's depth stream.

    Returns:
        (H, W) float32 metres, NaN where the sensor gives no return.
    """
    z = np.asarray(depth, np.float64)
    theta = normal_angle(z, cam, m.edge_jump)
    # every pixel jitters, the unseen ones too (at theta 0): so edges spill both ways
    su, sv = _lateral_offsets(m.sigma_lateral(np.nan_to_num(theta, nan=0.0)), rng)
    z_src, th_src = z[sv, su], theta[sv, su]
    out = z_src + rng.standard_normal(z.shape) * m.sigma_z(np.nan_to_num(z_src, nan=1.0), th_src)
    out = quantise(out, m.quant_disparity, m.quant_step)
    drop = rng.random(z.shape) < m.edge_dropout
    out[drop & near_edges(z, m.edge_width, m.edge_jump)] = np.nan
    out[~((z_src >= m.min_range) & (z_src <= (math.inf if m.max_range is None else m.max_range)))] = np.nan
    return out.astype(np.float32)


def _lateral_offsets(
    sigma_px: NDArray[np.float64], rng: np.random.Generator
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(H, W) source column and row of every pixel: itself plus round(N(0, sigma)) in u and v,
    clamped to the image (a pixel off the image has no return either way)."""
    h, w = sigma_px.shape
    du = np.rint(rng.standard_normal((h, w)) * sigma_px).astype(np.intp)
    dv = np.rint(rng.standard_normal((h, w)) * sigma_px).astype(np.intp)
    vv, uu = np.mgrid[0:h, 0:w]
    return np.clip(uu + du, 0, w - 1), np.clip(vv + dv, 0, h - 1)


def quantise(z: NDArray[np.float64], disparity: float, step: float) -> NDArray[np.float64]:
    """Depth rounded in disparity (step disparity * z^2), then to a fixed step (metres).

    A disparity d = 1 / (disparity * z) in sub-pixel steps is rounded to a whole step, so the
    depth step there is dz = disparity * z^2; a zero coefficient or step leaves z as it is.
    """
    out = np.array(z, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        if disparity > 0:
            d = np.maximum(np.rint(1.0 / (disparity * out)), 1.0)  # at least one step: finite depth
            out = np.where(np.isfinite(out) & (out > 0), 1.0 / (disparity * d), out)
        if step > 0:
            out = np.rint(out / step) * step
    return out


def _neighbours_ok(z: NDArray[np.float64], jump: float, axis: int) -> NDArray[np.bool_]:
    """(H, W) whether the pixel and the next one along `axis` are both seen and on one surface
    (|dz| <= jump * z); False in the last row or column."""
    a = z
    b = np.roll(z, -1, axis=axis)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(a) & np.isfinite(b) & (np.abs(a - b) <= jump * np.minimum(a, b))
    last = [slice(None), slice(None)]
    last[axis] = slice(-1, None)
    ok[tuple(last)] = False
    return ok


def near_edges(z: NDArray[np.float64], width: int, jump: float) -> NDArray[np.bool_]:
    """(H, W) pixels within `width` pixels (4-connected steps) of a depth discontinuity, on
    either side of it: a 4-neighbour pair of which one sees nothing, or whose depths differ by
    more than jump * z. The image border is no discontinuity (what lies beyond is unknown, not
    empty). width 0: none."""
    from scipy.ndimage import binary_dilation

    seen = np.isfinite(z)
    if width <= 0 or not seen.any():
        return np.zeros(z.shape, bool)
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        inner = np.ones(z.shape, bool)
        last = [slice(None), slice(None)]
        last[axis] = slice(-1, None)
        inner[tuple(last)] = False  # the pair (last, beyond) does not exist
        either = seen | np.roll(seen, -1, axis=axis)
        broken = inner & either & ~_neighbours_ok(z, jump, axis)  # (p, p + 1) split by an edge
        edge |= broken | np.roll(broken, 1, axis=axis)
    if width > 1:
        edge = binary_dilation(edge, iterations=width - 1)
    return edge


def normal_angle(z: NDArray[np.float64], cam: Camera, jump: float) -> NDArray[np.float64]:
    """(H, W) angle in radians between the surface normal and the optical axis, from the exact
    depth by central differences of the camera-frame points (one-sided at a discontinuity or a
    border); 0 where a pixel has no neighbour on its surface along an axis, NaN where unseen."""
    p = cam.pixel_dirs_camera() * z[..., None]  # camera frame, z = -depth
    tangents = []
    for axis in (0, 1):
        fwd = _neighbours_ok(z, jump, axis)
        bwd = np.roll(fwd, 1, axis=axis)
        first = [slice(None), slice(None)]
        first[axis] = slice(0, 1)
        bwd[tuple(first)] = False
        nxt, prv = np.roll(p, -1, axis=axis), np.roll(p, 1, axis=axis)
        cur = np.nan_to_num(p)
        t = np.where(fwd[..., None], np.nan_to_num(nxt) - cur, 0.0)
        t = t + np.where(bwd[..., None], cur - np.nan_to_num(prv), 0.0)
        tangents.append((t, fwd | bwd))
    (tv, okv), (tu, oku) = tangents
    n = np.cross(tu, tv)
    norm = np.linalg.norm(n, axis=-1)
    cos = np.abs(n[..., 2]) / np.where(norm > 0, norm, 1.0)
    theta = np.where(oku & okv & (norm > 0), np.arccos(np.clip(cos, 0.0, 1.0)), 0.0)
    return np.where(np.isfinite(z), theta, np.nan)


def noisy_rgb(m: SensorNoise, rgb: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 with shot and read noise, rounded and clipped; saturated (255) stays."""
    if m.rgb_read == 0 and m.rgb_shot == 0:
        return rgb.copy()
    i = rgb.astype(np.float64) / 255.0
    sigma = np.sqrt(m.rgb_read**2 + m.rgb_shot * i)
    out = np.clip(np.rint((i + rng.standard_normal(i.shape) * sigma) * 255.0), 0, 255).astype(np.uint8)
    return np.where(rgb == 255, rgb, out)


def noisy_camera(m: SensorNoise, cam: Camera, rng: np.random.Generator) -> Camera:
    """The camera with its pose perturbed in its own frame: c2w @ [R(w) | t]."""
    if m.pose_rot_deg == 0 and m.pose_trans == 0:
        return cam
    w = rng.standard_normal(3) * math.radians(m.pose_rot_deg)
    t = rng.standard_normal(3) * m.pose_trans
    delta = np.eye(4)
    delta[:3, :3] = rotation_matrix(w)
    delta[:3, 3] = t
    return dataclasses.replace(cam, c2w=cam.c2w @ delta)


def rotation_matrix(w: NDArray[np.floating]) -> NDArray[np.float64]:
    """(3, 3) rotation of the rotation vector `w` (axis times angle in radians; Rodrigues)."""
    w = np.asarray(w, np.float64)
    angle = float(np.linalg.norm(w))
    if angle == 0.0:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def rotation_vector(r: NDArray[np.floating]) -> NDArray[np.float64]:
    """The rotation vector (radians) of a (3, 3) rotation, angle below pi (the inverse of
    `rotation_matrix` there)."""
    r = np.asarray(r, np.float64)
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    if angle < 1e-12:
        return np.zeros(3)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v * angle / (2 * math.sin(angle))
