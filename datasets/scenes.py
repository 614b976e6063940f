"""Scenes: the bodies a capture renders, from a small JSON or TOML file or a named preset.

A scene is a list of bodies with poses (the schema is in docs/scenes.md): per body a
pybullet_data name or a file path relative to the scene file (it must stay inside that file's
folder), or a primitive shape (box, sphere, cylinder); a position in metres; an orientation as
an (x, y, z, w) quaternion or roll/pitch/yaw in degrees; an optional uniform scale; whether its
base is fixed; and optionally the body it rests on (its lowest point is then put on that
body's top). Everything here is parsing and checking: `repbench.datasets.pybullet_capture`
loads the bodies into PyBullet.

The ground plane (plane.urdf at z = 0, `ground = true`, the default) is not part of a scene:
never in the masks, never in the ground truth. A room brings its floor and walls as bodies of
its own (`ground = false`), and then they ARE the scene: masked and in the ground truth.

Presets: `r2d2` is the paper's capture, exactly `--object r2d2.urdf` (the same files, byte for
byte: it is an alias, see `OBJECT_PRESETS`); `tabletop` is a table with eight objects resting
on it; `room` is a floor, four walls and furniture, with the recommended camera path
"mobile" (`default_path`; the capture itself uses whatever path its options name).
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from repbench.core.errors import InputError
from repbench.core.schema import parse_json, validate
from repbench.datasets import scene_schema

SCENE_KINDS = ("object", "tabletop", "room")
PRIMITIVES = ("box", "sphere", "cylinder")
BODY_SUFFIXES = (".urdf", ".obj", ".stl", ".ply")
SCENE_SUFFIXES = (".json", ".toml")
MAX_SCENE_FILE_BYTES = 1 << 20  # a scene file is a short list of poses, not data
# the sanity box (declared in scene_schema): no coordinate of a body's position or of its placed
# geometry beyond 1 km of the origin, and no scale or primitive size outside 0.1 mm .. 1 km
# (objects are 5 cm to 3 m; these only catch a unit slip or a typo, they tune nothing to one object)
MAX_BODIES = scene_schema.MAX_BODIES
MAX_COORD_M = scene_schema.MAX_COORD_M
MIN_SIZE_M, MAX_SIZE_M = scene_schema.MIN_SIZE_M, scene_schema.MAX_SIZE_M
MIN_SCALE, MAX_SCALE = scene_schema.MIN_SCALE, scene_schema.MAX_SCALE
# |q| may differ from 1 by this much (a hand-written 0.7071 is fine); it is then normalised
UNIT_QUATERNION_TOLERANCE = 1e-3
GROUND = "ground"  # the `rest_on` value that puts a body on z = 0

# the presets that are one-object captures: `--scene r2d2` is `--object r2d2.urdf`
OBJECT_PRESETS = {"r2d2": "r2d2.urdf"}

_BODY_KEYS = frozenset(
    {"name", "source", "shape", "size", "radius", "length", "position", "orientation", "rpy_deg"}
    | {"scale", "fixed", "rest_on", "color"}
)
_SCENE_KEYS = frozenset({"name", "kind", "ground", "default_path", "bounds", "bodies"})


@dataclass(frozen=True)
class Body:
    """One body of a scene, checked.

    Attributes:
        name: unique within the scene.
        kind: "urdf", "mesh" or a primitive ("box", "sphere", "cylinder").
        source: the text of the file (the `source` field) or the primitive's name.
        path: the resolved file of a urdf or mesh body, None for a primitive.
        size: a primitive's dimensions in metres: box (3,) full extents, sphere (radius,),
            cylinder (radius, length along its local z); () for files.
        position: (3,) metres, the base frame's origin in the world (z up, the ground at 0).
        orientation: (4,) unit quaternion (x, y, z, w) of the base frame.
        scale: uniform scale (URDF globalScaling, a mesh's meshScale, a primitive's size).
        fixed: load with a fixed base (nothing is simulated: the body stays where it is put).
        rest_on: None, "ground" or an earlier body's name: the body is moved along z so its
            lowest visual point lies on the top of that body's visual bounds (z = 0 for the
            ground), and `position[2]` is then an extra lift above it (0 to touch).
        color: (4,) rgba of a mesh or primitive body (a URDF keeps its own materials).
    """

    name: str
    kind: str
    source: str
    path: Path | None
    size: tuple[float, ...]
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    scale: float
    fixed: bool
    rest_on: str | None
    color: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class Scene:
    """A checked scene.

    Attributes:
        name: the preset's name or the file's `name` (default: the file's stem).
        kind: "object", "tabletop" or "room" (what the harness and the paths may rely on).
        bodies: at least one.
        ground: add the ground plane (never part of the scene, see the module docstring).
        default_path: the camera path the scene recommends (e.g. "mobile"), or None.
        bounds: ((3,), (3,)) min and max corners in metres every body must lie in, or None:
            then the capture's bounds are the bodies' union AABB padded as for one object.
        file: the scene file as given, None for a preset.
        sha256: hex digest of the scene file's bytes, None for a preset.
    """

    name: str
    kind: str
    bodies: tuple[Body, ...]
    ground: bool = True
    default_path: str | None = None
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    file: str | None = None
    sha256: str | None = None

    def describe(self, positions: list[tuple[float, float, float]] | None = None) -> dict[str, Any]:
        """`metadata["scene"]`: JSON-ready name, kind, bodies (placed `positions` if given)."""
        bodies = []
        for i, b in enumerate(self.bodies):
            pos = positions[i] if positions is not None else b.position
            entry: dict[str, Any] = {"name": b.name, "kind": b.kind, "source": _display(b)}
            if b.size:
                entry["size"] = list(b.size)
            entry |= {"position": [float(x) for x in pos], "orientation": list(b.orientation)}
            entry |= {"scale": b.scale, "fixed": b.fixed}
            if b.rest_on is not None:
                entry["rest_on"] = b.rest_on
            bodies.append(entry)
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "ground": self.ground, "bodies": bodies}
        if self.default_path is not None:
            out["default_path"] = self.default_path
        if self.file is not None:
            out |= {"file": self.file, "sha256": self.sha256}
        return out


def _display(body: Body) -> str:
    """pybullet_data files by their name, other files by path, primitives by shape."""
    if body.path is None:
        return body.source
    import pybullet_data

    data = Path(pybullet_data.getDataPath()).resolve()
    return f"pybullet_data/{body.path.relative_to(data)}" if data in body.path.parents else str(body.path)


def scene_names() -> tuple[str, ...]:
    """The preset names, `r2d2` first."""
    return (*OBJECT_PRESETS, *_PRESETS)


def load_scene(name_or_file: str) -> Scene:
    """The preset called `name_or_file`, else the scene file at that path.

    `r2d2` (an `OBJECT_PRESETS` alias) is a one-body scene here; the capture generator
    renders it as the plain object capture.

    Raises:
        InputError: neither a preset nor a readable .json/.toml file, or a bad scene (the
            message names the file, the body index and the field).
    """
    if name_or_file in OBJECT_PRESETS:
        data = {"kind": "object", "bodies": [{"source": OBJECT_PRESETS[name_or_file], "rest_on": GROUND}]}
        return parse_scene(data, f"scene preset {name_or_file!r}", None, name=name_or_file)
    if name_or_file in _PRESETS:
        return parse_scene(_PRESETS[name_or_file], f"scene preset {name_or_file!r}", None, name=name_or_file)
    path = Path(name_or_file).expanduser()
    if path.suffix.lower() not in SCENE_SUFFIXES:
        raise InputError(
            f"scene {name_or_file!r}: not a preset ({', '.join(scene_names())}) "
            f"and not a scene file ({', '.join(SCENE_SUFFIXES)})"
        )
    raw = _read_scene_file(path)
    data = _decode(raw, path)
    scene = parse_scene(data, f"scene file {str(path)!r}", path.resolve().parent, name=path.stem)
    return replace(scene, file=str(path), sha256=hashlib.sha256(raw).hexdigest())


def _read_scene_file(path: Path) -> bytes:
    if not path.is_file():
        raise InputError(
            f"scene file {str(path)!r}: no such file (and not a preset: {', '.join(scene_names())})"
        )
    if path.stat().st_size > MAX_SCENE_FILE_BYTES:
        raise InputError(
            f"scene file {str(path)!r}: over {MAX_SCENE_FILE_BYTES} bytes; a scene is a short list"
        )
    return path.read_bytes()


def _decode(raw: bytes, path: Path) -> dict[str, Any]:
    """The JSON or TOML document as a dict (by the file's suffix)."""
    where = f"scene file {str(path)!r}"
    try:
        text = raw.decode("utf-8")
        # JSON through the schema layer's parser (bounded nesting and integer size)
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else parse_json(text, where)
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 text ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: malformed TOML: {exc}") from None
    except InputError:  # parse_json's own message
        raise
    except RecursionError:  # TOML nested deeper than the interpreter's stack
        raise InputError(f"{where}: nested too deeply to read") from None
    except ValueError as exc:  # TOML: an integer over Python's 4300-digit conversion limit
        raise InputError(f"{where}: malformed TOML: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{where}: the top level must be an object (a table), got {type(data).__name__}")
    # types and ranges of every field, declared once (scene_schema); the checks below add the
    # rules between fields
    validate(scene_schema.SceneDoc, data, where)
    return data


def parse_scene(data: dict[str, Any], where: str, base: Path | None, *, name: str) -> Scene:
    """Check a decoded scene document.

    Args:
        data: the document. where: "scene file '...'" for the messages. base: the scene
            file's folder (body files must stay inside it), None for a preset (pybullet_data
            names only). name: the default scene name.

    Raises:
        InputError: an unknown key, a bad field, no bodies, duplicate names or bodies.
    """
    unknown = sorted(set(data) - _SCENE_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(sorted(_SCENE_KEYS))})")
    kind = data.get("kind", "object")
    if kind not in SCENE_KINDS:
        raise InputError(f"{where}: field 'kind' = {kind!r}: must be one of {', '.join(SCENE_KINDS)}")
    bodies_raw = data.get("bodies")
    if not isinstance(bodies_raw, list) or not bodies_raw:
        raise InputError(f"{where}: field 'bodies' must be a non-empty list of bodies")
    if len(bodies_raw) > MAX_BODIES:
        raise InputError(f"{where}: field 'bodies' has {len(bodies_raw)} bodies, over the {MAX_BODIES} limit")
    bodies: list[Body] = []
    for i, raw in enumerate(bodies_raw):
        body = _parse_body(raw, f"{where}: body {i}", base, i, bodies)
        bodies.append(body)
    return Scene(
        name=_text(data.get("name", name), f"{where}: field 'name'"),
        kind=kind,
        bodies=tuple(bodies),
        ground=_flag(data.get("ground", True), f"{where}: field 'ground'"),
        default_path=None
        if data.get("default_path") is None
        else _text(data["default_path"], f"{where}: field 'default_path'"),
        bounds=None if data.get("bounds") is None else _bounds(data["bounds"], f"{where}: field 'bounds'"),
    )


def _parse_body(raw: Any, where: str, base: Path | None, index: int, earlier: list[Body]) -> Body:
    """One body; `earlier` are the bodies before it (names, duplicates, `rest_on`)."""
    if not isinstance(raw, dict):
        raise InputError(f"{where}: must be an object (a table), got {type(raw).__name__}")
    unknown = sorted(set(raw) - _BODY_KEYS)
    if unknown:
        raise InputError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(sorted(_BODY_KEYS))})")
    kind, source, path, size = _body_geometry(raw, where, base)
    default_name = f"{Path(source).stem}_{index}" if path is not None else f"{source}_{index}"
    name = _text(raw.get("name", default_name), f"{where}: field 'name'")
    if any(b.name == name for b in earlier):
        raise InputError(f"{where}: field 'name' = {name!r}: duplicate body name")
    position = _vector(raw.get("position", [0.0, 0.0, 0.0]), 3, f"{where}: field 'position'")
    if max(abs(x) for x in position) > MAX_COORD_M:
        raise InputError(
            f"{where}: field 'position' = {list(position)}: beyond {MAX_COORD_M:g} m of the origin"
        )
    body = Body(
        name=name,
        kind=kind,
        source=source,
        path=path,
        size=size,
        position=(position[0], position[1], position[2]),
        orientation=_orientation(raw, where),
        scale=_scale(raw.get("scale", 1.0), f"{where}: field 'scale'"),
        fixed=_flag(raw.get("fixed", True), f"{where}: field 'fixed'"),
        rest_on=_rest_on(raw.get("rest_on"), where, earlier),
        color=None if raw.get("color") is None else _color(raw["color"], f"{where}: field 'color'"),
    )
    for other in earlier:
        if (other.kind, other.source, other.size, other.position, other.orientation, other.scale) == (
            body.kind,
            body.source,
            body.size,
            body.position,
            body.orientation,
            body.scale,
        ) and other.rest_on == body.rest_on:
            raise InputError(
                f"{where}: the same body at the same pose as body {earlier.index(other)} ({other.name!r})"
            )
    return body


