"""Bounded readers for untrusted capture files: check what a file declares before allocating.

A 228-byte `.npy` whose header claims (100000, 100000) would make `np.load` ask for 37 GiB; a
deeply nested JSON raises RecursionError; a binary transforms.json raises UnicodeDecodeError.
These readers look at the declared shape, dtype and size first, compare them with what the
caller expects and with the file's own length, and raise `CaptureError` naming the file.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.errors import CaptureError, InputError
from repbench.core.schema import parse_json

MAX_JSON_BYTES = 64 * 2**20  # transforms.json of 10000 frames is about 10 MB
MAX_ARRAY_BYTES = 2 * 2**30  # no single array of a capture is larger (ground truth included)
MAX_PLY_HEADER_BYTES = 64 * 2**10


def require_regular(path: Path, where: object = None) -> None:
    """Refuse a path that exists but is not a regular file: reading a FIFO blocks forever, a
    device never ends. A missing file is left to the caller's own message.

    Raises:
        CaptureError: naming `where` (default: the path).
    """
    if path.exists() and not path.is_file():
        raise CaptureError(f"{where or path}: not a regular file (a FIFO, a device or a folder)")


def read_json(path: Path) -> Any:
    """The parsed JSON document in `path` (UTF-8, at most `MAX_JSON_BYTES`).

    Raises:
        CaptureError: unreadable, too large, not UTF-8, not JSON, nested too deeply, or an
            integer of more than 4300 digits.
    """
    require_regular(path)
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise CaptureError(f"{path}: {size} bytes is larger than the {MAX_JSON_BYTES} allowed for JSON")
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaptureError(
            f"{path}: not UTF-8 text, so not JSON ({exc.reason} at byte {exc.start})"
        ) from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        # jiter (repbench.core.schema): bounded nesting, no integer of over 4300 digits
        return parse_json(text, path)
    except InputError as exc:
        raise CaptureError(str(exc)) from None


def _npy_header(f: IO[bytes], where: str) -> tuple[tuple[int, ...], np.dtype[Any], int]:
    """(shape, dtype, header length in bytes) of the .npy stream `f`, positioned at its start."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(f)
        else:
            raise CaptureError(f"{where}: unsupported .npy version {version}")
    except CaptureError:
        raise
    except Exception as exc:  # numpy raises ValueError, SyntaxError, EOFError ... on a bad header
        raise CaptureError(f"{where}: not a valid .npy header ({type(exc).__name__}: {exc})") from None
    del fortran  # either order holds the same bytes
    if dtype.hasobject:
        raise CaptureError(f"{where}: .npy holds Python objects (dtype {dtype}); only plain numbers are read")
    return tuple(int(s) for s in shape), dtype, f.tell()


def _check_declared(
    shape: tuple[int, ...],
    dtype: np.dtype[Any],
    payload: int,
    where: str,
    *,
    kinds: str,
    ndim: int,
    expect: tuple[int | None, ...] | None,
    max_elements: int | None = None,
) -> None:
    """Refuse a header whose dtype, shape or byte count is not what the caller and file allow.

    `max_elements`: the most elements the format can legitimately hold for this array (e.g. the
    writer's 512^3 occupancy grid), checked from the header before anything is read or inflated.
    """
    if dtype.kind not in kinds:
        raise CaptureError(f"{where}: dtype {dtype} is not allowed here (kinds {kinds!r})")
    if len(shape) != ndim:
        raise CaptureError(f"{where}: array has shape {shape}, expected {ndim} dimensions")
    if expect is not None and any(e is not None and e != s for e, s in zip(expect, shape, strict=True)):
        want = tuple("*" if e is None else e for e in expect)
        raise CaptureError(f"{where}: array has shape {shape}, expected {want}")
    elements = math.prod(shape)
    if max_elements is not None and elements > max_elements:
        raise CaptureError(
            f"{where}: array of shape {shape} has {elements} elements, over the {max_elements} this file may hold"
        )
    nbytes = elements * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise CaptureError(
            f"{where}: array of shape {shape} would need {nbytes} bytes (limit {MAX_ARRAY_BYTES})"
        )
    if nbytes != payload:
        raise CaptureError(
            f"{where}: header declares shape {shape} of {dtype} ({nbytes} bytes) but the file holds {payload}"
        )


