"""The declared shape of a capture folder's JSON: nerfstudio's transforms.json with repbench's
own fields under `repbench`, and the Blender NeRF-synthetic `transforms_{split}.json`.

`formats.load_transforms` and `formats.load_blender` validate each document against these
models (`repbench.core.schema.validate`) before reading a single image, so a value of the wrong
type, a number outside its range or a path with a NUL byte is refused with the file, the JSON
path of the field and the value. What a schema cannot say (splits that overlap, a rotation that
is not orthonormal, an image of the wrong size, a path leaving the folder) the readers check
after it.

Units: pixels for intrinsics and image sizes, metres for poses, bounds, near and far, seconds
for timestamps. The bounds are what a real capture can hold, with a wide margin: a camera
within a kilometre of the origin, a focal length between a thousandth of a pixel and 10^8.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field

from repbench.core.schema import Document, RelPath, Text, count, finite

MAX_IMAGE_SIDE = 4096
MAX_VIEWS = 10_000
#: metres: no pose, bound, near or far of a capture lies farther from the origin
MAX_EXTENT_M = 1e6
#: seconds: timestamps are since the start of the capture, or Unix time (TUM-style)
MAX_TIME_S = 1e11

Pixels = Annotated[int, count(1, MAX_IMAGE_SIDE)]
Focal = Annotated[float, finite(ge=1e-3, le=1e8)]
Principal = Annotated[float, finite(ge=-1e6, le=1e6)]
Metres = Annotated[float, finite(ge=-MAX_EXTENT_M, le=MAX_EXTENT_M)]
Positive = Annotated[float, finite(gt=0.0, le=MAX_EXTENT_M)]
Unit = Annotated[float, finite(ge=0.0, le=1.0)]
ViewIndex = Annotated[int, count(0, MAX_VIEWS - 1)]
Row = Annotated[list[Metres], Field(min_length=4, max_length=4)]
#: a camera-to-world pose, 3x4 or 4x4 rows (orthonormality is checked by the reader)
Matrix = Annotated[list[Row], Field(min_length=3, max_length=4)]
Point = Annotated[list[Metres], Field(min_length=3, max_length=3)]
Names = Annotated[list[RelPath], Field(max_length=MAX_VIEWS)]
Indices = Annotated[list[ViewIndex], Field(max_length=MAX_VIEWS)]


class Intrinsics(Document):
    """Pinhole intrinsics, shared at the top level or per frame (nerfstudio allows both)."""

    fl_x: Focal | None = None
    fl_y: Focal | None = None
    cx: Principal | None = None
    cy: Principal | None = None
    w: Pixels | None = None
    h: Pixels | None = None


class FrameOwn(Document):
    """A frame's `repbench` fields: the object mask and the float32 depth in metres."""

    mask_path: RelPath | None = None
    depth_path: RelPath | None = None


class Frame(Intrinsics):
    """One view of transforms.json."""

    file_path: RelPath
    transform_matrix: Matrix
    depth_file_path: RelPath | None = None
    mask_path: RelPath | None = None
    repbench: FrameOwn = FrameOwn()


class GroundTruthFiles(Document):
    """`repbench.ground_truth`: the files of the simulator's exact shape, inside the folder."""

    mesh: RelPath
    surface_points: RelPath
    occupancy: RelPath
    visible_points: RelPath | None = None


class CaptureExtra(Document):
    """transforms.json's `repbench` object (everything nerfstudio does not define)."""

    train: Indices | None = None
    test: Indices | None = None
    extrapolation: Indices | None = None
    timestamps: (
        Annotated[list[Annotated[float, finite(ge=-MAX_TIME_S, le=MAX_TIME_S)]], Field(max_length=MAX_VIEWS)]
        | None
    ) = None
    near: Positive | None = None
    far: Positive | None = None
    bounds: Annotated[list[Point], Field(min_length=2, max_length=2)] | None = None
    background: Annotated[list[Unit], Field(min_length=3, max_length=3)] | None = None
    metadata: dict[Text, Any] = Field(default_factory=dict)
    ground_truth: GroundTruthFiles | None = None
    format_version: Annotated[int, count(1, 1000)] | None = None


class Transforms(Intrinsics):
    """nerfstudio's transforms.json as repbench writes and reads it."""

    frames: Annotated[list[Frame], Field(min_length=1, max_length=MAX_VIEWS)]
    train_filenames: Names | None = None
    val_filenames: Names | None = None
    test_filenames: Names | None = None
    extrapolation_filenames: Names | None = None
    repbench: CaptureExtra = CaptureExtra()


class BlenderFrame(Document):
    """One view of a Blender `transforms_{split}.json` (file_path without its extension)."""

    file_path: RelPath
    transform_matrix: Matrix


class Blender(Document):
    """A Blender NeRF-synthetic split file."""

    camera_angle_x: Annotated[float, finite(gt=1e-4, lt=3.14159)]
    frames: Annotated[list[BlenderFrame], Field(min_length=1, max_length=MAX_VIEWS)]