def _body_geometry(
    raw: dict[str, Any], where: str, base: Path | None
) -> tuple[str, str, Path | None, tuple[float, ...]]:
    """(kind, source text, resolved file or None, primitive size) of a body."""
    has_source, has_shape = "source" in raw, "shape" in raw
    if has_source == has_shape:
        raise InputError(
            f"{where}: give exactly one of field 'source' (a file) or field 'shape' ({', '.join(PRIMITIVES)})"
        )
    if has_source:
        for key in ("size", "radius", "length"):
            if key in raw:
                raise InputError(f"{where}: field {key!r} is for a 'shape' body, not a 'source' file")
        source = _text(raw["source"], f"{where}: field 'source'")
        path = resolve_body_file(source, base, f"{where}: field 'source'")
        return ("urdf" if path.suffix.lower() == ".urdf" else "mesh"), source, path, ()
    shape = raw["shape"]
    if shape not in PRIMITIVES:
        raise InputError(f"{where}: field 'shape' = {shape!r}: must be one of {', '.join(PRIMITIVES)}")
    need = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "length")}[shape]
    extra = sorted({"size", "radius", "length"} - set(need) & set(raw))
    if extra:
        raise InputError(f"{where}: field {extra[0]!r} does not apply to a {shape}")
    dims: list[float] = []
    for key in need:
        if key not in raw:
            raise InputError(f"{where}: a {shape} needs field {key!r}")
        value = raw[key]
        vals = (
            _vector(value, 3, f"{where}: field {key!r}")
            if key == "size"
            else (_number(value, f"{where}: field {key!r}"),)
        )
        for v in vals:
            if not MIN_SIZE_M <= v <= MAX_SIZE_M:
                raise InputError(
                    f"{where}: field {key!r} = {value!r}: sizes must be in {MIN_SIZE_M:g}..{MAX_SIZE_M:g} m"
                )
        dims.extend(vals)
    return shape, shape, None, tuple(dims)


