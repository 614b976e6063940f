"""The `Representation` contract every plugin implements.

A representation is built from a capture set's train split, saved in its own open format,
loaded back without executing code, sized in bytes on disk, and queried for occupancy. Three
optional capabilities are found with `isinstance` on the protocols below: `Renderable`
(image metrics), `HasSurface` (geometric metrics) and `Distance` (distance metrics: the
planner's "how far is the nearest obstacle?").
"""

from __future__ import annotations

import os
import tempfile
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.params import RepParams

PROFILES = ("smoke", "quick", "paper")


class Representation(ABC):
    """Base class of every representation plugin.

    Subclasses set `name` (snake_case registry key), `description` (one line), `suffix`
    (the saved file's extension, e.g. ".ply") and a nested frozen dataclass `Params`
    (a `RepParams` subclass).
    """

    name: ClassVar[str]
    description: ClassVar[str]
    suffix: ClassVar[str]
    Params: ClassVar[type[RepParams]] = RepParams

    def __init__(self, params: RepParams | None = None) -> None:
        if params is None:
            params = self.Params()
        if not isinstance(params, self.Params):
            raise TypeError(
                f"{type(self).__name__} takes {self.Params.__qualname__}, got {type(params).__name__}"
            )
        self.params = params

    @abstractmethod
    def build(self, captures: CaptureSet) -> None:
        """Fit from `captures.train_set()` only; the test views are for measuring."""

    @abstractmethod
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the representation to the file `path` (atomically) and return it."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a file written by `save`; never executes code from it."""

    @abstractmethod
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Occupancy probability of world points.

        Args:
            points: (N, 3) float world points, metres.

        Returns:
            (N,) float32 in [0, 1]: 1 occupied, 0 free.
        """

    @classmethod
    def profile_params(cls, profile: str) -> RepParams:
        """Parameters for a named profile.

        Profiles: "smoke" (seconds on a 32x32 fixture: the conformance suite), "quick" (the
        whole `repbench run` in minutes on a 2-core CPU) and "paper" (the paper's protocol).
        The default is `Params()` for all three; override when the defaults are slow.
        """
        if profile not in PROFILES:
            raise InputError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
        return cls.Params()

    def build_info(self) -> dict[str, Any]:
        """JSON-ready facts about the last build that the harness records beside its own
        measurements: e.g. a trained model's final loss and health ("ok", "collapsed",
        "diverged"). Empty by default.
        """
        return {}

    def size(self) -> int:
        """Bytes on disk of what `save` writes: the paper's "memory space".

        The default saves to a temporary file and measures it; override when it is cheaper
        to compute.
        """
        with tempfile.TemporaryDirectory(prefix="repbench-size-") as tmp:
            return self.save(Path(tmp) / f"{self.name}{self.suffix}").stat().st_size


@runtime_checkable
class Renderable(Protocol):
    """A representation that renders images of unseen views."""

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Render one view.

        Returns:
            rgb: (H, W, 3) float32 in [0, 1], the capture's background where empty.
            depth: (H, W) float32 metres along the optical axis, NaN where nothing is hit.
        """
        ...


@runtime_checkable
class HasSurface(Protocol):
    """A representation with a surface that points can be sampled from."""

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """(n, 3) float32 world points on the surface, metres."""
        ...


@runtime_checkable
class Distance(Protocol):
    """A representation that answers "how far is the nearest surface?" (a planner's question).

    The answer is unsigned (>= 0) unless the plugin states it is signed: then positive
    outside the object, negative inside, zero on the surface (a TSDF/ESDF's convention). A
    plugin states which with the class attribute `distance_signed: ClassVar[bool]` (absent:
    unsigned), so a harness can compare against the exact unsigned or signed distance.
    """

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Distance from world points to the map's nearest surface.

        Args:
            points: (N, 3) float world points, metres; validated with `check_points`.

        Returns:
            (N,) float32 metres, finite; >= 0 unless the plugin is signed (see the class doc).

        Raises:
            InputError: `points` is not (N, 3) or not finite; the message names the argument.
        """
        ...


def distance_is_signed(cls_or_obj: type[Representation] | Representation) -> bool:
    """Whether a plugin's `distance` is signed (its `distance_signed` attribute; default False)."""
    return bool(getattr(cls_or_obj, "distance_signed", False))


def check_points(points: NDArray[np.floating], what: str = "points") -> NDArray[np.float64]:
    """Validate a query array at the API boundary and return it as (N, 3) float64.

    Raises:
        InputError: not (N, 3), or not finite; the message names `what`.
    """
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {arr.shape}")
    arr = arr.astype(np.float64, copy=False)
    if not np.isfinite(arr).all():
        raise InputError(f"{what} contains NaN or infinite values")
    return arr


def capabilities(cls_or_obj: type[Representation] | Representation) -> list[str]:
    """The optional capabilities a representation offers: "render", "surface_points", "distance"."""
    names = ("render", "surface_points", "distance")
    return [name for name in names if callable(getattr(cls_or_obj, name, None))]
