"""The parent process's own reads under the run's memory limit.

Every plugin builds in a child with `--memory-limit`; the parent also reads the capture set
(to validate it before a run folder is made). The readers refuse sizes over the formats' caps
before allocating, but those caps are absolute (about a gigabyte of pixels), not this
machine's budget. `memory_capped` lowers the process's data-segment limit (RLIMIT_DATA: heap
and private mappings, what NumPy's arrays live in) to what the process holds now plus the
limit for the duration of a read, so a capture that needs more than a build would be allowed
is refused with a message rather than taking the machine, and restores it afterwards.
"""

from __future__ import annotations

import contextlib
import resource
from collections.abc import Iterator

from repbench.bench.harness.process import status_bytes
from repbench.core.errors import InputError

#: the least a capped read is allowed, whatever the limit (see `memory_capped`)
MIN_CAP_BYTES = 512 * 2**20


@contextlib.contextmanager
def memory_capped(limit_bytes: int | None, what: str) -> Iterator[None]:
    """Run the block with at most `limit_bytes` more data memory; MemoryError becomes InputError.

    Args:
        limit_bytes: the extra bytes allowed (the run's `--memory-limit`), at least
            `MIN_CAP_BYTES`; None: no cap.
        what: what is being read, for the message (e.g. the capture folder).

    Raises:
        InputError: the block ran out of the allowed memory; names `what` and the limit.
    """
    current = status_bytes("VmData") if limit_bytes is not None else None
    if limit_bytes is None or current is None:
        yield
        return
    # OpenBLAS allocates its thread buffers on the first product and exits the process when
    # that fails: have them allocated before the cap
    import numpy as np

    _ = np.ones((512, 512)) @ np.ones((512, 512))  # large enough to start every BLAS thread
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    # a floor: imports inside the block map their libraries' data segments, and a limit so
    # small that they fail would fail every child anyway (the rows say so)
    cap = current + max(int(limit_bytes), MIN_CAP_BYTES)
    if soft != resource.RLIM_INFINITY:
        cap = min(cap, soft)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (cap, hard))
    try:
        yield
    except MemoryError:
        raise InputError(
            f"{what}: reading it needs more than the memory limit of {limit_bytes / 2**30:.2f} GiB "
            "(--memory-limit); a smaller capture or a larger limit"
        ) from None
    finally:
        resource.setrlimit(resource.RLIMIT_DATA, (soft, hard))