def resolve_body_file(source: str, base: Path | None, where: str) -> Path:
    """The file of a body's `source`: relative to the scene file's folder `base` (and inside
    it), else a pybullet_data name.

    Raises:
        InputError: an absolute path, a path escaping `base`, a suffix that is not a URDF or
            mesh, or no such file ("unknown body").
    """
    import pybullet_data

    rel = Path(source)
    if rel.suffix.lower() not in BODY_SUFFIXES:
        raise InputError(f"{where} = {source!r}: expected a {', '.join(BODY_SUFFIXES)} file")
    if rel.is_absolute() or rel.drive:
        raise InputError(f"{where} = {source!r}: must be relative to the scene file's folder, not absolute")
    if base is not None:
        path = (base / rel).resolve()
        if not path.is_relative_to(base.resolve()):
            raise InputError(f"{where} = {source!r}: escapes the scene file's folder {str(base)!r}")
        if path.is_file():
            return path
    data = Path(pybullet_data.getDataPath()).resolve()
    path = (data / rel).resolve()
    if ".." not in rel.parts and path.is_relative_to(data) and path.is_file():
        return path
    here = "next to the scene file nor " if base is not None else ""
    raise InputError(f"{where} = {source!r}: unknown body, no such file {here}in pybullet_data")


def _orientation(raw: dict[str, Any], where: str) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) from `orientation` or `rpy_deg` (identity if neither)."""
    if "orientation" in raw and "rpy_deg" in raw:
        raise InputError(f"{where}: give field 'orientation' (quaternion) or field 'rpy_deg', not both")
    if "rpy_deg" in raw:
        r, p, y = (math.radians(a) for a in _vector(raw["rpy_deg"], 3, f"{where}: field 'rpy_deg'"))
        return rpy_quaternion(r, p, y)
    q = _vector(raw.get("orientation", [0.0, 0.0, 0.0, 1.0]), 4, f"{where}: field 'orientation'")
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise InputError(
            f"{where}: field 'orientation' = {list(q)}: not a unit quaternion (x, y, z, w); its norm is {norm:.6g}"
        )
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def rpy_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of extrinsic x-y-z rotations by roll, pitch, yaw radians (URDF's `rpy`,
    PyBullet's `getQuaternionFromEuler`): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def _rest_on(value: Any, where: str, earlier: list[Body]) -> str | None:
    if value is None:
        return None
    name = _text(value, f"{where}: field 'rest_on'")
    if name != GROUND and not any(b.name == name for b in earlier):
        raise InputError(
            f"{where}: field 'rest_on' = {name!r}: not 'ground' and no earlier body has that name"
        )
    return name


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where} = {value!r}: must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{where} = {value!r}: must be finite")
    return v


def _vector(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise InputError(f"{where} = {value!r}: must be a list of {n} numbers")
    return tuple(_number(v, where) for v in value)


def _scale(value: Any, where: str) -> float:
    s = _number(value, where)
    if not MIN_SCALE <= s <= MAX_SCALE:
        raise InputError(f"{where} = {value!r}: must be in {MIN_SCALE:g}..{MAX_SCALE:g}")
    return s


def _color(value: Any, where: str) -> tuple[float, float, float, float]:
    c = _vector(value, 4, where)
    if not all(0.0 <= v <= 1.0 for v in c):
        raise InputError(f"{where} = {value!r}: rgba components must be in [0, 1]")
    return (c[0], c[1], c[2], c[3])


def _bounds(value: Any, where: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InputError(f"{where} = {value!r}: must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] metres")
    lo, hi = (_vector(v, 3, where) for v in value)
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        raise InputError(f"{where} = {value!r}: each min must be below its max")
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"{where} = {value!r}: must be a non-empty string")
    return value


def _flag(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{where} = {value!r}: must be true or false")
    return value


def _on_table(
    source: str, x: float, y: float, yaw: float = 0.0, scale: float = 1.0, **kw: Any
) -> dict[str, Any]:
    """A tabletop body resting on the table at (x, y), turned by `yaw` degrees."""
    return {
        "source": source,
        "position": [x, y, 0.0],
        "rpy_deg": [0.0, 0.0, yaw],
        "scale": scale,
        "rest_on": "table",
    } | kw


def _box(
    name: str, size: list[float], xy: tuple[float, float], rgba: list[float], z: float | None = None
) -> dict[str, Any]:
    """A room's box: a wall, the floor or a piece of furniture; standing on the floor unless `z`."""
    pos = [xy[0], xy[1], 0.0 if z is None else z]
    body: dict[str, Any] = {"name": name, "shape": "box", "size": size, "position": pos, "color": rgba}
    return body if z is not None else body | {"rest_on": "floor"}


