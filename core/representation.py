"""The `Representation` contract every plugin implements.

A representation is built from a capture set's train split, saved in its own open format,
loaded back without executing code, sized in bytes on disk, and queried for occupancy.
`Representation` is generic over its parameters, so a plugin's `self.params` is typed:

    @dataclass(frozen=True)
    class MyMapParams(RepParams):
        resolution: int = param(64, "Cells along the longest side.", ge=1)

    class MyMap(Representation[MyMapParams]):
        Params = MyMapParams                       # for `repbench list` and `--set`
        profiles = {"smoke": {"resolution": 16}}   # overrides per profile
        rate_distortion = RateDistortion("resolution", (16, 32, 64, 128))

Optional capabilities are protocols, found with `isinstance`: `Renderable` (image metrics),
`HasSurface` (geometric metrics), `Distance` (the planner's "how far is the nearest
obstacle?"); `HasStats` and `HasQueryReference` serve benchmarks and tests. What the registry
checks when a plugin is added (`contract_problems`) is what the conformance suite checks
statically, with the same messages.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
import typing
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, Self, TypeVar, cast, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.incremental import Incremental
from repbench.core.params import RepParams, declaration_problems
from repbench.core.resources import Resources

PROFILES = ("smoke", "quick", "paper")

#: a representation's parameters type
P = TypeVar("P", bound=RepParams)
#: parameter overrides per profile, `{"smoke": {"resolution": 32}}`
Profiles = Mapping[str, Mapping[str, Any]]

_SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")
_SUFFIX = re.compile(r"^\.[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class RateDistortion:
    """A plugin's preset for `repbench sweep --rate-distortion`.

    One resolution-like parameter and the values it takes, coarse to fine, so that size
    against quality can be drawn for every plugin on one figure.

    Attributes:
        param: a field of the plugin's `Params`.
        values: the field's values, each valid for `Params` (checked when the plugin is added).
    """

    param: str
    values: tuple[Any, ...]

    def __post_init__(self) -> None:
        # a list is accepted and stored as a tuple: the preset is a frozen class attribute
        object.__setattr__(self, "values", tuple(self.values))
        if not self.param:
            raise ValueError("RateDistortion.param must name a parameter")
        if not self.values:
            raise ValueError(f"RateDistortion({self.param!r}) has no values")

    def grid(self) -> dict[str, list[Any]]:
        """The preset as a sweep grid, `{param: [values]}`."""
        return {self.param: list(self.values)}


class Representation(ABC, Generic[P]):
    """Base class of every representation plugin, generic over its parameters `P`.

    Subclasses set, as class attributes:
        name: snake_case registry key.
        description: one line for `repbench list`.
        suffix: the saved file's extension, e.g. ".ply".
        Params: the frozen `RepParams` dataclass `P` (inferred from `Representation[P]` when
            the class does not set it; `repbench list` and `--set` read it).
        profiles: optional parameter overrides per profile (see `profile_params`).
        rate_distortion: optional `RateDistortion` preset.
        distance_signed: whether `distance` (the `Distance` protocol) is signed.
        resources: what one build needs (`Resources`: CPUs, can use a GPU, memory estimate);
            the Ray executor reserves it per run.
        expected_cpu_s: optional measured cost of one run per profile, `{"quick": 600.0}`:
            total CPU seconds (all threads, the build plus the run's evaluation: the 1M-point
            query, renders, surface points, distance) on the default capture. A run's time
            limit counts CPU seconds per thread (`resources.build_cpus`); without `--timeout`
            it is the larger of the profile's default and 3x this cost per thread, so an
            honest declared cost fits in a third of its limit.
        incremental_tolerance: for a plugin with the `Incremental` capability, the largest
            difference in `query` between integrating the train frames one by one and `build`
            (0.0: the same map); None where the online map is a different map by design
            (online training with a fixed step budget per frame), said in the class doc.

    A plugin that cannot work on some captures (silhouette carving inside a room) overrides
    the classmethod `not_applicable(captures) -> str | None` with the reason.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    suffix: ClassVar[str]
    Params: ClassVar[type[RepParams]] = RepParams
    #: {"smoke" | "quick" | "paper": {field: value}}; a profile not named uses the defaults
    profiles: ClassVar[Profiles] = {}
    #: the `repbench sweep --rate-distortion` preset; None: the plugin is not in that sweep
    rate_distortion: ClassVar[RateDistortion | None] = None
    #: `distance` is signed (positive outside, negative inside) rather than unsigned
    distance_signed: ClassVar[bool] = False
    #: CPUs, GPU use and a memory estimate of one build (the Ray executor's task resources)
    resources: ClassVar[Resources] = Resources()
    #: {"smoke" | "quick" | "paper": total CPU seconds of one run, measured}; raises the time limit
    expected_cpu_s: ClassVar[Mapping[str, float]] = {}
    #: max |query(online) - query(build)| the conformance suite allows; None: not compared
    incremental_tolerance: ClassVar[float | None] = 0.0

    params: P

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        declared = params_argument(cls)
        if declared is not None and "Params" not in cls.__dict__:
            cls.Params = declared

    def __init__(self, params: P | None = None) -> None:
        if params is None:
            params = cast(P, self.Params())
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
    def profile_params(cls, profile: str) -> P:
        """Parameters for a named profile: `Params(**profiles[profile])`.

        Profiles: "smoke" (seconds on the conformance suite's tiny fixture, 32 pixels wide and
        24 high), "quick" (the whole `repbench run` in minutes on a 2-core CPU) and "paper" (the
        paper's protocol).
        A profile the class's `profiles` does not name uses the defaults.

        Raises:
            InputError: an unknown profile name.
            ParamError: the profile sets a field `Params` does not have, or a bad value.
        """
        if profile not in PROFILES:
            raise InputError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
        overrides = dict(cls.profiles.get(profile, {}))
        fields = {f.name for f in dataclasses.fields(cls.Params)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ParamError(f"{_label(cls)}.profiles[{profile!r}]: unknown parameter {unknown[0]!r}")
        return cast(P, cls.Params(**overrides))

    @classmethod
    def not_applicable(cls, captures: CaptureSet) -> str | None:
        """Why this representation cannot be built from `captures`, or None when it can.

        The harness asks before building (with the train split, what `build` would get): a
        reason gives the run a row with status "not_applicable" and that reason (reports
        print "not applicable: <reason>"), nothing is built, and the row is neither a failure
        nor a number. Say it plainly and name what is missing, e.g. "silhouette carving needs
        cameras outside the scene: 12 of 12 train cameras are inside its bounds". The rule
        must be scale-free (a 5 cm object and a 3 m room alike). Default: always applicable.
        Overrides must be cheap (no build) and must not raise for a capture they can read.
        """
        del captures  # the default applies to every capture set
        return None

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


def params_argument(cls: type) -> type[RepParams] | None:
    """The `P` of `class X(Representation[P])` written in `cls`'s own bases, or None."""
    for base in cls.__dict__.get("__orig_bases__", ()):
        origin = typing.get_origin(base)
        if isinstance(origin, type) and issubclass(origin, Representation):
            args = typing.get_args(base)
            if args and isinstance(args[0], type) and issubclass(args[0], RepParams):
                return args[0]
    return None


@runtime_checkable
class Renderable(Protocol):
    """A representation that renders images of unseen views (the image metrics).

    Two rules the conformance suite checks: pixels where the map holds nothing show the
    capture's background colour (keep `captures.background` from `build` and store it in the
    file), and a loaded map renders exactly what the built one rendered.
    """

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Render one view.

        Returns:
            rgb: (H, W, 3) float32 in [0, 1], the capture's background where empty.
            depth: (H, W) float32 metres along the optical axis, NaN where nothing is hit.
        """
        ...


@runtime_checkable
class HasSurface(Protocol):
    """A representation with a surface that points can be sampled from (geometric metrics)."""

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """(n, 3) float32 world points on the surface, metres; the same points on every call."""
        ...


@runtime_checkable
class Distance(Protocol):
    """A representation that answers "how far is the nearest surface?" (a planner's question).

    The answer is unsigned (>= 0) unless the plugin states it is signed: then positive
    outside the object, negative inside, zero on the surface (a TSDF/ESDF's convention). A
    plugin states which with the class attribute `distance_signed: ClassVar[bool]` (default
    False), so a harness can compare against the exact unsigned or signed distance.
    """

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Distance from world points to the map's nearest surface.

        Args:
            points: (N, 3) float world points, metres; validated with `check_points`.

        Returns:
            (N,) float32 metres, finite; >= 0 unless the plugin is signed (see the class doc).
            An empty map (an `Incremental` one before its first frame) answers +inf: no
            obstacle is known.

        Raises:
            InputError: `points` is not (N, 3) or not finite; the message names the argument.
        """
        ...


@runtime_checkable
class HasStats(Protocol):
    """A representation that reports counts of what it built (cells, leaves, blocks), which the
    benchmarks record in pytest-benchmark's `extra_info`."""

    def stats(self) -> dict[str, Any]:
        """JSON-ready scalars (or short lists) describing the built map, e.g. {"leaves": 5210}."""
        ...


@runtime_checkable
class HasQueryReference(Protocol):
    """A representation whose fast `query` keeps a plain reference implementation beside it;
    tests and benchmarks compare the two."""

    def query_reference(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """What `query` answers, computed the plain way: (N, 3) world points to (N,) float32."""
        ...


#: the optional capabilities the harness measures, by the name `repbench list` shows
CAPABILITIES: dict[str, type] = {
    "render": Renderable,
    "surface_points": HasSurface,
    "distance": Distance,
    "online": Incremental,
}


def distance_is_signed(cls_or_obj: type[Representation[Any]] | Representation[Any]) -> bool:
    """Whether a plugin's `distance` is signed (its `distance_signed` class attribute)."""
    return bool(cls_or_obj.distance_signed)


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


def capabilities(cls_or_obj: type[Representation[Any]] | Representation[Any]) -> list[str]:
    """The optional capabilities a representation offers: "render", "surface_points", "distance"."""
    return [name for name, proto in CAPABILITIES.items() if isinstance(cls_or_obj, proto)]


# ----------------------------------------------------------------------------- the static contract
def contract_problems(cls: object) -> list[str]:
    """What is wrong with a representation class before anything is built, one message each.

    `Registry.add` refuses a class with problems, and the conformance suite's `test_metadata`
    asserts there are none, so both say the same thing: name snake_case, description one line,
    suffix a file extension, `Params` a frozen `RepParams` dataclass with a doc line per field,
    bounds on every int and float field and defaults within them (and the `P` of
    `Representation[P]`), profiles and the rate-distortion preset valid for `Params`, every
    abstract method implemented.
    """
    if not (isinstance(cls, type) and issubclass(cls, Representation)):
        return [f"{cls!r} is not a Representation subclass"]
    problems = _identity_problems(cls)
    params_problems = _params_problems(cls)
    problems += params_problems
    if not params_problems:  # profiles and presets are checked against a sound Params
        problems += _profile_problems(cls) + _preset_problems(cls)
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        problems.append(f"{_label(cls)} does not implement {', '.join(missing)}")
    return problems


def _label(cls: type) -> str:
    """A class's qualified name without the `<locals>` of a class defined in a function."""
    return cls.__qualname__.rpartition("<locals>.")[2]


def _identity_problems(cls: type[Representation[Any]]) -> list[str]:
    q, out = _label(cls), []
    name = getattr(cls, "name", None)
    if not (isinstance(name, str) and _SNAKE.match(name)):
        out.append(f"{q}.name {name!r} must be snake_case (e.g. 'my_map')")
    description = getattr(cls, "description", None)
    if not (isinstance(description, str) and description.strip() and "\n" not in description):
        out.append(f"{q}.description must be one non-empty line")
    suffix = getattr(cls, "suffix", None)
    if not (isinstance(suffix, str) and _SUFFIX.match(suffix)):
        out.append(f"{q}.suffix {suffix!r} must start with '.' (a file extension, e.g. '.ply')")
    if not isinstance(cls.distance_signed, bool):
        out.append(f"{q}.distance_signed must be a bool, got {cls.distance_signed!r}")
    return out


def _params_problems(cls: type[Representation[Any]]) -> list[str]:
    q, params = _label(cls), cls.Params
    if not (isinstance(params, type) and issubclass(params, RepParams)):
        return [f"{q}.Params must subclass RepParams"]
    # a subclass without @dataclass inherits RepParams' (empty) fields and would drop its own
    own = "__dataclass_fields__" in params.__dict__
    if not (own and getattr(params, "__dataclass_params__").frozen):  # noqa: B009 (typeshed lacks it)
        return [f"{q}.Params ({_label(params)}) must be a @dataclass(frozen=True)"]
    declared = _declared_params(cls)
    if declared is not None and declared is not params:
        return [f"{q}.Params is {_label(params)} but the class is Representation[{_label(declared)}]"]
    undocumented = [
        f"{q}.Params.{info.name} has no doc line (declare it with param(default, 'doc'))"
        for info in params.describe()
        if not info.doc
    ]
    # unbounded numbers and defaults outside their own bounds, each said once: a bad default
    # would otherwise fail every profile and every rate-distortion value that uses it
    return undocumented + declaration_problems(params, f"{q}.Params")


def _declared_params(cls: type[Representation[Any]]) -> type[RepParams] | None:
    """The nearest `P` of `Representation[P]` along the class's bases."""
    for klass in cls.__mro__:
        declared = params_argument(klass)
        if declared is not None:
            return declared
    return None


def _profile_problems(cls: type[Representation[Any]]) -> list[str]:
    q, out = _label(cls), []
    unknown = sorted(set(cls.profiles) - set(PROFILES))
    if unknown:
        out.append(f"{q}.profiles: unknown profile {unknown[0]!r}; choose from {', '.join(PROFILES)}")
    for profile in PROFILES:
        try:
            made = cls.profile_params(profile)
        except (InputError, TypeError) as exc:
            out.append(f"{q}.profiles[{profile!r}]: {exc}")
            continue
        if not isinstance(made, cls.Params):
            out.append(f"{q}.profile_params({profile!r}) must return {_label(cls.Params)}")
    return out


def _preset_problems(cls: type[Representation[Any]]) -> list[str]:
    q, preset = _label(cls), cls.rate_distortion
    out = []
    if "rate_distortion_grid" in dir(cls):
        out.append(
            f"{q}.rate_distortion_grid is not read: declare rate_distortion = RateDistortion(param, values)"
        )
    if preset is None:
        return out
    if not isinstance(preset, RateDistortion):
        return [*out, f"{q}.rate_distortion must be a RateDistortion or None, got {preset!r}"]
    if preset.param not in {f.name for f in dataclasses.fields(cls.Params)}:
        return [
            *out,
            f"{q}.rate_distortion: {preset.param!r} is not a parameter of {_label(cls.Params)}",
        ]
    for value in preset.values:
        try:
            cls.Params(**{preset.param: value})
        except ParamError as exc:
            out.append(f"{q}.rate_distortion: {exc}")
    return out
