"""What one build of a plugin needs from the machine it runs on: CPUs, a GPU, memory.

A plugin states it with the class attribute `resources: ClassVar[Resources]` (default
`Resources()`: one CPU, no GPU, no memory estimate). The Ray executor
(`repbench.bench.sweeps.ray_executor`) turns it into each task's `num_cpus`, `num_gpus` and `memory`,
so Ray places a build only on a node that can hold it; the harness divides a run's CPU seconds
by the same `build_cpus` to count its time limit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

GIB = 1 << 30


@dataclass(frozen=True)
class Resources:
    """A build's needs, as a scheduler asks for them.

    Attributes:
        cpus: CPU cores one build keeps busy (>= 1). A plugin with a `threads` parameter uses
            that many when it is above 0; the Ray executor then reserves `threads` cores instead.
        gpu: the build can use a GPU (it has a `device` parameter with "cuda"); the Ray
            executor asks for one only when the cluster has GPUs.
        memory_bytes: an estimate of the build's peak resident memory in bytes (Ray's `memory`
            reservation), or None: no estimate, nothing reserved.
    """

    cpus: int = 1
    gpu: bool = False
    memory_bytes: int | None = None

    def __post_init__(self) -> None:
        # bool is an int: Resources(cpus=True) is a slip, not one CPU
        if isinstance(self.cpus, bool) or not isinstance(self.cpus, int) or self.cpus < 1:
            raise ValueError(f"Resources.cpus must be an int >= 1, got {self.cpus!r}")
        if not isinstance(self.gpu, bool):
            raise ValueError(f"Resources.gpu must be a bool, got {self.gpu!r}")
        mem = self.memory_bytes
        if mem is not None and (isinstance(mem, bool) or not isinstance(mem, int) or mem < 1):
            raise ValueError(f"Resources.memory_bytes must be a positive int or None, got {mem!r}")


def build_cpus(resources: Resources, params: Mapping[str, Any]) -> int:
    """The CPU threads one build with `params` ({field: value}) may keep busy (>= 1).

    The plugin's `threads` param when it has one above 0 (the build runs that many threads);
    else `resources.cpus`. The Ray executor reserves this many cores, and the harness counts a
    run's CPU seconds per this many threads against its time limit.
    """
    threads = params.get("threads")
    if isinstance(threads, int) and not isinstance(threads, bool) and threads > 0:
        return threads
    return resources.cpus