# The table of pybullet_data (1.5 x 1.0 m, top at 0.625 m) with eight objects on its top, each
# far enough from the others that no two touch (tests/datasets/test_scenes.py checks it).
_TABLETOP: dict[str, Any] = {
    "kind": "tabletop",
    "bodies": [
        {"name": "table", "source": "table/table.urdf", "rest_on": GROUND},
        _on_table("tray/traybox.urdf", 0.38, 0.18, scale=0.5, name="tray"),
        _on_table("objects/mug.urdf", -0.5, 0.22, yaw=30.0, name="mug"),
        _on_table("duck_vhacd.urdf", -0.15, -0.25, yaw=-60.0, name="duck"),
        _on_table("teddy_vhacd.urdf", -0.12, 0.12, yaw=200.0, name="teddy"),
        _on_table("lego/lego.urdf", -0.5, -0.25, name="lego_a"),
        _on_table("lego/lego.urdf", -0.42, -0.28, yaw=25.0, name="lego_b"),
        _on_table("sphere2.urdf", 0.15, -0.22, scale=0.12, name="ball"),
        _on_table("cube_small.urdf", 0.45, -0.3, yaw=15.0, name="cube"),
    ],
}

_WALL = [0.82, 0.8, 0.74, 1.0]
_WOOD = [0.55, 0.38, 0.22, 1.0]
# A 5 x 4 m room without a ceiling: a floor slab (its top at z = 0), four 2.5 m walls standing
# on it, and furniture, all bodies of the scene (no ground plane).
_ROOM: dict[str, Any] = {
    "kind": "room",
    "ground": False,
    "default_path": "mobile",
    "bodies": [
        _box("floor", [5.2, 4.2, 0.05], (0.0, 0.0), [0.6, 0.6, 0.62, 1.0], z=-0.025),
        _box("wall_north", [5.2, 0.1, 2.5], (0.0, 2.05), _WALL),
        _box("wall_south", [5.2, 0.1, 2.5], (0.0, -2.05), _WALL),
        _box("wall_east", [0.1, 4.0, 2.5], (2.55, 0.0), _WALL),
        _box("wall_west", [0.1, 4.0, 2.5], (-2.55, 0.0), _WALL),
        {"name": "table", "source": "table/table.urdf", "position": [0.9, 0.6, 0.0], "rest_on": "floor"},
        _box("cabinet", [0.5, 0.4, 1.2], (-2.1, 1.6), _WOOD),
        _box("sofa", [0.9, 2.0, 0.45], (-1.7, -0.6), [0.3, 0.4, 0.6, 1.0]),
        {"name": "bin", "shape": "cylinder", "radius": 0.15, "length": 0.4, "position": [1.9, -1.6, 0.0]}
        | {"rest_on": "floor", "color": [0.2, 0.5, 0.3, 1.0]},
        {
            "name": "ball",
            "source": "sphere2.urdf",
            "scale": 0.25,
            "position": [0.2, -1.0, 0.0],
            "rest_on": "floor",
        },
        {
            "name": "duck",
            "source": "duck_vhacd.urdf",
            "scale": 2.0,
            "position": [0.8, 0.6, 0.0],
            "rest_on": "table",
        },
    ],
}

_PRESETS: dict[str, dict[str, Any]] = {"tabletop": _TABLETOP, "room": _ROOM}
