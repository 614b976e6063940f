"""Render a capture set of one object or a scene with PyBullet's CPU TinyRenderer, headless.

The paper's setup by default: R2D2 from pybullet_data on a ground plane, 106 views on the upper
hemisphere looking at the object, vertical field of view 17.70 degrees, 100 x 100 pixels. Any
URDF or mesh file can be the object, or a scene (`repbench.datasets.scenes`: a preset or a
JSON/TOML list of bodies with poses) the whole subject. Ground truth comes from the simulator's
shape data (`repbench.datasets.ground_truth`), not from the images.

Conventions (see `repbench.core.captures.CaptureSet`): depth is metres along the optical axis
and NaN off the object; the mask is the segmentation ids of the object or of every scene body
(the ground plane is never part of it, though it stays visible in the RGB images); cameras
are OpenGL camera-to-world.
With a sensor model (`CaptureOptions.noise`, `repbench.datasets.sensor_noise`) the train views
are what the sensor records: their depth may be NaN on the mask (dropout) and finite just off
it (edges spill), and their cameras are the noisy pose estimates; the mask stays exact.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import InputError
from repbench.core.poses import interval_split, split_views
from repbench.core.visibility import visible_points
from repbench.datasets.formats import MAX_GT_GRID as formats_MAX_GT_GRID
from repbench.datasets.formats import MAX_IMAGE_SIDE, MAX_TOTAL_PIXELS, MAX_VIEWS
from repbench.datasets.ground_truth import Part, body_parts, parts_ground_truth, parts_mesh, scene_parts
from repbench.datasets.parallel_render import (
    RenderPool,
    Subject,
    ViewSpec,
    can_start_workers,
    default_workers,
)
from repbench.datasets.paths import PATHS, CameraPath, PathOptions, PathScene, camera_path, is_room, path_kind
from repbench.datasets.scenes import GROUND, MAX_COORD_M, OBJECT_PRESETS, Body, Scene, load_scene
from repbench.datasets.sensor_noise import SensorNoise, apply_sensor_noise

_T = TypeVar("_T")

MESH_SUFFIXES = (".obj", ".stl", ".ply")
# Bumped whenever the same options start to give other files (e.g. 2: ground-truth surface
# samples drawn through trimesh), so the capture cache makes a new set instead of reusing one
GENERATOR_VERSION = 2
# PyBullet reads these mesh formats itself; others are converted to .obj for it first
_PYBULLET_MESH_SUFFIXES = (".obj", ".stl")
# render clip planes in metres: wide enough for the ground behind the object (widened further
# when the cameras are far away, so the object itself is never clipped)
RENDER_NEAR = 0.05
RENDER_FAR = 50.0
# fixed world-frame light, so every view sees the same shading (a map must be view-consistent)
LIGHT_DIRECTION = (0.4, -0.5, 1.0)
LIGHT_AMBIENT, LIGHT_DIFFUSE, LIGHT_SPECULAR = 0.6, 0.45, 0.0
MESH_RGBA = (0.85, 0.55, 0.3, 1.0)  # colour of mesh-file objects, so they stand out on white
MAX_GT_GRID = formats_MAX_GT_GRID  # 512^3 bool is 128 MB; the readers refuse more
MAX_GT_SAMPLES = 10_000_000
FRAME_MARGIN = 1.15  # default radius: the bounding sphere fills 1/1.15 of the half height
# near plane of cameras inside the scene's bounding sphere (a room seen from within), as a
# share of that sphere's radius: 5 mm in a 5 m room, scale-free
INSIDE_NEAR_FRACTION = 1e-3


@dataclass(frozen=True)
class CaptureOptions:
    """What to render.

    Attributes:
        object: a pybullet_data URDF name ("r2d2.urdf"), a path to a .urdf, or a mesh file
            (.obj, .stl, .ply; metres, z up) placed as a static visual body.
        views: number of camera poses on the upper hemisphere.
        width: image width in pixels (the CLI's `--size` sets width and height).
        height: image height in pixels.
        fov_deg: vertical field of view in degrees (the paper's 17.70).
        radius: camera distance from the object's AABB centre in metres. None picks the
            distance at which the object's bounding sphere (about that centre) fills
            1 / 1.15 of the vertical half field of view, r_bs / sin(fov / 2) * 1.15: about
            4.61 m for R2D2 (1.02 m tall, covering ~60% of the image height and ~19% of the
            pixels at the defaults), close to the paper's 4, so R2D2 fills the frame
            like the paper's views and any other object does too.
        ground: render a ground plane (plane.urdf, z = 0) under the object or scene; never part
            of the mask or the ground truth (a scene file can turn it off: `ground = false`).
        test_fraction: share of views held out for testing.
        seed: seeds the poses' rotation about the up axis, the split and the ground truth.
        min_elevation_deg: lowest camera elevation above the horizon, degrees.
        max_elevation_deg: highest camera elevation, degrees (90 allows a camera at the pole).
        gt_grid: voxels along the longest side of the ground-truth occupancy grid.
        gt_samples: ground-truth surface samples.
        scene: a scene preset name or a scene file (`repbench.datasets.scenes`) to render
            instead of `object` (which must then stay at its default); None: the one object.
            The preset "r2d2" is the default object capture itself (the same files).
        path: the camera path (None: the scene's `default_path`, else "hemisphere"), one of
            `repbench.datasets.paths.PATHS`: "hemisphere" (the
            paper's, `views` poses on the cap), "orbit" (a ring at `orbit_elevation_deg`),
            "mobile" (a camera at `camera_height` on a base driving a loop around the object,
            or inside a room) or "wrist" (a wrist camera's lawnmower over the table top,
            looking `wrist_tilt_deg` down). `views` is the frame count; frames are in path
            order with timestamps at `frame_rate_hz`, and the test views are every k-th frame.
        orbit_elevation_deg: the orbit's elevation, degrees above the centre's horizontal.
        camera_height: the mobile camera's height above the ground in metres (None: the top
            of the object, or 0.45 of a room's height).
        wrist_tilt_deg: how far below the horizontal the wrist camera looks, degrees.
        frame_rate_hz: frames per second along a path (timestamps; not for the hemisphere).
        extrapolation_views: held-out views off the path, rendered after the path frames
            (None: none on the hemisphere, as many as the test views on the other paths).
        extrapolation_turn_deg: their turn about the vertical, alternately left and right
            (None: a quarter of the horizontal field of view).
        noise: the sensor model applied to the train views (`repbench.datasets.sensor_noise`);
            None: exact images, depth and poses, as before the model existed.

    Fields after `gt_samples` are left out of the stored options at their defaults
    (`stored_options`), so a default capture's files stay the same bytes.
    """

    object: str = "r2d2.urdf"
    views: int = 106
    width: int = 100
    height: int = 100
    fov_deg: float = 17.70
    radius: float | None = None
    ground: bool = True
    test_fraction: float = 0.1
    seed: int = 0
    min_elevation_deg: float = 10.0
    max_elevation_deg: float = 90.0
    gt_grid: int = 64
    gt_samples: int = 200_000
    scene: str | None = None
    path: str | None = None
    orbit_elevation_deg: float = 30.0
    camera_height: float | None = None
    wrist_tilt_deg: float = 60.0
    frame_rate_hz: float = 10.0
    extrapolation_views: int | None = None
    extrapolation_turn_deg: float | None = None
    noise: SensorNoise | None = None


# the options every capture has stored since format 2; later fields are stored only when set,
# so a capture made without the new options keeps its bytes
_STORED_ALWAYS = (
    "object",
    "views",
    "width",
    "height",
    "fov_deg",
    "radius",
    "ground",
    "test_fraction",
    "seed",
    "min_elevation_deg",
    "max_elevation_deg",
    "gt_grid",
    "gt_samples",
)


def stored_options(opts: CaptureOptions) -> dict[str, Any]:
    """The options as a capture's metadata (and the capture cache's key) records them: every
    field up to `gt_samples`, and a later field only when it differs from its default, so
    options that leave the new fields alone give the same metadata bytes as before them."""
    defaults = CaptureOptions()
    return {k: v for k, v in asdict(opts).items() if k in _STORED_ALWAYS or v != getattr(defaults, k)}


def resolve_object_preset(opts: CaptureOptions) -> CaptureOptions:
    """`scene="r2d2"` (a one-object preset, `OBJECT_PRESETS`) as the object capture it is.

    Raises:
        InputError: a scene together with a non-default `object`.
    """
    if opts.scene is None:
        return opts
    if opts.object != CaptureOptions.object:
        raise InputError(
            f"capture options scene={opts.scene!r} and object={opts.object!r}: give a scene or an "
            "object, not both (--scene, --object)"
        )
    if opts.scene in OBJECT_PRESETS:
        return replace(opts, scene=None, object=OBJECT_PRESETS[opts.scene])
    return opts


def check_capture_options(opts: CaptureOptions) -> CaptureOptions:
    """Check `opts` as `generate_captures` would before rendering, without rendering: the
    options' ranges, the object file (on disk or in pybullet_data) or the scene (preset or
    file). Returns the options with an object preset resolved (`resolve_object_preset`).

    Raises:
        InputError: the first problem, naming the option and its value.
    """
    opts = resolve_object_preset(opts)
    _check_options(opts)
    if opts.scene is not None:
        load_scene(opts.scene)
    else:
        _resolve_object(opts.object)
    return opts


def _check_options(opts: CaptureOptions) -> None:
    """Refuse options that are invalid or that would allocate more than the stated caps.

    Caps (shared with the readers, `repbench.datasets.formats`): `MAX_VIEWS` views,
    `MAX_IMAGE_SIDE` pixels a side, `MAX_TOTAL_PIXELS` pixels over all views (about 1.1 GB of
    rgb, depth and masks), `MAX_GT_GRID` voxels a side, `MAX_GT_SAMPLES` surface samples.
    """

    def bad(name: str, value: Any, why: str) -> InputError:
        return InputError(f"capture option {name}={value!r}: {why}")

    if not isinstance(opts.views, int) or not 1 <= opts.views <= MAX_VIEWS:
        raise bad("views", opts.views, f"must be an integer in 1..{MAX_VIEWS} (--views)")
    for name in ("width", "height"):
        v = getattr(opts, name)
        if not isinstance(v, int) or not 8 <= v <= MAX_IMAGE_SIDE:
            raise bad(name, v, f"image size must be an integer in 8..{MAX_IMAGE_SIDE} pixels (--size)")
    _check_path_options(opts, bad)
    total = (opts.views + _num_extrapolation(opts)) * opts.width * opts.height
    if total > MAX_TOTAL_PIXELS:
        raise bad(
            "views x width x height",
            (opts.views + _num_extrapolation(opts), opts.width, opts.height),
            f"{total} pixels in all is over the {MAX_TOTAL_PIXELS} limit; use fewer --views or a smaller --size",
        )
    if isinstance(opts.seed, bool) or not isinstance(opts.seed, int) or not 0 <= opts.seed < 2**32:
        raise bad("seed", opts.seed, "must be an integer in 0..2^32-1 (--seed)")
    if not 0 < opts.fov_deg < 180:
        raise bad("fov_deg", opts.fov_deg, "vertical field of view must be in (0, 180) degrees")
    if opts.radius is not None and not (math.isfinite(opts.radius) and opts.radius > 0):
        raise bad("radius", opts.radius, "camera distance must be > 0 metres")
    if not 0 <= opts.test_fraction < 1:
        raise bad("test_fraction", opts.test_fraction, "must be in [0, 1)")
    if not -90 <= opts.min_elevation_deg <= opts.max_elevation_deg <= 90:
        raise bad(
            "min_elevation_deg/max_elevation_deg",
            (opts.min_elevation_deg, opts.max_elevation_deg),
            "need -90 <= min <= max <= 90 degrees",
        )
    if not 2 <= opts.gt_grid <= MAX_GT_GRID:
        raise bad("gt_grid", opts.gt_grid, f"must be in 2..{MAX_GT_GRID}")
    if not 1 <= opts.gt_samples <= MAX_GT_SAMPLES:
        raise bad("gt_samples", opts.gt_samples, f"must be in 1..{MAX_GT_SAMPLES}")
    if opts.scene is not None and (not isinstance(opts.scene, str) or not opts.scene.strip()):
        raise bad("scene", opts.scene, "must be a preset name or a scene file (--scene)")
    if opts.noise is not None and not isinstance(opts.noise, SensorNoise):
        raise bad("noise", opts.noise, "must be a SensorNoise (repbench.datasets.sensor_noise.parse_noise)")


def _num_extrapolation(opts: CaptureOptions) -> int:
    n = _path_options(opts).num_extrapolation()
    return n if isinstance(n, int) else 0


def _path_options(opts: CaptureOptions) -> PathOptions:
    return PathOptions(
        kind=opts.path or "hemisphere",
        views=opts.views,
        seed=opts.seed,
        min_elevation_deg=opts.min_elevation_deg,
        max_elevation_deg=opts.max_elevation_deg,
        orbit_elevation_deg=opts.orbit_elevation_deg,
        camera_height=opts.camera_height,
        wrist_tilt_deg=opts.wrist_tilt_deg,
        frame_rate_hz=opts.frame_rate_hz,
        extrapolation_views=opts.extrapolation_views,
        extrapolation_turn_deg=opts.extrapolation_turn_deg,
        test_fraction=opts.test_fraction,
    )


def _check_path_options(opts: CaptureOptions, bad: Callable[[str, Any, str], InputError]) -> None:
    """The camera path's options (`--path` and its parameters)."""

    def finite(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    if opts.path is not None and opts.path not in PATHS:
        raise bad("path", opts.path, f"unknown camera path; one of {', '.join(PATHS)} (--path)")
    if not (finite(opts.orbit_elevation_deg) and -90 < opts.orbit_elevation_deg < 90):
        raise bad("orbit_elevation_deg", opts.orbit_elevation_deg, "must be in (-90, 90) degrees")
    if opts.camera_height is not None and not (
        finite(opts.camera_height) and abs(opts.camera_height) <= MAX_COORD_M
    ):
        raise bad("camera_height", opts.camera_height, f"must be a finite height within {MAX_COORD_M:g} m")
    if not (finite(opts.wrist_tilt_deg) and 0 < opts.wrist_tilt_deg < 90):
        raise bad("wrist_tilt_deg", opts.wrist_tilt_deg, "must be in (0, 90) degrees below the horizontal")
    if not (finite(opts.frame_rate_hz) and opts.frame_rate_hz > 0):
        raise bad("frame_rate_hz", opts.frame_rate_hz, "must be a frame rate > 0 per second")
    m = opts.extrapolation_views
    if m is not None and (not isinstance(m, int) or isinstance(m, bool) or not 0 <= m <= MAX_VIEWS):
        raise bad("extrapolation_views", m, f"must be an integer in 0..{MAX_VIEWS} (--extrapolation-views)")
    turn = opts.extrapolation_turn_deg
    if turn is not None and not (finite(turn) and 0 < turn <= 180):
        raise bad("extrapolation_turn_deg", turn, "must be in (0, 180] degrees (--extrapolation-turn)")


def _resolve_object(name: str) -> tuple[str, Path]:
    """("urdf" | "mesh", absolute path) of the `object` option.

    Raises:
        InputError: no such file, neither on disk nor in pybullet_data; unknown suffix.
    """
    import pybullet_data

    suffix = Path(name).suffix.lower()
    if suffix not in (".urdf", *MESH_SUFFIXES):
        raise InputError(
            f"capture option object={name!r}: expected a .urdf (a path or a pybullet_data name) "
            f"or a mesh file ({', '.join(MESH_SUFFIXES)})"
        )
    path = Path(name).expanduser()
    if not path.is_file():
        data = Path(pybullet_data.getDataPath()) / name
        if suffix == ".urdf" and not path.is_absolute() and data.is_file():
            path = data
        else:
            where = "no such file, and no such name in pybullet_data" if suffix == ".urdf" else "no such file"
            raise InputError(f"capture option object={name!r}: {where}")
    return ("urdf" if suffix == ".urdf" else "mesh"), path.resolve()


def _load_object(client: int, kind: str, path: Path, tmp: Path) -> int:
    import pybullet as p

    if kind == "urdf":
        try:
            return int(p.loadURDF(str(path), useFixedBase=True, physicsClientId=client))
        except p.error as exc:
            raise InputError(
                f"capture option object={str(path)!r}: PyBullet cannot load it ({exc})"
            ) from None
    mesh_file = path
    if path.suffix.lower() not in _PYBULLET_MESH_SUFFIXES:
        import trimesh

        try:
            mesh = trimesh.load(str(path), force="mesh")
        except Exception as exc:
            raise InputError(f"capture option object={str(path)!r}: cannot read mesh ({exc})") from None
        mesh_file = tmp / "object.obj"
        mesh_file.write_text(trimesh.exchange.obj.export_obj(mesh, include_normals=True))
    try:
        vis = p.createVisualShape(
            p.GEOM_MESH,
            fileName=str(mesh_file),
            meshScale=[1, 1, 1],
            rgbaColor=list(MESH_RGBA),
            physicsClientId=client,
        )
        if vis < 0:
            raise p.error("createVisualShape failed")
        return int(p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=client))
    except p.error as exc:
        raise InputError(
            f"capture option object={str(path)!r}: PyBullet cannot load the mesh ({exc})"
        ) from None


def view_matrix(c2w: NDArray[np.float64]) -> list[float]:
    """PyBullet's 16-float view matrix of an OpenGL camera-to-world pose.

    The view matrix is the world-to-camera transform, inv(c2w), flattened column-major as
    OpenGL (and `p.computeViewMatrix`) stores it.
    """
    return [float(x) for x in np.linalg.inv(c2w).flatten(order="F")]


def projection_matrix(fov_deg: float, width: int, height: int, near: float, far: float) -> list[float]:
    """PyBullet's 16-float OpenGL projection matrix, vertical fov in degrees, column-major.

    TinyRenderer samples each pixel at its corner, not its centre: with the plain
    `computeProjectionMatrixFOV` matrix, pixel (i, j) shows what a centred pinhole camera
    sees at (u, v) = (j + 1, i) instead of (j + 0.5, i + 0.5). Shifting the frustum by half
    a pixel in x and y (entries [0, 2] and [1, 2], column-major indices 8 and 9) makes the
    image exactly that of `Camera.from_fov` (centred principal point), which the tests check
    by casting the stored cameras' rays into the ground-truth mesh.
    """
    import pybullet as p

    m = [float(x) for x in p.computeProjectionMatrixFOV(fov_deg, width / height, near, far)]
    m[8] += 1.0 / width
    m[9] += 1.0 / height
    return m


def linearise_depth(buffer: NDArray[np.floating], near: float, far: float) -> NDArray[np.float64]:
    """OpenGL depth-buffer values in [0, 1] to metres along the optical axis."""
    d = np.asarray(buffer, np.float64)
    return far * near / (far - (far - near) * d)


def render_view(
    client: int, cam: Camera, fov_deg: float, clip: tuple[float, float] = (RENDER_NEAR, RENDER_FAR)
) -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.int32]]:
    """One TinyRenderer image.

    Args:
        client: PyBullet client. cam: a centred camera (`Camera.from_fov`). fov_deg: its
            vertical field of view. clip: render near and far planes in metres.

    Returns:
        rgb: (H, W, 3) uint8. depth: (H, W) float64 metres along the optical axis (every
        pixel, far plane where nothing is hit). seg: (H, W) int32 body id, -1 for nothing.
    """
    import pybullet as p

    w, h = cam.width, cam.height
    near, far = clip
    _, _, rgba, dbuf, seg = p.getCameraImage(
        w,
        h,
        viewMatrix=view_matrix(cam.c2w),
        projectionMatrix=projection_matrix(fov_deg, w, h, near, far),
        lightDirection=list(LIGHT_DIRECTION),
        lightColor=[1.0, 1.0, 1.0],
        lightAmbientCoeff=LIGHT_AMBIENT,
        lightDiffuseCoeff=LIGHT_DIFFUSE,
        lightSpecularCoeff=LIGHT_SPECULAR,
        shadow=0,  # off: TinyRenderer's shadow map adds aliasing that no representation can fit
        renderer=p.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    rgb = np.asarray(rgba, np.uint8).reshape(h, w, 4)[..., :3].copy()
    depth = linearise_depth(np.asarray(dbuf, np.float64).reshape(h, w), near, far)
    return rgb, depth, np.asarray(seg, np.int64).reshape(h, w).astype(np.int32)


def generate_captures(
    opts: CaptureOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    workers: int | None = None,
) -> CaptureSet:
    """Render the capture set that `opts` describes, with ground truth.

    One object is placed with its lowest point on z = 0 and its AABB centred on x = y = 0; a
    scene's bodies stand where its file puts them. The cameras look at the AABB centre of
    the object or of all the scene's bodies. Equal options give byte-identical files through
    `repbench.datasets.formats.save_captures`.

    Returns:
        CaptureSet with rgb (N, H, W, 3) uint8 (white sky, ground visible), depth (N, H, W)
        float32 metres (NaN off the object or scene bodies), mask (N, H, W) bool, near/far
        tight around the bounding sphere (`_frame`), bounds = the union AABB padded by 5%
        (or a scene file's own `bounds`).

    Args:
        opts: what to render (the paper's defaults if None). With `opts.noise`, the train
            views' rgb, depth and cameras are what that sensor would record; the held-out
            views, masks and ground truth stay exact.
        progress: called as `progress(done, total)` after each rendered view (in view
            order; with workers, a chunk's views at once when the chunk arrives).
        workers: render processes (`parallel_render`); None: the CPUs this process may use
            (one below `PARALLEL_MIN_PIXELS` in all views), 1: all in this process. The
            files are the same bytes whatever the number.

    Raises:
        InputError: a bad option or scene file (the message names it), or no view sees the
            object.
    """
    opts = resolve_object_preset(opts or CaptureOptions())
    _check_options(opts)
    scene = load_scene(opts.scene) if opts.scene is not None else None
    if workers is None:
        workers = default_workers((opts.views + _num_extrapolation(opts)) * opts.width * opts.height)
    sim = _simulate(opts, scene, progress, workers)
    train, test = _split(opts, sim.cpath)
    metadata = _metadata(opts, sim.object_path, sim.frame.radius, sim.api, sim.ground, sim.cpath)
    if scene is not None:
        metadata = _scene_metadata(metadata, scene, sim.positions)
    rgb, depth, cams = _sensor(opts, sim, train, metadata)
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=sim.mask,
        cameras=cams,
        near=float(sim.frame.near),
        far=float(sim.frame.far),
        bounds=sim.bounds,
        background=np.ones(3, np.float32),
        train=train,
        test=test,
        ground_truth=sim.gt,
        metadata=metadata,
        timestamps=_timestamps(sim.cpath),
        extrapolation=np.arange(len(sim.cpath.extrapolation), dtype=np.int64) + len(sim.cpath.poses),
    )


