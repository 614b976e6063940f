"""Child of tests/test_hostile_documents.py: read each (reader, path) under a memory limit and
print one line per input: "<path>\t<status>\t<seconds>\t<message>", status "ok",
"input_error" or "other" (any other exception, with its type)."""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path


def main() -> None:
    limit = int(sys.argv[1])
    from repbench.bench.results import RunFolder
    from repbench.core.errors import InputError
    from repbench.datasets.formats import load_captures
    from repbench.datasets.scenes import load_scene
    from repbench.datasets.sensor_noise import parse_noise

    readers = {
        "captures": lambda p: load_captures(p),
        "scene": lambda p: load_scene(str(p)),
        "noise": lambda p: parse_noise(str(p)),
        "run": lambda p: (RunFolder(p).read_run_info(), RunFolder(p).read_rows()),
    }
    # the libraries are imported: what an input may allocate is measured above this footprint
    used = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    resource.setrlimit(resource.RLIMIT_DATA, (used + limit, resource.RLIM_INFINITY))
    for arg in sys.argv[2:]:
        kind, path = arg.split("=", 1)
        t0 = time.perf_counter()
        try:
            readers[kind](Path(path))
            status, message = "ok", ""
        except InputError as exc:
            status, message = "input_error", str(exc)
        except Exception as exc:
            status, message = "other", f"{type(exc).__name__}: {exc}"
        dt = time.perf_counter() - t0
        print(f"{path}\t{status}\t{dt:.3f}\t{message[:400]!r}", flush=True)


if __name__ == "__main__":
    main()
