"""Test-only plugins for the harness: one that works, and ones that crash, hang or raise.

`BallMap` is a minimal but honest representation (a sphere fitted to the depth points), so the
harness and report tests do not depend on the real plugins. The others fail on purpose in
`build`, each in a different way the harness must survive. The module's hook registers those
four; `EXTRA` registers the ones that probe memory, progress, devices and time limits
(`MemoryMap`, `RunawayMap`, `ProgressMap`, `DeviceMap`, `BurnMap`, `SleepMap`, `CostlyMap`),
for the tests that need them.
"""

from __future__ import annotations

import ctypes
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.hookspecs import hookimpl
from repbench.core.params import RepParams, param
from repbench.core.representation import Representation, check_points


class BallMap(Representation):
    """A sphere fitted to the unprojected depth points, with one colour."""

    name = "ball_map"
    description = "Test reference: a sphere fitted to the depth points."
    suffix = ".npy"

    @dataclass(frozen=True)
    class Params(RepParams):
        scale: float = param(1.0, "Factor on the fitted radius.", gt=0)

    def __init__(self, params: RepParams | None = None) -> None:
        super().__init__(params)
        self.ball = np.zeros(7)  # cx, cy, cz, radius, r, g, b

    def build(self, captures: CaptureSet) -> None:
        pts = np.concatenate([cam.unproject(captures.depth[i])[0] for i, cam in enumerate(captures.cameras)])
        # least squares on |p|^2 = 2 c.p + (r^2 - |c|^2): exact for points on a sphere
        a = np.hstack([2 * pts, np.ones((len(pts), 1))])
        sol, *_ = np.linalg.lstsq(a, (pts**2).sum(1), rcond=None)
        centre = sol[:3]
        radius = float(np.sqrt(sol[3] + centre @ centre)) * self.params.scale
        colour = (captures.rgb[captures.mask].astype(np.float64) / 255).mean(0)
        self.ball = np.concatenate([centre, [radius], colour])

    def save(self, path: str | os.PathLike[str]) -> Path:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.save(f, self.ball, allow_pickle=False)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        try:
            ball = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: not a ball map ({exc})") from None
        rep = cls()
        rep.ball = np.asarray(ball, np.float64).reshape(7)
        return rep

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        p = check_points(points)
        return (np.linalg.norm(p - self.ball[:3], axis=1) <= self.ball[3]).astype(np.float32)

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        o, d = camera.rays()
        oc = o - self.ball[:3]
        a = (d * d).sum(1)
        b = 2 * (oc * d).sum(1)
        c = (oc * oc).sum(1) - self.ball[3] ** 2
        disc = b * b - 4 * a * c
        hit = disc >= 0
        t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.nan)
        rgb = np.where(hit[:, None], self.ball[4:], 1.0).astype(np.float32)
        shape = (camera.height, camera.width)
        return rgb.reshape(*shape, 3), t.astype(np.float32).reshape(shape)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        # a Fibonacci lattice: deterministic and even
        i = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * i / n)
        theta = np.pi * (1 + 5**0.5) * i
        unit = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
        return (self.ball[:3] + self.ball[3] * unit).astype(np.float32)


class _Failing(BallMap):
    suffix = ".npy"

    @dataclass(frozen=True)
    class Params(RepParams):
        pass


class CrashMap(_Failing):
    """Dies of a segmentation fault in build (a native library gone wrong)."""

    name = "crash_map"
    description = "Test plugin: segfaults in build."

    def build(self, captures: CaptureSet) -> None:
        ctypes.string_at(0)  # reads address 0: SIGSEGV


class HangMap(_Failing):
    """Never returns from build."""

    name = "hang_map"
    description = "Test plugin: hangs in build."

    def build(self, captures: CaptureSet) -> None:
        while True:
            time.sleep(1.0)


class RaiseMap(_Failing):
    """Raises in build."""

    name = "raise_map"
    description = "Test plugin: raises in build."

    def build(self, captures: CaptureSet) -> None:
        raise RuntimeError("deliberate failure in build")


