"""A capture's views rendered by worker processes, each with its own PyBullet DIRECT client.

TinyRenderer is single-threaded, so `RenderPool.render` splits the views into contiguous chunks
that `workers` processes render at once. A PyBullet client cannot cross a fork, so the
workers come from a fork server (a fresh interpreter with no client and no threads of the
caller; "spawn" where there is none: `_context`; a script that calls `generate_captures` at
its top level needs the usual `if __name__ == "__main__":` guard, as multiprocessing runs
the main file again in each worker). Each rebuilds the parent's simulator (the caller's
`reload`, `pybullet_capture.reload_subject`): the same bodies loaded in the same order, so
the segmentation ids are the parent's, each put at the base pose the parent's client
recorded. A view's render depends on nothing but that state and its camera, so the images,
depth and masks are byte-identical to one client's serial render.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import tempfile
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.datasets.scenes import Scene

#: chunks per worker: small enough to even out the views' costs, large enough that each
#: chunk's transfer (its arrays, pickled through a pipe) is a small share of its render
CHUNKS_PER_WORKER = 4

#: below this many pixels in all views the default is one process: starting the workers
#: (about a second of CPU for the fork server's imports) costs more than the render saves
#: (TinyRenderer draws some 3 megapixels a second on a 2-core AMD EPYC)
PARALLEL_MIN_PIXELS = 4_000_000

#: this worker process's functions, client and the token of the subject it holds
_WORKER: dict[str, Any] = {}


def default_workers(pixels: int) -> int:
    """Render processes for `pixels` in all views: the CPUs this process may run on
    (`os.sched_getaffinity`; `os.cpu_count` elsewhere), or 1 below `PARALLEL_MIN_PIXELS`."""
    if pixels < PARALLEL_MIN_PIXELS:
        return 1
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def can_start_workers() -> bool:
    """Whether worker processes can start here: each runs the caller's `__main__` file again
    (multiprocessing's rule), which a program read from stdin ("<stdin>") does not have."""
    import sys

    path = getattr(sys.modules.get("__main__"), "__file__", None)
    return path is None or Path(path).is_file()


@dataclass(frozen=True)
class Subject:
    """What a worker rebuilds: the object (`_resolve_object`'s kind and path) or the scene,
    whether the ground plane is loaded, and every body's base pose in the parent's client
    (body id, position (3,) metres, quaternion xyzw (4,)), in id order."""

    obj: tuple[str, Path]
    scene: Scene | None
    ground: bool
    poses: tuple[tuple[int, tuple[float, ...], tuple[float, ...]], ...]


#: rebuilds the parent's simulator in a worker's client (`pybullet_capture.reload_subject`)
Reload = Callable[[int, Subject, Path], None]
#: one view's rgb, depth and mask (`pybullet_capture.view_arrays`)
ViewFn = Callable[
    [int, Camera, Sequence[int], float, tuple[float, float]],
    tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]],
]


@dataclass(frozen=True)
class ViewSpec:
    """How every view is rendered: the mask's body ids, the vertical fov in degrees and the
    render clip planes (near, far) in metres."""

    bodies: tuple[int, ...]
    fov_deg: float
    clip: tuple[float, float]


def _set_functions(reload: Reload, view: ViewFn) -> None:
    """Pool initializer: the functions that rebuild a subject and render one view."""
    _WORKER.update(reload=reload, view=view)


def _ready() -> None:
    """A task that does nothing: submitting it makes the pool start a worker now."""


def _rebuild(token: str, subject: Subject) -> None:
    """This worker's client with `subject`'s bodies at their poses (a new client per subject)."""
    import pybullet as p

    if "client" in _WORKER:
        p.disconnect(physicsClientId=_WORKER.pop("client"))
    client = p.connect(p.DIRECT)
    if client < 0:
        raise RuntimeError("cannot start a PyBullet DIRECT client in a render worker")
    # the converted meshes are read while loading, not while rendering
    with tempfile.TemporaryDirectory(prefix="repbench-render-") as tmp:
        _WORKER["reload"](client, subject, Path(tmp))
    _WORKER.update(client=client, token=token)


def _render_chunk(
    token: str, subject: Subject, spec: ViewSpec, start: int, cams: list[Camera]
) -> tuple[int, NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """Views `start`, `start + 1`, ... of `cams` as the worker's `view` makes them, stacked:
    (start, rgb (K, H, W, 3), depth (K, H, W), mask (K, H, W)). `token` names the subject:
    the worker rebuilds its client when it changes."""
    if _WORKER.get("token") != token:
        _rebuild(token, subject)
    view: ViewFn = _WORKER["view"]
    views = [view(_WORKER["client"], cam, spec.bodies, spec.fov_deg, spec.clip) for cam in cams]
    return start, *(np.stack([v[a] for v in views]) for a in range(3))  # type: ignore[return-value]


def _chunks(n: int, workers: int) -> Iterator[range]:
    size = max(1, math.ceil(n / (workers * CHUNKS_PER_WORKER)))
    for start in range(0, n, size):
        yield range(start, min(n, start + size))


def _context() -> multiprocessing.context.BaseContext:
    """ "forkserver" where there is one: its server starts from a fresh interpreter (no
    PyBullet client, no threads of this process) with this module imported once, and each
    worker is a cheap fork of it; it does not run the caller's `__main__` again (a script on
    stdin works). "spawn" elsewhere."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    # "__main__" too: each worker runs the caller's main file again unless the server has
    # (a command line's imports, once instead of once per worker)
    ctx.set_forkserver_preload(["__main__", __name__, "repbench.datasets.pybullet_capture", "pybullet"])
    return ctx


class RenderPool:
    """`workers` render processes, started at once so that their start (the fork server's
    imports) overlaps the caller's loading of the subject; `close` stops them.

    Each worker calls `reload(client, subject, tmp)` on a client of its own when it first
    sees a subject, then `view(client, camera, bodies, fov_deg, clip)` for each of its views
    (module-level functions: they reach the workers by name).
    """

    def __init__(self, workers: int, reload: Reload, view: ViewFn) -> None:
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self._pool = ProcessPoolExecutor(
            workers, _context(), initializer=_set_functions, initargs=(reload, view)
        )
        for _ in range(workers):  # the pool starts a worker per task submitted while none is idle
            self._pool.submit(_ready)

    def render(
        self,
        subject: Subject,
        spec: ViewSpec,
        cams: list[Camera],
        out: tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]],
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        """Render every camera of `cams` into `out` (rgb (N, H, W, 3), depth (N, H, W), mask
        (N, H, W), filled in place), calling `progress(done, N)` for each view as its chunk
        arrives (in view order).

        Raises:
            whatever a worker raised; `BrokenProcessPool` if one died or could not start.
        """
        n, token = len(cams), uuid.uuid4().hex
        futures = [
            self._pool.submit(_render_chunk, token, subject, spec, r.start, cams[r.start : r.stop])
            for r in _chunks(n, self.workers)
        ]
        for future in futures:  # in view order, each as soon as it is done
            start, rgb, depth, mask = future.result()
            k = len(rgb)
            out[0][start : start + k], out[1][start : start + k], out[2][start : start + k] = rgb, depth, mask
            if progress is not None:
                for done in range(start + 1, start + k + 1):
                    progress(done, n)

    def close(self) -> None:
        """Stop the workers (a task not yet started is dropped)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