def _sensor(
    opts: CaptureOptions, sim: _Simulated, train: NDArray[np.int64], metadata: dict[str, Any]
) -> tuple[NDArray[np.uint8], NDArray[np.float32], list[Camera]]:
    """rgb, depth and cameras as `opts.noise`'s sensor records the train views (how, in
    `metadata["noise"]`); the exact ones without a sensor model."""
    if opts.noise is None:
        return sim.rgb, sim.depth, sim.cams
    # the sensor, after everything exact is made: only the train views' records change
    rgb, depth, cams, metadata["noise"] = apply_sensor_noise(
        opts.noise, sim.rgb, sim.depth, sim.cams, train, sim.frame.radius, opts.seed
    )
    return rgb, depth, cams


@dataclass
class _Simulated:
    """What one PyBullet session gives: the exact views (rgb (N, H, W, 3) uint8, depth
    (N, H, W) float32 metres, mask (N, H, W) bool, the cameras: path frames then extrapolation
    views), the frame and path they were planned in, the bounds (2, 3) metres, the ground
    truth, the PyBullet API version, and the scene bodies' positions (none for an object)."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    mask: NDArray[np.bool_]
    cams: list[Camera]
    frame: _Frame
    cpath: CameraPath
    bounds: NDArray[np.float64]
    gt: GroundTruth
    api: int
    positions: list[tuple[float, float, float]]
    object_path: Path
    ground: bool


def _simulate(
    opts: CaptureOptions, scene: Scene | None, progress: Callable[[int, int], None] | None, workers: int
) -> _Simulated:
    """Load the subject into a PyBullet DIRECT client, plan the path, render every view (with
    `workers` processes when more than one) and make the ground truth (with the surface the
    path's cameras see); the client is closed however this ends."""
    import pybullet as p
    import pybullet_data

    kind, path = _resolve_object(opts.object) if scene is None else ("", Path())
    ground = opts.ground and (scene is None or scene.ground)
    workers = min(workers, opts.views + _num_extrapolation(opts)) if can_start_workers() else 1
    # started before the subject is loaded, so that the workers' start overlaps it
    pool = RenderPool(workers, reload_subject, view_arrays) if workers > 1 else None
    client = p.connect(p.DIRECT)
    try:
        if client < 0:
            raise RuntimeError("cannot start a PyBullet DIRECT client")
        with tempfile.TemporaryDirectory(prefix="repbench-capture-") as tmp:
            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
            bodies, positions, parts = _load_subject(client, (kind, path), scene, ground, Path(tmp))
            verts = np.asarray(parts_mesh(parts).vertices, np.float64)
            described = scene.describe(positions) if scene is not None else None
            frame, cpath = _plan(verts, opts, described)
            cams = [
                Camera.from_fov(opts.fov_deg, opts.width, opts.height, c2w)
                for c2w in np.concatenate([cpath.poses, cpath.extrapolation])
            ]
            bounds = _bounds(verts, scene)
            # what the robot saw; the extrapolation views are held out
            truth = _Truth(parts, bounds, opts, cams[: len(cpath.poses)], ground)
            if pool is None:
                rgb, depth, mask = _render_views(client, bodies, cams, opts, frame, progress)
                gt = truth()
            else:
                subject = Subject((kind, path), scene, ground, body_poses(client))
                render = partial(_render_views, client, bodies, cams, opts, frame, progress, (pool, subject))
                (rgb, depth, mask), gt = _beside(render, truth)
            api = int(p.getAPIVersion(physicsClientId=client))
    finally:
        if client >= 0:
            p.disconnect(physicsClientId=client)
        if pool is not None:
            pool.close()
    return _Simulated(rgb, depth, mask, cams, frame, cpath, bounds, gt, api, positions, path, ground)


@dataclass(frozen=True)
class _Truth:
    """The ground truth of the placed `parts` over `bounds` (2, 3) m with the options' grid,
    samples and seed, its visible points seen from `cams` (the path's frames)."""

    parts: list[Part]
    bounds: NDArray[np.float64]
    opts: CaptureOptions
    cams: list[Camera]
    ground: bool

    def __call__(self) -> GroundTruth:
        o = self.opts
        gt = parts_ground_truth(self.parts, self.bounds, grid=o.gt_grid, samples=o.gt_samples, seed=o.seed)
        # plane.urdf lies at z = 0, under the object's lowest point: it hides what is beneath
        ground_z = 0.0 if self.ground else None
        gt.visible_points = visible_points(
            gt.surface_points, gt.vertices, gt.faces, self.cams, ground_z=ground_z
        )
        return gt


def _beside(render: Callable[[], _T], truth: Callable[[], GroundTruth]) -> tuple[_T, GroundTruth]:
    """`render()` here and `truth()` in a thread at the same time (the render waits on its
    worker processes, so this process's core is free for the ground truth)."""
    import threading

    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["gt"] = truth()
        except BaseException as exc:  # re-raised below, in the caller's thread
            box["error"] = exc

    # a daemon: a render that fails or is interrupted does not wait for the ground truth
    thread = threading.Thread(target=run, name="repbench-truth", daemon=True)
    thread.start()
    out = render()
    thread.join()
    if "error" in box:
        raise box["error"]
    return out, box["gt"]


def _plan(
    verts: NDArray[np.float64], opts: CaptureOptions, scene: dict[str, Any] | None
) -> tuple[_Frame, CameraPath]:
    """The frame and camera path of `opts.path` around the object's vertices (N, 3) metres.

    `scene` is the capture's `metadata["scene"]` where it has one: a room (`is_room`) keeps a
    mobile base inside it, and its `default_path` is the path when `opts.path` is None. The
    hemisphere keeps the paper's near/far (about the orbit radius); any other path's near and
    far bound the bounding sphere from every camera it has, extrapolation views included.
    """
    frame = _frame(verts, opts, inside_ok=is_room(scene))
    lo, hi = verts.min(0), verts.max(0)
    r_bs = float(np.linalg.norm(verts - frame.centre, axis=1).max())
    kind = path_kind(opts.path, scene)
    pscene = PathScene(
        frame.centre, r_bs, frame.radius, lo, hi, opts.fov_deg, opts.width / opts.height, room=is_room(scene)
    )
    cpath = camera_path(pscene, replace(_path_options(opts), kind=kind))
    if kind == "hemisphere":
        return frame, cpath
    eyes = np.concatenate([cpath.poses, cpath.extrapolation])[:, :3, 3]
    dist = np.linalg.norm(eyes - frame.centre, axis=1)
    # a camera inside the bounding sphere (a wrist close up, a base in a room) may see a
    # surface right in front of it: near is then a small share of the sphere, not <= 0
    planes = sphere_near_far(r_bs, float(dist.min()), float(dist.max()), inside_ok=True)
    assert planes is not None  # inside_ok always gives planes
    return _Frame(frame.centre, frame.radius, planes[0], planes[1]), cpath


def _split(opts: CaptureOptions, cpath: CameraPath) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The paper's seeded split on the hemisphere; every k-th frame along any other path."""
    if cpath.timestamps is None:
        return split_views(opts.views, opts.test_fraction, opts.seed)
    return interval_split(opts.views, opts.test_fraction)


def _timestamps(cpath: CameraPath) -> NDArray[np.float64] | None:
    """(N + M,) seconds of every view: the path frames' times, then for each extrapolation view
    the time of the frame it turns from; None for the hemisphere."""
    if cpath.timestamps is None:
        return None
    return np.concatenate([cpath.timestamps, cpath.timestamps[cpath.extrapolation_source]])


def _load_subject(
    client: int, obj: tuple[str, Path], scene: Scene | None, ground: bool, tmp: Path
) -> tuple[list[int], list[tuple[float, float, float]], list[Part]]:
    """Load the object (`obj`: `_resolve_object`'s kind and path) on the ground, or `scene`,
    then the ground plane if `ground` (after them, so it never takes a body's id).

    Returns:
        as `place_scene` (one body, and no positions, for the object).
    """
    import pybullet as p

    if scene is None:
        body = _load_object(client, obj[0], obj[1], tmp)
        _place_on_ground(client, body)
        out: tuple[list[int], list[tuple[float, float, float]], list[Part]] = (
            [body],
            [],
            body_parts(client, body),
        )
    else:
        out = place_scene(client, scene, tmp)
    if ground:
        p.loadURDF("plane.urdf", useFixedBase=True, physicsClientId=client)
    return out


def _bounds(verts: NDArray[np.float64], scene: Scene | None) -> NDArray[np.float64]:
    """(2, 3) capture bounds: a scene file's `bounds`, else the AABB of `verts` padded by 5% of
    its largest extent on every side."""
    if scene is not None and scene.bounds is not None:
        return np.asarray(scene.bounds, np.float64)
    lo, hi = verts.min(0), verts.max(0)
    pad = 0.05 * float((hi - lo).max())
    return np.stack([lo - pad, hi + pad])


def place_scene(
    client: int, scene: Scene, tmp: Path
) -> tuple[list[int], list[tuple[float, float, float]], list[Part]]:
    """Load and place every body of `scene`, in order.

    Returns:
        body ids; each body's final base position (3,) metres (after `rest_on`); the visual
        parts of all bodies (`scene_parts`), world frame.

    Raises:
        InputError: PyBullet cannot load a body, or a placed body leaves the scene's `bounds`
            or the sanity box of `MAX_COORD_M` (the message names the body's index).
    """
    ids: list[int] = []
    positions: list[tuple[float, float, float]] = []
    tops: dict[str, float] = {GROUND: 0.0}  # each placed body's highest visual point, by name
    for i, body in enumerate(scene.bodies):
        where = f"{_scene_where(scene)}: body {i} ({body.name!r})"
        uid = _load_body(client, body, tmp / f"body_{i}.obj", where)
        try:
            lo, hi = _visual_bounds(client, uid)
        except InputError as exc:  # no visual shapes, an unreadable mesh: say which body
            raise InputError(f"{where}: field 'source' = {body.source!r}: {exc}") from None
        lift = 0.0
        if body.rest_on is not None:
            lift = tops[body.rest_on] + body.position[2] - float(lo[2])  # position z: the gap above it
            up = np.array([0.0, 0.0, lift])
            _shift_base(client, uid, up)
            lo, hi = lo + up, hi + up
        _check_placed(scene, where, lo, hi)
        tops[body.name] = float(hi[2])
        ids.append(uid)
        x, y, z = body.position
        positions.append((x, y, z + lift))
    return ids, positions, scene_parts(client, ids)


def _scene_where(scene: Scene) -> str:
    return f"scene file {scene.file!r}" if scene.file is not None else f"scene preset {scene.name!r}"


def _check_placed(scene: Scene, where: str, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> None:
    """Refuse a placed body (visual AABB `lo`, `hi`) outside the scene's bounds or the sanity box."""
    if scene.bounds is not None:
        blo, bhi = (np.asarray(b, np.float64) for b in scene.bounds)
        if (lo < blo).any() or (hi > bhi).any():
            raise InputError(
                f"{where}: field 'position': the body spans {np.round(lo, 4).tolist()} .. "
                f"{np.round(hi, 4).tolist()} m, outside the scene's bounds {[list(b) for b in scene.bounds]}"
            )
    if max(np.abs(lo).max(), np.abs(hi).max()) > MAX_COORD_M:
        raise InputError(
            f"{where}: field 'position': the body reaches beyond {MAX_COORD_M:g} m of the origin "
            f"({np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} m)"
        )


def _load_body(client: int, body: Body, mesh_tmp: Path, where: str) -> int:
    """PyBullet id of `body`, loaded at its position, orientation and scale.

    Raises:
        InputError: PyBullet cannot load it (naming `where` and the field 'source').
    """
    import pybullet as p

    pose = {"basePosition": list(body.position), "baseOrientation": list(body.orientation)}
    try:
        if body.kind == "urdf":
            assert body.path is not None
            flags = {"useFixedBase": body.fixed, "globalScaling": body.scale}
            return int(p.loadURDF(str(body.path), **pose, **flags, physicsClientId=client))
        vis = _visual_shape(client, body, mesh_tmp, where)
        if vis < 0:
            raise p.error("createVisualShape failed")
        return int(p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, **pose, physicsClientId=client))
    except p.error as exc:
        raise InputError(
            f"{where}: field 'source' = {body.source!r}: PyBullet cannot load it ({exc})"
        ) from None


def _visual_shape(client: int, body: Body, mesh_tmp: Path, where: str) -> int:
    """A visual shape of a mesh or primitive body (scaled, coloured; MESH_RGBA by default)."""
    import pybullet as p

    rgba = list(body.color or MESH_RGBA)
    s = body.scale
    if body.kind == "mesh":
        assert body.path is not None
        mesh_file = _pybullet_mesh(body.path, mesh_tmp, f"{where}: field 'source'")
        return int(
            p.createVisualShape(
                p.GEOM_MESH,
                fileName=str(mesh_file),
                meshScale=[s, s, s],
                rgbaColor=rgba,
                physicsClientId=client,
            )
        )
    if body.kind == "box":
        dims = {"halfExtents": [d * s / 2 for d in body.size]}
        return int(p.createVisualShape(p.GEOM_BOX, **dims, rgbaColor=rgba, physicsClientId=client))
    if body.kind == "sphere":
        return int(
            p.createVisualShape(
                p.GEOM_SPHERE, radius=body.size[0] * s, rgbaColor=rgba, physicsClientId=client
            )
        )
    radius, length = body.size[0] * s, body.size[1] * s
    return int(
        p.createVisualShape(
            p.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=rgba, physicsClientId=client
        )
    )


def _pybullet_mesh(path: Path, tmp_obj: Path, where: str) -> Path:
    """`path` itself if PyBullet reads its format, else a converted .obj at `tmp_obj`."""
    if path.suffix.lower() in _PYBULLET_MESH_SUFFIXES:
        return path
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:
        raise InputError(f"{where} = {str(path)!r}: cannot read mesh ({exc})") from None
    tmp_obj.write_text(trimesh.exchange.obj.export_obj(mesh, include_normals=True))
    return tmp_obj


def _shift_base(client: int, body: int, shift: NDArray[np.float64]) -> None:
    """Translate `body` by `shift` (3,) metres, its orientation kept."""
    import pybullet as p

    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
    p.resetBasePositionAndOrientation(body, (np.asarray(pos) + shift).tolist(), quat, physicsClientId=client)


def _place_on_ground(client: int, body: int) -> None:
    """Move `body` so its lowest visual point is on z = 0 and its AABB centred on x = y = 0."""
    lo, hi = _visual_bounds(client, body)
    _shift_base(client, body, np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]))


