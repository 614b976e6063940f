"""PLY files for the plugins: one writer and one tolerant, bounded reader (plyfile).

Writing: binary little-endian, fixed-size elements from NumPy structured arrays, plus the
triangle `face` list (uchar count, int indices, as Open3D, MeshLab and trimesh write); the
byte count is known without writing (`ply_size`).

Reading: any PLY with the needed properties, ascii or binary of either byte order, any numeric
types, extra properties and elements ignored, through `plyfile`, so a file re-saved by
Open3D, trimesh or MeshLab loads. Before plyfile allocates anything, the header is parsed on
its own (at most MAX_HEADER_BYTES) and each element's declared row count is checked against
the bytes the body really has: a 200-byte file cannot declare 10^12 vertices and make the
reader allocate them.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_path
from repbench.core.errors import InputError

#: a PLY header longer than this is refused (ours are a few hundred bytes)
MAX_HEADER_BYTES = 1 << 16
#: NumPy dtype -> PLY type name, for writing
_PLY_NAME = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint"}
_PLY_NAME |= {"f4": "float", "f8": "double"}
FACE_DTYPE = np.dtype([("n", "u1"), ("vertex_indices", "<i4", (3,))])
COLOR_NAMES = ("red", "green", "blue")


# ---------------------------------------------------------------------------------- writing
def _property_lines(arr: NDArray[Any]) -> list[str]:
    assert arr.dtype.names is not None
    lines = []
    for name in arr.dtype.names:
        dt = arr.dtype.fields[name][0]  # type: ignore[index]
        lines.append(f"property {_PLY_NAME[dt.base.str[1:]]} {name}")
    return lines


def header_bytes(
    elements: Sequence[tuple[str, NDArray[Any]]], n_faces: int | None, comments: Sequence[str]
) -> bytes:
    """The header `write_ply` writes (faces, when given, come after the other elements)."""
    lines = ["ply", "format binary_little_endian 1.0", "comment repbench"]
    for c in comments:
        if "\n" in c or "\r" in c:
            raise ValueError(f"a PLY comment cannot hold a newline: {c!r}")
        lines.append(f"comment {c}")
    for name, arr in elements:
        lines.append(f"element {name} {len(arr)}")
        lines += _property_lines(arr)
    if n_faces is not None:
        lines += [f"element face {n_faces}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_ply(
    path: str | os.PathLike[str],
    elements: Sequence[tuple[str, NDArray[Any]]],
    faces: NDArray[np.int32] | None = None,
    comments: Sequence[str] = (),
) -> Path:
    """Write a binary little-endian PLY atomically.

    Args:
        path: the file. elements: (name, structured array) in file order; each field is a
            scalar property of its dtype (little-endian). faces: optional (F, 3) triangle
            vertex indices, written last as the `face` list element. comments: ASCII lines.
    """
    body = [np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder("<"))).tobytes() for _, arr in elements]
    if faces is not None:
        face = np.empty(len(faces), FACE_DTYPE)
        face["n"] = 3
        face["vertex_indices"] = faces
        body.append(face.tobytes())
    data = header_bytes(elements, None if faces is None else len(faces), comments) + b"".join(body)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def ply_size(
    elements: Sequence[tuple[str, NDArray[Any]]], n_faces: int | None = None, comments: Sequence[str] = ()
) -> int:
    """The bytes `write_ply` writes for these elements, face count and comments."""
    body = sum(arr.dtype.itemsize * len(arr) for _, arr in elements)
    body += 0 if n_faces is None else n_faces * FACE_DTYPE.itemsize
    return len(header_bytes(elements, n_faces, comments)) + body


def vertex_array(points: NDArray[np.floating], colors: NDArray[np.uint8]) -> NDArray[Any]:
    """(N,) structured float32 x, y, z + uchar red, green, blue: the plugins' vertex element."""
    dt = np.dtype([(c, "<f4") for c in "xyz"] + [(c, "u1") for c in COLOR_NAMES])
    vert = np.empty(len(points), dt)
    for k, c in enumerate("xyz"):
        vert[c] = points[:, k]
    for k, c in enumerate(COLOR_NAMES):
        vert[c] = colors[:, k]
    return vert


