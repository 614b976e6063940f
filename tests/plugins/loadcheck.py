"""Run `_load_child.py` on map files in a subprocess with a memory limit; parse its lines."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

CHILD = Path(__file__).with_name("_load_child.py")
#: what a load may allocate above the libraries' own footprint
MEMORY_LIMIT = 1 << 30


@dataclass(frozen=True)
class Outcome:
    """One file's result: status is "ok", "input_error", "other" or "no result" (a crash)."""

    path: Path
    status: str
    message: str


def load_in_child(
    plugin: str, paths: list[Path], limit: int = MEMORY_LIMIT, timeout: float = 120
) -> list[Outcome]:
    """Load every file in one child process; a file after a crash gets status "no result".

    The returncode of a crashed child (e.g. -11 for SIGSEGV) is in that outcome's message.
    """
    proc = subprocess.run(
        [sys.executable, str(CHILD), plugin, str(limit), *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    got: dict[str, tuple[str, str]] = {}
    for line in proc.stdout.splitlines():
        parts = line.split("\t", 2)
        if len(parts) >= 2:
            got[parts[0]] = (parts[1], parts[2] if len(parts) > 2 else "")
    why = f"child exit {proc.returncode}; stderr tail: {proc.stderr[-500:]}"
    return [Outcome(p, *got.get(str(p), ("no result", why))) for p in paths]