MB = 1_000_000


class MemoryMap(BallMap):
    """A ball map whose build also allocates and touches `megabytes` MB, then frees them."""

    name = "memory_map"
    description = "Test plugin: allocates a given amount in build."

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        megabytes: int = param(0, "MB to allocate and touch in build.", ge=0)

    def build(self, captures: CaptureSet) -> None:
        # np.ones writes every page, so all of it is resident at once
        block = np.ones(self.params.megabytes * MB, np.uint8)
        assert int(block[::4096].sum()) == len(block[::4096])
        del block
        super().build(captures)


class RunawayMap(_Failing):
    """Allocates 50 MB more every 20 ms, touching it, until something stops it (or 2 GB)."""

    name = "runaway_map"
    description = "Test plugin: allocates without bound in build."

    def build(self, captures: CaptureSet) -> None:
        hoard = []
        while len(hoard) < 40:  # 2 GB: a safety stop should the limit not hold
            hoard.append(np.ones(50 * MB, np.uint8))
            time.sleep(0.02)


class ProgressMap(BallMap):
    """A ball map that reports `steps` steps of progress (with a loss) during build."""

    name = "progress_map"
    description = "Test plugin: reports its build's progress."

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        steps: int = param(5, "Steps to report.", ge=1)
        step_s: float = param(0.3, "Seconds per step.", ge=0)

    def build(self, captures: CaptureSet) -> None:
        from repbench.core.progress import report

        for step in range(1, self.params.steps + 1):
            time.sleep(self.params.step_s)
            report(step, self.params.steps, loss=1.0 / step)
        super().build(captures)


class DeviceMap(BallMap):
    """A ball map with a torch-style `device` parameter (never used: CUDA is checked up front)."""

    name = "device_map"
    description = "Test plugin: has a device parameter."

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        device: str = param("cpu", "Torch device.")


class BurnMap(BallMap):
    """A ball map whose build first burns `cpu_s` CPU seconds of its process in one thread."""

    name = "burn_map"
    description = "Test plugin: burns a given CPU time in build."

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        cpu_s: float = param(1.0, "CPU seconds to burn in build (one thread, busy loop).", ge=0)

    def build(self, captures: CaptureSet) -> None:
        # process_time counts this process's CPU, so a loaded machine lengthens the wall, not the work
        end = time.process_time() + self.params.cpu_s
        spins = 0
        while time.process_time() < end:
            spins += 1
        super().build(captures)


class SleepMap(BallMap):
    """A ball map whose build first sleeps `sleep_s` seconds (no CPU: a wait or a hang that ends)."""

    name = "sleep_map"
    description = "Test plugin: sleeps in build."

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        sleep_s: float = param(1.0, "Seconds to sleep in build.", ge=0)

    def build(self, captures: CaptureSet) -> None:
        time.sleep(self.params.sleep_s)
        super().build(captures)


class CostlyMap(BallMap):
    """A ball map that declares its cost per profile (`expected_cpu_s`) and has `threads`."""

    name = "costly_map"
    description = "Test plugin: declares its expected CPU seconds."
    expected_cpu_s: ClassVar[Mapping[str, float]] = {"smoke": 150.0, "quick": 600.0}

    @dataclass(frozen=True)
    class Params(BallMap.Params):
        threads: int = param(0, "Threads the build uses; 0: the class's resources.cpus.", ge=0)


@hookimpl
def repbench_register_representations(registry: object) -> None:
    for cls in (BallMap, CrashMap, HangMap, RaiseMap):
        registry.add(cls)  # type: ignore[attr-defined]


class _Extra:
    """A second plugin object: the probes of memory, progress and devices."""

    @staticmethod
    @hookimpl
    def repbench_register_representations(registry: object) -> None:
        for cls in (MemoryMap, RunawayMap, ProgressMap, DeviceMap, BurnMap, SleepMap, CostlyMap):
            registry.add(cls)  # type: ignore[attr-defined]


EXTRA = _Extra()
