"""The declared shape of a scene file (JSON or TOML; docs/scenes.md) and of a noise file.

`scenes.load_scene` validates the decoded document against `SceneDoc` before its own checks
(unknown keys, one of `source` or `shape`, names, `rest_on`, files), and
`sensor_noise.parse_noise` validates a JSON noise file against `NoiseDoc`, so a value of the
wrong type or out of its range is refused with the file, the field's path and the value, and no
number is ever too large to convert. Units: metres, degrees for `rpy_deg`, colours in [0, 1].
The bounds are the scene module's own sanity box (1 km, 0.1 mm .. 1 km sizes, scale 1e-3 .. 1e3).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from repbench.core.schema import Document, RelPath, Text, finite

MAX_BODIES = 256
MAX_COORD_M = 1000.0
MIN_SIZE_M, MAX_SIZE_M = 1e-4, 1000.0
MIN_SCALE, MAX_SCALE = 1e-3, 1e3

Coord = Annotated[float, finite(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Size = Annotated[float, finite(ge=MIN_SIZE_M, le=MAX_SIZE_M)]
Unit = Annotated[float, finite(ge=0.0, le=1.0)]
Vec3 = Annotated[list[Coord], Field(min_length=3, max_length=3)]


class BodyDoc(Document):
    """One body of a scene: a file (`source`) or a primitive (`shape` with its sizes)."""

    name: Text | None = None
    source: RelPath | None = None
    shape: Text | None = None
    size: Annotated[list[Size], Field(min_length=3, max_length=3)] | None = None
    radius: Size | None = None
    length: Size | None = None
    position: Vec3 | None = None
    # a unit quaternion (x, y, z, w); its norm is checked by the scene parser
    orientation: (
        Annotated[list[Annotated[float, finite(ge=-2.0, le=2.0)]], Field(min_length=4, max_length=4)] | None
    ) = None
    rpy_deg: (
        Annotated[list[Annotated[float, finite(ge=-36000.0, le=36000.0)]], Field(min_length=3, max_length=3)]
        | None
    ) = None
    scale: Annotated[float, finite(ge=MIN_SCALE, le=MAX_SCALE)] | None = None
    fixed: bool | None = None
    rest_on: Text | None = None
    color: Annotated[list[Unit], Field(min_length=4, max_length=4)] | None = None


class SceneDoc(Document):
    """A scene file's top level."""

    name: Text | None = None
    kind: Text | None = None
    ground: bool | None = None
    default_path: Text | None = None
    bounds: Annotated[list[Vec3], Field(min_length=2, max_length=2)] | None = None
    bodies: Annotated[list[BodyDoc], Field(min_length=1, max_length=MAX_BODIES)]


class NoiseDoc(Document):
    """A JSON noise file: an optional preset to start from, and fields that override it (each a
    finite number; which fields exist and their ranges are the sensor model's checks)."""

    preset: Text | None = None
    name: Text | None = None
    units: Text | None = None
    max_range: Annotated[float, finite(gt=0.0, le=1e6)] | None = None
    __pydantic_extra__: dict[str, Annotated[float, finite(ge=-1e6, le=1e6)]]
