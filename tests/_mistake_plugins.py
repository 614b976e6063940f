"""A correct small plugin (`GoodBall`) and copies of it that each make one plugin author's mistake.

`GoodBall` fits a sphere to the depth points, renders it on the capture's background, saves one
`.npy` and loads it back with an `InputError` that names a bad file: it passes the conformance
suite, so a failure of a copy below comes from its one mistake. Each copy says which.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

from repbench.core import (
    Camera,
    CaptureSet,
    InputError,
    Profiles,
    RateDistortion,
    RepParams,
    Representation,
    atomic_path,
    check_points,
    param,
)


@dataclass(frozen=True)
class BallParams(RepParams):
    scale: float = param(1.0, "Factor on the fitted radius.", gt=0, le=10)


P = TypeVar("P", bound=RepParams)


class _Ball(Representation[P]):
    """A sphere fitted to the unprojected depth points, one colour, on the capture's background."""

    description = "Test plugin: a sphere fitted to the depth points."
    suffix = ".npy"

    def __init__(self, params: P | None = None) -> None:
        super().__init__(params)
        self.ball = np.zeros(10)  # centre (3), radius, colour (3), background (3)

    def build(self, captures: CaptureSet) -> None:
        pts = np.concatenate([cam.unproject(captures.depth[i])[0] for i, cam in enumerate(captures.cameras)])
        # least squares on |p|^2 = 2 c.p + (r^2 - |c|^2): exact for points on a sphere
        a = np.hstack([2 * pts, np.ones((len(pts), 1))])
        sol, *_ = np.linalg.lstsq(a, (pts**2).sum(1), rcond=None)
        radius = float(np.sqrt(sol[3] + sol[:3] @ sol[:3])) * float(getattr(self.params, "scale", 1.0))
        colour = (captures.rgb[captures.mask].astype(np.float64) / 255).mean(0)
        self.ball = np.concatenate([sol[:3], [radius], colour, captures.background])

    def save(self, path: str | os.PathLike[str]) -> Path:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.save(f, self.ball, allow_pickle=False)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        try:
            ball = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(f"{path}: not a {cls.name} map ({type(exc).__name__}: {exc})") from None
        if ball.shape != (10,) or not np.isfinite(ball).all():
            raise InputError(f"{path}: expected 10 finite numbers, got shape {ball.shape}")
        rep = cls()
        rep.ball = ball.astype(np.float64)
        return rep

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        p = check_points(points)
        return (np.linalg.norm(p - self.ball[:3], axis=1) <= self.ball[3]).astype(np.float32)

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        rgb, depth = self._trace(camera)
        shape = (camera.height, camera.width)
        return rgb.reshape(*shape, 3), depth.reshape(shape)

    def _trace(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(H*W, 3) float32 colours and (H*W,) float32 depths, row-major (`Camera.rays`)."""
        o, d = camera.rays()  # scaled so that t is the depth
        oc = o - self.ball[:3]
        a, b = (d * d).sum(1), 2 * (oc * d).sum(1)
        disc = b * b - 4 * a * ((oc * oc).sum(1) - self.ball[3] ** 2)
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        hit = (disc >= 0) & (t > 0)
        rgb = np.where(hit[:, None], self.ball[4:7], self.ball[7:]).astype(np.float32)
        return rgb, np.where(hit, t, np.nan).astype(np.float32)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        i = np.arange(n) + 0.5  # a Fibonacci lattice: deterministic and even
        phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
        unit = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
        return (self.ball[:3] + self.ball[3] * unit).astype(np.float32)


class GoodBall(_Ball[BallParams]):
    """The correct one."""

    name = "good_ball"


class Uint8Render(GoodBall):
    """Mistake: colours in 0-255 uint8, as an image file holds them."""

    name = "uint8_render"

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        rgb, depth = super().render(camera)
        return np.round(rgb * 255).astype(np.uint8), depth  # type: ignore[return-value]


class Float64Render(GoodBall):
    """Mistake: float64 colours (NumPy's default)."""

    name = "float64_render"

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        rgb, depth = super().render(camera)
        return rgb.astype(np.float64), depth  # type: ignore[return-value]


class SwappedRender(GoodBall):
    """Mistake: the image reshaped to (width, height): unseen on square images."""

    name = "swapped_render"

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        rgb, depth = self._trace(camera)
        return rgb.reshape(camera.width, camera.height, 3), depth.reshape(camera.width, camera.height)


class SidecarSave(GoodBall):
    """Mistake: the map's metadata in a second file beside the one `save` is given."""

    name = "sidecar_save"

    def save(self, path: str | os.PathLike[str]) -> Path:
        out = super().save(path)
        Path(path).with_suffix(".json").write_text(json.dumps({"radius": float(self.ball[3])}))
        return out


class BareLoad(GoodBall):
    """Mistake: `load` lets NumPy's own exception out of a bad file (no `InputError`)."""

    name = "bare_load"

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        rep = cls()
        rep.ball = np.load(path, allow_pickle=False).reshape(10)
        return rep


@dataclass(frozen=True)
class UnboundedParams(RepParams):
    neighbours: int = param(8, "Points averaged per surfel.")


class UnboundedParam(_Ball[UnboundedParams]):
    """Mistake: an int parameter with no bounds, so `--set neighbours=0` reaches the build."""

    name = "unbounded_param"


@dataclass(frozen=True)
class BadDefaultParams(RepParams):
    neighbours: int = param(0, "Points averaged per surfel.", ge=1)
    scale: float = param(1.0, "Factor on the fitted radius.", gt=0, le=10)


class BadDefault(_Ball[BadDefaultParams]):
    """Mistake: a default outside its own bounds, under a profile and a rate-distortion preset
    that never set it (each of which used to report it again)."""

    name = "bad_default"
    profiles: ClassVar[Profiles] = {"quick": {"scale": 2.0}}
    rate_distortion = RateDistortion("scale", (0.5, 1.0, 2.0, 4.0))
