"""A folder's files as one value (relative path -> bytes, each with its sha256), and back.

A sweep on a Ray cluster cannot hand its tasks a path: the nodes share no filesystem. The
driver packs the capture folder once (`pack_folder`), puts the pack in Ray's object store, and
each task unpacks it into a temporary folder on its node (`unpack`). The run's own files (map,
renders) come back the same way (`pack_folder` of the run folder, `unpack` into the sweep
folder, file by file atomically).

A pack is a plain dict, so nothing but bytes, strings and ints crosses the wire::

    {"format": 1, "kind": "folder" | "file", "name": <the file's name, kind "file">,
     "files": {relative POSIX path: bytes}, "sha256": {relative path: hex digest},
     "bytes": total size of the files}

Unpacking checks every path stays inside the target (no absolute path, no "..", no link
out), every digest and the total, so a damaged or hostile pack writes nothing outside and is
refused by name.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path, PurePosixPath
from typing import Any

from repbench.core.atomic import write_bytes
from repbench.core.errors import InputError

PACK_FORMAT = 1
#: the largest pack by default (bytes): a capture set or a run's files that a task ships
MAX_PACK_BYTES = 4 << 30


def pack_folder(root: str | os.PathLike[str], max_bytes: int = MAX_PACK_BYTES) -> dict[str, Any]:
    """Pack every regular file under `root` (or `root` itself when it is a file).

    Hidden files (a name starting with ".": lock files, temporaries of atomic writes) are left
    out; they are not data. A link is followed only when it stays inside `root`.

    Args:
        root: a folder, or one file (a `tiny_nerf_data.npz` capture).
        max_bytes: the largest total size accepted.

    Returns:
        The pack (see the module doc).

    Raises:
        InputError: `root` missing, a link out of it, or more than `max_bytes` in all (named).
    """
    root = Path(root)
    if root.is_file():
        data = root.read_bytes()
        _check_total(root, len(data), max_bytes)
        return _pack("file", {root.name: data}, name=root.name)
    if not root.is_dir():
        raise InputError(f"{root}: no such file or folder to pack")
    files: dict[str, bytes] = {}
    total = 0
    top = root.resolve()
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not path.is_file():
            continue
        if not path.resolve().is_relative_to(top):
            raise InputError(f"{path}: a link out of {root}; copy the file into the folder")
        data = path.read_bytes()
        total += len(data)
        _check_total(root, total, max_bytes)
        files[rel.as_posix()] = data
    return _pack("folder", files)


def _pack(kind: str, files: dict[str, bytes], name: str | None = None) -> dict[str, Any]:
    return {
        "format": PACK_FORMAT,
        "kind": kind,
        "name": name,
        "files": files,
        "sha256": {rel: hashlib.sha256(data).hexdigest() for rel, data in files.items()},
        "bytes": sum(len(d) for d in files.values()),
    }


def _check_total(root: Path, total: int, max_bytes: int) -> None:
    if total > max_bytes:
        raise InputError(
            f"{root}: more than {max_bytes} bytes to pack ({total} so far); a Ray task ships its "
            "capture set and its results by value, so keep them below that"
        )


def pack_bytes(pack: dict[str, Any]) -> int:
    """The total size of a pack's files in bytes."""
    return int(pack.get("bytes", 0))


def unpack(pack: Any, dest: str | os.PathLike[str], max_bytes: int = MAX_PACK_BYTES) -> Path:
    """Write a pack's files under `dest` (each atomically) and return the packed path there.

    Args:
        pack: a `pack_folder` dict.
        dest: the folder to write into (made when missing).
        max_bytes: the largest total size accepted.

    Returns:
        `dest` for a packed folder, `dest / name` for a packed file.

    Raises:
        InputError: not a pack of this format, a path that leaves `dest`, a digest or size
            that does not match (checked for every file before any is written).
    """
    files = _checked_files(pack, max_bytes)
    dest = Path(dest)
    targets = {rel: safe_target(dest, rel) for rel in files}
    for rel, data in files.items():
        write_bytes(targets[rel], data)
    dest.mkdir(parents=True, exist_ok=True)
    return dest / pack["name"] if pack["kind"] == "file" else dest


def _checked_files(pack: Any, max_bytes: int) -> dict[str, bytes]:
    """The pack's {relative path: bytes}, after checking its layout, digests and total."""
    if not isinstance(pack, dict) or pack.get("format") != PACK_FORMAT:
        raise InputError(f"not a capture pack of format {PACK_FORMAT}: {type(pack).__name__}")
    files, digests = pack.get("files"), pack.get("sha256")
    if (
        pack.get("kind") not in ("folder", "file")
        or not isinstance(files, dict)
        or not isinstance(digests, dict)
    ):
        raise InputError("capture pack: 'kind', 'files' or 'sha256' is malformed")
    if pack["kind"] == "file" and (len(files) != 1 or pack.get("name") not in files):
        raise InputError("capture pack: a packed file must hold exactly its own name")
    if set(files) != set(digests):
        raise InputError("capture pack: the files and their sha256 digests do not match one to one")
    total = 0
    for rel, data in files.items():
        if not isinstance(rel, str) or not isinstance(data, bytes):
            raise InputError(f"capture pack: entry {rel!r} is not a path and its bytes")
        if hashlib.sha256(data).hexdigest() != digests[rel]:
            raise InputError(f"capture pack: {rel}: sha256 does not match (damaged in transit)")
        total += len(data)
    if total != pack.get("bytes") or total > max_bytes:
        raise InputError(
            f"capture pack: {total} bytes, the pack says {pack.get('bytes')} (limit {max_bytes})"
        )
    return files


def safe_target(dest: Path, rel: str) -> Path:
    """`dest / rel` after checking `rel` is a plain relative POSIX path that stays inside `dest`.

    Raises:
        InputError: an empty, absolute or backslashed path, a "." or ".." part, or one that
            resolves (through a link already in `dest`) outside it.
    """
    pure = PurePosixPath(rel)
    if (
        not rel
        or "\\" in rel
        or "\x00" in rel
        or pure.is_absolute()
        or any(p in ("", ".", "..") for p in rel.split("/"))
    ):
        raise InputError(f"pack path {rel!r}: not a plain relative path inside the folder")
    target = dest / Path(*pure.parts)
    if not target.resolve().is_relative_to(dest.resolve()):
        raise InputError(f"pack path {rel!r}: leaves {dest}")
    return target