@dataclass(frozen=True)
class _Frame:
    """Where the cameras stand: look-at centre (3,), orbit radius and near/far in metres."""

    centre: NDArray[np.float64]
    radius: float
    near: float
    far: float


def sphere_near_far(
    r_bs: float, d_min: float, d_max: float, *, inside_ok: bool
) -> tuple[float, float] | None:
    """near/far planes, metres, of a bounding sphere of radius `r_bs` seen from cameras
    `d_min` to `d_max` metres from its centre.

    From outside: near = d_min - r_bs, far = d_max + r_bs, so every point of the sphere lies
    between them from every camera. A camera inside the sphere, or within 1% of its radius of
    the surface (a room: the cameras stand among its walls), may face a surface at any
    distance: with `inside_ok` near is then INSIDE_NEAR_FRACTION * r_bs (5 mm in a 5 m room)
    and far stays d_max + r_bs, which spans the whole sphere from any camera in it; without,
    None (the caller refuses such cameras).
    """
    near, far = d_min - r_bs, d_max + r_bs
    if near > 0.01 * r_bs:
        return near, far
    return (INSIDE_NEAR_FRACTION * r_bs, far) if inside_ok else None


def _frame(verts: NDArray[np.float64], opts: CaptureOptions, *, inside_ok: bool = False) -> _Frame:
    """The camera orbit that frames the bounding sphere (about the AABB centre) of `verts`,
    with near/far from `sphere_near_far` (cameras inside it allowed when `inside_ok`).

    Raises:
        InputError: the given radius puts the cameras inside the bounding sphere and not
            `inside_ok`.
    """
    lo, hi = verts.min(0), verts.max(0)
    centre = (lo + hi) / 2
    r_bs = float(np.linalg.norm(verts - centre, axis=1).max())  # bounding sphere about centre
    half_fov = math.radians(opts.fov_deg) / 2
    radius = opts.radius if opts.radius is not None else r_bs / math.sin(half_fov) * FRAME_MARGIN
    planes = sphere_near_far(r_bs, radius, radius, inside_ok=inside_ok)
    if planes is None:
        raise InputError(
            f"capture option radius={radius!r}: the cameras would be inside the object's "
            f"bounding sphere (radius {r_bs:.3f} m); use radius > {r_bs * 1.01:.3f}"
        )
    return _Frame(centre, float(radius), float(planes[0]), float(planes[1]))


