"""This process's CPU time and memory as the kernel counts them (shared by the child's build,
the online stream and the parent's capped reads)."""

from __future__ import annotations

import resource
import sys
from pathlib import Path


def cpu_seconds() -> float:
    """User plus system CPU seconds of this process, all its threads."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def maxrss_bytes() -> int:
    """The process's whole life's peak resident memory (ru_maxrss), bytes."""
    # Linux reports kilobytes, macOS bytes
    scale = 1 if sys.platform == "darwin" else 1024
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * scale


def status_bytes(field_name: str) -> int | None:
    """A "kB" field of /proc/self/status (VmRSS, VmHWM, VmData) in bytes; None where there is none."""
    try:
        text = Path("/proc/self/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(field_name + ":"):
            return int(line.split()[1]) * 1024
    return None
