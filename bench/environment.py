"""The environment a run was measured in: versions, CPU, GPU, commit, seeds.

Recorded once per run as `environment.json`, so numbers from two machines or two commits can
be told apart. Nothing here imports torch or open3d: versions come from package metadata, the
GPU from `nvidia-smi`, so the parent process of a run stays light.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

# the packages whose versions change the numbers
PACKAGES = (
    "repbench",
    "numpy",
    "scipy",
    "torch",
    "open3d-cpu",
    "open3d",
    "octomap-python",
    "pybullet",
    "trimesh",
    "safetensors",
    "pillow",
    "matplotlib",
    "pluggy",
    "click",
    "psutil",
    "lpips",
)


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution, None when absent."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else `platform.processor()`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def usable_cpus() -> int:
    """CPUs this process may run on (the affinity mask), not the machine's total."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def gpus() -> list[dict[str, str]]:
    """NVIDIA GPUs seen by `nvidia-smi` (name, memory, driver); empty when none."""
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return []
    try:
        out = subprocess.run(
            [exe, "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    rows = []
    for line in out.strip().splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) == 3:
            rows.append({"name": parts[0], "memory": parts[1], "driver": parts[2]})
    return rows


def git_commit(path: Path | None = None) -> dict[str, Any]:
    """The commit of the source tree (and whether it has uncommitted changes), or None values.

    Args:
        path: a folder inside the repository; default: this package's source folder.
    """
    where = path or Path(__file__).resolve().parent
    exe = shutil.which("git")
    if exe is None:
        return {"commit": None, "dirty": None}

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run([exe, "-C", str(where), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def total_memory_bytes() -> int | None:
    """Physical memory of the machine in bytes."""
    try:
        import psutil

        return int(psutil.virtual_memory().total)
    except ImportError:  # psutil is a dependency; this only guards odd installs
        return None


def collect_environment(
    seeds: dict[str, Any] | None = None, extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Everything that identifies where and with what a run was measured.

    Args:
        seeds: the seeds in use (e.g. query points, capture generator, plugin params).
        extra: more fields to record (e.g. the run's options).
    """
    env: dict[str, Any] = {
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "usable_cpus": usable_cpus(),
        "memory_bytes": total_memory_bytes(),
        "gpus": gpus(),
        "git": git_commit(),
        "packages": package_versions(),
        "threads_env": {
            k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS") if k in os.environ
        },
        "seeds": dict(seeds or {}),
    }
    if extra:
        env.update(extra)
    return env