def read_npy(
    path: Path,
    *,
    kinds: str = "f",
    ndim: int,
    expect: tuple[int | None, ...] | None = None,
) -> NDArray[Any]:
    """The array in the .npy file `path`, after its header has been checked.

    Args:
        path: the file. kinds: allowed dtype kinds (numpy `dtype.kind` letters, "f" float,
            "b" bool, "iu" integers). ndim: required number of dimensions. expect: required
            size per axis, None for any.

    Raises:
        CaptureError: unreadable, a bad header, an unexpected dtype or shape, or a declared
            size that the file's length does not hold (nothing large is allocated first).
    """
    where = str(path)
    require_regular(path)
    try:
        with path.open("rb") as f:
            size = path.stat().st_size
            shape, dtype, header = _npy_header(f, where)
            _check_declared(shape, dtype, size - header, where, kinds=kinds, ndim=ndim, expect=expect)
            f.seek(0)
            return np.asarray(np.lib.format.read_array(f, allow_pickle=False))
    except CaptureError:
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise CaptureError(f"{where}: cannot read ({type(exc).__name__}: {exc})") from None


def read_npz(path: Path, specs: dict[str, dict[str, Any]]) -> dict[str, NDArray[Any]]:
    """The named arrays of the .npz file `path`, each checked as `read_npy` checks one.

    `specs` maps an array name to `read_npy`'s keyword arguments (kinds, ndim, expect) and
    optionally `max_elements` (an absolute cap from what the format holds). The
    zip directory's uncompressed sizes are checked before anything is inflated, so a zip bomb
    is refused.

    Raises:
        CaptureError: not a zip, a missing array, or any check of `read_npy` failing.
    """
    out: dict[str, NDArray[Any]] = {}
    require_regular(path)
    try:
        with zipfile.ZipFile(path) as z:
            for name, spec in specs.items():
                where = f"{path}: array {name!r}"
                try:
                    info = z.getinfo(f"{name}.npy")
                except KeyError:
                    have = ", ".join(n.removesuffix(".npy") for n in z.namelist())
                    raise CaptureError(f"{path}: missing array {name!r} (has {have})") from None
                if info.file_size > MAX_ARRAY_BYTES + 4096:
                    raise CaptureError(f"{where}: {info.file_size} bytes uncompressed is over the limit")
                with z.open(info) as f:
                    shape, dtype, header = _npy_header(f, where)
                    _check_declared(shape, dtype, info.file_size - header, where, **spec)
                with z.open(info) as f:
                    out[name] = np.asarray(np.lib.format.read_array(f, allow_pickle=False))
    except CaptureError:
        raise
    except Exception as exc:  # zipfile and zlib raise a zoo: BadZipFile, zlib.error, EOFError, ...
        raise CaptureError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from None
    return out


def ply_element_counts(path: Path) -> dict[str, int]:
    """Element counts that a PLY header declares, checked against the file's length.

    Every property of every element takes at least one byte in the body (binary or ASCII),
    so counts whose total exceeds the body cannot be real: refusing them bounds what a PLY
    reader allocates by the file's own size.

    Raises:
        CaptureError: not a PLY, a header that does not end, or counts beyond the body.
    """
    require_regular(path)
    try:
        with path.open("rb") as f:
            head = f.read(MAX_PLY_HEADER_BYTES)
        size = path.stat().st_size
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc.strerror})") from None
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise CaptureError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    counts: dict[str, int] = {}
    props: dict[str, int] = {}
    current = None
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == "element":
            if not words[2].isdigit():
                raise CaptureError(f"{path}: element {words[1]!r} has count {words[2]!r}")
            current = words[1]
            counts[current], props[current] = int(words[2]), 0
        elif words[:1] == ["property"] and current is not None:
            props[current] += 1
    body = size - end - len(b"end_header")
    need = sum(counts[k] * max(props[k], 1) for k in counts)
    if need > body:
        raise CaptureError(f"{path}: header declares {counts} elements, more than its {body} bytes can hold")
    return counts