def _render_views(
    client: int,
    bodies: list[int],
    cams: list[Camera],
    opts: CaptureOptions,
    frame: _Frame,
    progress: Callable[[int, int], None] | None,
    parallel: tuple[RenderPool, Subject] | None = None,
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """rgb (N, H, W, 3) uint8 (white sky), depth (N, H, W) float32 (NaN off the bodies) and the
    mask (N, H, W) of every camera (`view_arrays`), rendered by `client` one view after the
    other, or with `parallel` = (a pool, the subject) by the pool's worker processes
    (`parallel_render`; the same bytes).

    Raises:
        InputError: no view sees the object.
    """
    n, h, w = len(cams), opts.height, opts.width
    out = (np.empty((n, h, w, 3), np.uint8), np.empty((n, h, w), np.float32), np.empty((n, h, w), bool))
    clip = (min(RENDER_NEAR, frame.near / 2), max(RENDER_FAR, 2 * frame.far))
    if parallel is not None:
        spec = ViewSpec(tuple(bodies), opts.fov_deg, clip)
        parallel[0].render(parallel[1], spec, cams, out, progress)
    else:
        for i, cam in enumerate(cams):
            out[0][i], out[1][i], out[2][i] = view_arrays(client, cam, bodies, opts.fov_deg, clip)
            if progress is not None:
                progress(i + 1, n)
    if not out[2].any():
        what = f"scene={opts.scene!r}" if opts.scene is not None else f"object={opts.object!r}"
        raise InputError(
            f"capture option {what}: no view sees the object "
            f"(radius={frame.radius:.3f} m, fov_deg={opts.fov_deg}); all masks are empty"
        )
    return out


def view_arrays(
    client: int, cam: Camera, bodies: Sequence[int], fov_deg: float, clip: tuple[float, float]
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """One view as a capture stores it: rgb (H, W, 3) uint8 with a white sky, depth (H, W)
    float32 metres (NaN off `bodies`) and the mask (H, W): the pixels whose segmentation id
    is one of `bodies` (the object or the scene's bodies; never the ground plane)."""
    img, z, seg = render_view(client, cam, fov_deg, clip)
    obj = np.isin(seg, bodies)
    img[seg < 0] = 255  # white background where nothing is hit
    return img, np.where(obj, z, np.nan).astype(np.float32), obj


def body_poses(client: int) -> tuple[tuple[int, tuple[float, ...], tuple[float, ...]], ...]:
    """Every body of `client` as (id, base position (3,) m, quaternion xyzw (4,)), by id."""
    import pybullet as p

    out = []
    for k in range(p.getNumBodies(physicsClientId=client)):
        uid = int(p.getBodyUniqueId(k, physicsClientId=client))
        pos, quat = p.getBasePositionAndOrientation(uid, physicsClientId=client)
        out.append((uid, tuple(pos), tuple(quat)))
    return tuple(sorted(out))


def reload_subject(client: int, subject: Subject, tmp: Path) -> None:
    """Load `subject`'s bodies into a fresh `client` in the order the capture loaded them
    (so their ids, the segmentation values, are the same) and put each at its recorded
    base pose: the simulator state the views are rendered from.

    Raises:
        RuntimeError: the bodies' ids differ from the recorded ones.
    """
    import pybullet as p
    import pybullet_data

    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    if subject.scene is None:
        _load_object(client, subject.obj[0], subject.obj[1], tmp)
    else:
        for i, body in enumerate(subject.scene.bodies):
            _load_body(client, body, tmp / f"body_{i}.obj", f"{_scene_where(subject.scene)}: body {i}")
    if subject.ground:
        p.loadURDF("plane.urdf", useFixedBase=True, physicsClientId=client)
    ids = [pose[0] for pose in body_poses(client)]
    if ids != [pose[0] for pose in subject.poses]:
        raise RuntimeError(f"render worker: body ids {ids}, expected {[q[0] for q in subject.poses]}")
    for uid, pos, quat in subject.poses:
        p.resetBasePositionAndOrientation(uid, pos, quat, physicsClientId=client)


def _metadata(
    opts: CaptureOptions, path: Path, radius: float, api: int, ground: bool, cpath: CameraPath
) -> dict[str, Any]:
    """What a capture records about how it was made (object, options, simulator, seed, path).

    `path` (the camera path's kind and values) is recorded for every path but the paper's
    hemisphere, whose captures stay as they were.
    """
    md: dict[str, Any] = {
        "object": opts.object,
        "object_path": _display_path(path),
        # the sensor model's parameters are metadata["noise"], not repeated here
        "options": {k: v for k, v in stored_options(opts).items() if k != "noise"},
        "radius": float(radius),
        "pybullet_api_version": api,
        "seed": opts.seed,
        "simulator": "pybullet/TinyRenderer",
        # how ground_truth.visible_points was made (repbench.core.visibility)
        "visibility": {"cameras": "all views", "ground_occludes": ground},
    }
    if cpath.info.get("kind") != "hemisphere" or len(cpath.extrapolation):
        md["path"] = cpath.info
    if len(cpath.extrapolation):
        md["visibility"]["cameras"] = "the path frames (not the extrapolation views)"
    return md


def _scene_metadata(
    metadata: dict[str, Any], scene: Scene, positions: list[tuple[float, float, float]]
) -> dict[str, Any]:
    """A scene capture's metadata: `object` is the scene's name (no object file), and
    `scene` is `Scene.describe` with each body's placed position."""
    out = {k: v for k, v in metadata.items() if k != "object_path"}
    out["object"] = f"scene:{scene.name}"
    out["scene"] = scene.describe(positions)
    return out


def _display_path(path: Path) -> str:
    """pybullet_data files by their name (machine-independent metadata), others as given."""
    import pybullet_data

    data = Path(pybullet_data.getDataPath()).resolve()
    return f"pybullet_data/{path.relative_to(data)}" if data in path.parents else os.fspath(path)


def _visual_bounds(client: int, body: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(min, max) corners of the body's visual geometry in world metres (not the collision AABB)."""
    verts = np.asarray(parts_mesh(body_parts(client, body)).vertices, np.float64)
    return verts.min(0), verts.max(0)
