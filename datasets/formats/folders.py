"""Output folders of the capture writers: refused when a file is in the way, locked for one
writer at a time, and cleared of the temporary folders that killed saves left behind."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from repbench.core.atomic import file_in_the_way
from repbench.core.errors import InputError

STALE_TEMP_AGE_S = 600.0  # a save's temp folder without a live owner this old is abandoned


def check_output_folder(folder: Path) -> None:
    """Refuse an output folder that cannot be made: it, or a folder above it, is a file.

    Raises:
        InputError: naming the file in the way.
    """
    p = file_in_the_way(folder)
    if p is not None:
        what = "is a file" if p == folder else f"is under {p}, which is a file"
        raise InputError(f"{folder}: cannot write a capture folder there: it {what}")


@contextlib.contextmanager
def output_lock(folder: Path) -> Iterator[None]:
    """Hold the lock of writing the capture folder `folder` for the whole capture, so a second
    `repbench capture` into the same folder stops at once instead of silently replacing the
    first one's folder when both finish. The lock is an exclusive `flock` on a hidden file
    beside the folder (`.{name}.lock`, holding the writer's pid), released by the kernel when
    the process ends, however it ends.

    Raises:
        InputError: another live process holds it (naming its pid).
    """
    import fcntl

    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot write a capture folder there ({exc.strerror or exc})") from None
    lock = folder.with_name(f".{folder.name}.lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:  # a read-only or full filesystem: say so before any rendering
        raise InputError(f"{folder}: cannot write a capture folder there ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            raise InputError(
                f"{folder}: another repbench capture (pid {other}) is writing this folder; "
                "wait for it to finish or choose another OUT"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                lock.unlink()  # before the unlock: a waiter never locks a file that is gone
    finally:
        os.close(fd)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def remove_stale_temps(folder: Path, max_age_s: float = STALE_TEMP_AGE_S) -> list[Path]:
    """Remove the hidden temporary folders of saves into `folder` that can no longer finish.

    `atomic_dir` names its temporary folder `.{name}.{pid}.{random}`: one whose process is
    dead is stale at once; one without a pid (an older repbench) or whose pid may have been
    reused once it is older than `max_age_s` seconds. Returns the removed paths.
    """
    removed: list[Path] = []
    now = time.time()
    if not folder.parent.is_dir():
        return removed
    for cand in folder.parent.iterdir():
        if not cand.name.startswith(f".{folder.name}.") or not cand.is_dir() or cand.is_symlink():
            continue
        rest = cand.name[len(folder.name) + 2 :]
        pid_part = rest.split(".", 1)[0]
        try:
            age = now - cand.stat().st_mtime
        except OSError:
            continue
        dead = pid_part.isdigit() and not _pid_alive(int(pid_part))
        if dead or age > max_age_s:
            shutil.rmtree(cand, ignore_errors=True)
            removed.append(cand)
    return removed