# ---------------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class PlyFile:
    """A PLY read by `read_ply`: element name -> structured array, and the header comments."""

    elements: dict[str, NDArray[Any]]
    comments: tuple[str, ...]
    name: str

    def require(self, element: str, props: Sequence[str]) -> NDArray[Any]:
        """The element's array, checked to have the properties `props`.

        Raises:
            InputError: the element or a property is missing (names the file and what).
        """
        arr = self.elements.get(element)
        if arr is None:
            raise InputError(f"{self.name}: PLY has no '{element}' element (has {sorted(self.elements)})")
        missing = [p for p in props if p not in (arr.dtype.names or ())]
        if missing:
            raise InputError(f"{self.name}: PLY element '{element}' lacks properties {missing}")
        return arr


def _header_only(data: bytes, name: str) -> Any:
    """plyfile's parse of the header alone (bounded), with the body offset."""
    import plyfile

    end = data.find(b"end_header", 0, MAX_HEADER_BYTES)
    if not data.startswith(b"ply") or end < 0:
        raise InputError(
            f"{name}: not a PLY file (no 'ply' magic or no 'end_header' in its first "
            f"{MAX_HEADER_BYTES} bytes)"
        )
    nl = data.find(b"\n", end)
    if nl < 0:
        raise InputError(f"{name}: PLY header does not end with a newline")
    try:
        header = plyfile.PlyData._parse_header(io.BytesIO(data[: nl + 1]))
    except (plyfile.PlyParseError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{name}: malformed PLY header: {exc}") from None
    return header, nl + 1


def _check_counts(header: Any, body: int, name: str) -> None:
    """Refuse element counts the body cannot hold (before plyfile allocates them).

    Binary: each row takes at least its scalar properties' bytes plus each list's count;
    ascii: at least 2 bytes (a digit and a separator) per property per row.
    """
    import plyfile

    need = 0
    for elt in header.elements:
        if header.text:
            row = 2 * len(elt.properties)
        else:
            row = 0
            for p in elt.properties:
                dt = p.list_dtype()[0] if isinstance(p, plyfile.PlyListProperty) else p.dtype()
                row += np.dtype(dt).itemsize
        need += elt.count * max(row, 1)
        if need > body:
            raise InputError(
                f"{name}: PLY element '{elt.name}' declares {elt.count} rows; the file's "
                f"{body}-byte body cannot hold them"
            )


def read_ply(path: str | os.PathLike[str], list_lengths: dict[str, dict[str, int]] | None = None) -> PlyFile:
    """Read any PLY through plyfile, with the declared sizes checked first.

    Args:
        path: the file. list_lengths: known list lengths, e.g. {"face": {"vertex_indices": 3}}:
            rows with another length are refused, and binary files are read without a
            per-row Python loop.

    Raises:
        FileNotFoundError: no such file. InputError: not a readable PLY (names the file).
    """
    import plyfile

    path = Path(path)
    data = path.read_bytes()
    header, offset = _header_only(data, path.name)
    _check_counts(header, len(data) - offset, path.name)
    known = {}
    for elt in header.elements:
        props = {p.name for p in elt.properties}
        known[elt.name] = {k: v for k, v in (list_lengths or {}).get(elt.name, {}).items() if k in props}
    try:
        ply = plyfile.PlyData.read(str(path), mmap="c", known_list_len=known)
        elements = {e.name: np.array(e.data) for e in ply.elements}
    except (plyfile.PlyParseError, ValueError, TypeError, IndexError, OverflowError) as exc:  # uchar 999
        raise InputError(f"{path.name}: cannot read PLY: {exc}") from None
    return PlyFile(elements, tuple(ply.comments), path.name)


def points_and_colors(ply: PlyFile, element: str = "vertex") -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """(N, 3) float32 positions and (N, 3) uint8 colours of an element (white when uncoloured).

    Float colours are taken as [0, 1] (the PLY convention for float colour properties),
    integer ones as 0-255.

    Raises:
        InputError: no x, y, z; a non-finite position; colours out of range.
    """
    arr = ply.require(element, "xyz")
    points = np.stack([arr[c].astype(np.float64) for c in "xyz"], 1)
    if not np.isfinite(points).all():
        raise InputError(f"{ply.name}: vertex positions contain NaN or infinity")
    names = arr.dtype.names or ()
    if not all(c in names for c in COLOR_NAMES):
        return points.astype(np.float32), np.full((len(arr), 3), 255, np.uint8)
    cols = np.stack([arr[c] for c in COLOR_NAMES], 1)
    if np.issubdtype(cols.dtype, np.floating):
        if not (np.isfinite(cols).all() and (cols >= 0).all() and (cols <= 1).all()):
            raise InputError(f"{ply.name}: float vertex colours must lie in [0, 1]")
        cols = np.round(cols * 255)
    elif len(cols) and (cols.min() < 0 or cols.max() > 255):
        raise InputError(f"{ply.name}: integer vertex colours must lie in [0, 255]")
    return points.astype(np.float32), cols.astype(np.uint8)


def triangles(ply: PlyFile, n_vertices: int) -> NDArray[np.int32]:
    """(F, 3) int32 triangles of the `face` element (`vertex_indices` or `vertex_index`).

    Raises:
        InputError: no face element, a non-triangle face, or an index out of [0, n_vertices).
    """
    arr = ply.elements.get("face")
    if arr is None:
        raise InputError(f"{ply.name}: PLY has no 'face' element")
    names = arr.dtype.names or ()
    prop = next((p for p in ("vertex_indices", "vertex_index") if p in names), None)
    if prop is None:
        raise InputError(f"{ply.name}: PLY face element has no vertex_indices list")
    col = arr[prop]
    if not len(arr):  # `element face 0`: no triangles (reshape cannot infer a row length)
        return np.zeros((0, 3), np.int32)
    if col.dtype == object:  # plyfile's general list path: one array per row
        if any(len(r) != 3 for r in col):
            raise InputError(f"{ply.name}: PLY faces must all be triangles")
        tri = np.array([np.asarray(r) for r in col], np.int64).reshape(-1, 3)
    else:
        tri = np.asarray(col, np.int64).reshape(len(arr), -1)
        if tri.shape[1] != 3:
            raise InputError(f"{ply.name}: PLY faces must all be triangles")
    if len(tri) and (tri.min() < 0 or tri.max() >= n_vertices):
        raise InputError(f"{ply.name}: face indices must lie in [0, {n_vertices})")
    return tri.astype(np.int32)


# ---------------------------------------------------------------------------------- comments
def background_comment(background: NDArray[np.float32]) -> str:
    """The header comment that records the render background (exact float32 reprs)."""
    return "background " + " ".join(repr(float(c)) for c in np.asarray(background, np.float32))


def parse_background(name: str, comments: Sequence[str]) -> NDArray[np.float32]:
    """The background from `background_comment`'s line, white when there is none.

    Raises:
        InputError: the line is there but malformed.
    """
    for c in comments:
        if c.startswith("background"):
            try:
                bg = np.array([float(x) for x in c.split()[1:]], np.float32)
            except ValueError:
                bg = np.zeros(0, np.float32)
            if bg.shape != (3,) or not np.isfinite(bg).all() or (bg < 0).any() or (bg > 1).any():
                raise InputError(f"{name}: malformed background comment {c!r}")
            return bg
    return np.ones(3, np.float32)
