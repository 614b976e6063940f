"""Test plugins of the Ray executor's tests (importable by path in a Ray worker's build child)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from repbench.core.atomic import atomic_path
from repbench.core.captures import CaptureSet
from repbench.core.params import RepParams, param
from repbench.core.representation import Representation, check_points


class Sleepy(Representation):
    """A test map that builds at once, except run `hang_value` while the file `hang_flag` exists.

    The hanging build first writes `<hang_flag>.started`, so a test knows it is running.
    `build_info` reports the OMP_NUM_THREADS the build ran with.
    """

    name: ClassVar[str] = "sleepy"
    description: ClassVar[str] = "test-only representation that can hang"
    suffix: ClassVar[str] = ".json"

    @dataclass(frozen=True)
    class Params(RepParams):
        value: int = param(0, "The factor.", ge=0)
        hang_value: int = param(-1, "The value whose build hangs while hang_flag exists (-1: none).", ge=-1)
        hang_flag: str = param("", "A file: while it exists, build hang_value hangs.")
        threads: int = param(0, "Threads (asks the Ray executor for that many CPUs).", ge=0)

    def build(self, captures: CaptureSet) -> None:
        p = self.params
        assert isinstance(p, Sleepy.Params)
        if p.value == p.hang_value and p.hang_flag and Path(p.hang_flag).exists():
            Path(p.hang_flag + ".started").write_text(str(os.getpid()))
            time.sleep(600)

    def build_info(self) -> dict[str, Any]:
        return {"omp_num_threads": os.environ.get("OMP_NUM_THREADS")}

    def save(self, path: str | os.PathLike[str]) -> Path:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.params.to_dict()))
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Sleepy:
        return cls(cls.Params(**json.loads(Path(path).read_text())))

    def query(self, points: Any) -> Any:
        return np.zeros(len(check_points(points)), np.float32)
