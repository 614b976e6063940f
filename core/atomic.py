"""Atomic file writes: a reader sees the old file or the whole new one, never half of it.

Every writer goes through a temporary file beside the target (same folder, so the rename
stays on one filesystem), flushes it to disk and renames it over the target in one
`os.replace`. A crash, a full disk or an exception before the rename leaves the old file as
it was and no temporary behind; the data is synced before the rename, so a power cut after
it cannot leave an empty file under the new name.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path` in one rename.

    The temporary file keeps `path`'s suffix, so libraries that pick a format from the
    extension (Open3D, OctoMap, PIL) write the right format.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        _fsync_file(tmp)
        # mkstemp creates 0600 files; give the result the permissions a plain open() would
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def _fsync_file(path: Path) -> None:
    # the writer (a library, for atomic_path) may have closed the file without syncing it
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    # makes the rename itself durable; folders cannot be opened for syncing everywhere
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write `data` to `path` atomically and return the path.

    Raises:
        OSError: as the write raised it, with `filename` set to `path` (a full disk's error
            from the temporary file names neither), so the message can say where.
    """
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    except OSError as exc:
        if exc.filename is None or str(exc.filename).startswith(str(Path(path).parent / ".")):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 `text` to `path` atomically and return the path."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write `obj` as indented JSON to `path` atomically (NaN and inf are written as null)."""
    return write_text(path, json.dumps(finite_or_none(obj), indent=2, sort_keys=False) + "\n")


def finite_or_none(obj: Any) -> Any:
    """`obj` with every NaN and infinite float, in nested dicts, lists and tuples, as None.

    Strict JSON has no NaN or Infinity, and readers in other languages reject them; tuples
    come back as lists.
    """
    if isinstance(obj, float) and (obj != obj or obj in (float("inf"), float("-inf"))):
        return None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    return obj


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary folder beside `path`; on success it becomes `path`.

    On any error the temporary folder is removed, so no half-written folder is left. An
    existing `path` is replaced only once the new one is complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the pid in the name lets a later save tell a killed writer's leftovers from a live one's
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700 folders
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def file_in_the_way(folder: str | os.PathLike[str]) -> Path | None:
    """The first path at or above `folder` that exists but is not a folder (a file, or a
    dangling link), so that `mkdir -p folder` would fail half-way; None when it can be made.

    Callers turn it into an InputError in their own words (an output folder of run, sweep or
    capture).
    """
    folder = Path(folder)
    for p in (folder, *folder.parents):
        if p.exists() or p.is_symlink():
            return None if p.is_dir() else p
    return None
