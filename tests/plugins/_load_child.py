"""Load map files in this process, for tests that must survive a crash or a runaway allocation.

Usage: python _load_child.py PLUGIN LIMIT_BYTES FILE...

After the imports, the data segment is capped at its current size plus LIMIT_BYTES
(RLIMIT_DATA, which covers malloc and anonymous mmap). Then each FILE is loaded, queried and
(where the plugin renders) rendered at 16x16, and one line is printed and flushed per file:
"<file>\\tok", "<file>\\tinput_error\\t<message>" (refused with InputError) or
"<file>\\tother\\t<type>: <message>" (any other exception, MemoryError included). A crash
shows as a signal exit status, and the files with no line tell which one did it.
"""

from __future__ import annotations

import resource
import sys

import numpy as np


def main() -> None:
    plugin, limit, paths = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    from repbench.core.errors import InputError
    from repbench.core.registry import load_registry

    cls = load_registry().get(plugin)
    used = _data_bytes()
    resource.setrlimit(resource.RLIMIT_DATA, (used + limit, used + limit))
    for path in paths:
        try:
            _exercise(cls, path)
        except InputError as exc:
            line = f"input_error\t{exc}"
        except BaseException as exc:
            line = f"other\t{type(exc).__name__}: {exc}"
        else:
            line = "ok"
        print(f"{path}\t{line}".replace("\n", " ")[:2000], flush=True)


def _exercise(cls: type, path: str) -> None:
    from repbench.core.camera import Camera

    rep = cls.load(path)
    occ = rep.query(np.random.default_rng(0).uniform(-1, 1, (256, 3)))
    assert occ.shape == (256,) and ((occ >= 0) & (occ <= 1)).all(), "query out of range"
    if hasattr(rep, "render"):
        c2w = np.eye(4)
        c2w[2, 3] = 3.0  # on +z, looking down -z at the origin
        rgb, depth = rep.render(Camera.from_fov(30.0, 16, 16, c2w))
        assert rgb.shape == (16, 16, 3) and depth.shape == (16, 16), "render shape"


def _data_bytes() -> int:
    """This process's data segment size now (VmData), bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmData:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmData in /proc/self/status")


if __name__ == "__main__":
    main()
