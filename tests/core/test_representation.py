"""The generic contract: Params from `Representation[P]`, profiles, presets, protocols, and the
static checks that `Registry.add` and the conformance suite share."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import pytest
from numpy.typing import NDArray

from repbench.core import (
    PROFILES,
    CaptureSet,
    HasQueryReference,
    HasStats,
    InputError,
    ParamError,
    Profiles,
    RateDistortion,
    Registry,
    RepParams,
    Representation,
    capabilities,
    contract_problems,
    distance_is_signed,
    load_registry,
    param,
)
from repbench.core.conformance import ConformanceSuite


@dataclass(frozen=True)
class ToyParams(RepParams):
    cells: int = param(8, "Cells per side.", ge=1, le=64)
    mode: str = param("a", "A mode.", choices=("a", "b"))


class Toy(Representation[ToyParams]):
    """A valid representation that answers 0 everywhere; the bad ones below change one thing."""

    name: ClassVar[str] = "toy"
    description: ClassVar[str] = "A toy map for the contract tests."
    suffix: ClassVar[str] = ".toy"
    profiles: ClassVar[Profiles] = {"smoke": {"cells": 2}, "quick": {"cells": 4, "mode": "b"}}
    rate_distortion = RateDistortion("cells", [2, 4, 8])

    def build(self, captures: CaptureSet) -> None:
        pass

    def save(self, path: str | os.PathLike[str]) -> Path:
        Path(path).write_text(str(self.params.cells))
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        return cls(ToyParams(cells=int(Path(path).read_text())))

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        return np.zeros(len(points), np.float32)


# ----------------------------------------------------------------------------- generic Params
def test_params_come_from_the_generic_argument() -> None:
    assert Toy.Params is ToyParams  # not declared in the class body: inferred
    rep = Toy()
    assert isinstance(rep.params, ToyParams) and rep.params.cells == 8
    assert Toy(ToyParams(cells=3)).params.cells == 3


def test_other_params_are_refused() -> None:
    @dataclass(frozen=True)
    class Other(RepParams):
        x: int = param(1, "X.")

    with pytest.raises(TypeError, match="Toy takes ToyParams, got Other"):
        Toy(Other())  # type: ignore[arg-type]


def test_subclass_inherits_params() -> None:
    class Sub(Toy):
        name: ClassVar[str] = "sub"

    assert Sub.Params is ToyParams and contract_problems(Sub) == []


# ----------------------------------------------------------------------------- profiles
def test_profiles_are_overrides_of_the_defaults() -> None:
    assert Toy.profile_params("smoke") == ToyParams(cells=2)
    assert Toy.profile_params("quick") == ToyParams(cells=4, mode="b")
    assert Toy.profile_params("paper") == ToyParams()  # not named: the defaults


def test_unknown_profile_and_unknown_profile_field() -> None:
    with pytest.raises(InputError, match="unknown profile 'fast'; choose one of smoke, quick, paper"):
        Toy.profile_params("fast")

    class Typo(Toy):
        profiles: ClassVar[Profiles] = {"smoke": {"cels": 2}}

    with pytest.raises(ParamError, match=r"Typo\.profiles\['smoke'\]: unknown parameter 'cels'"):
        Typo.profile_params("smoke")


#: what each built-in plugin's profile_params returned before profiles moved onto the classes
#: (main at 7cc4282): only the differences from the defaults
OLD_PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "point_cloud": {},
    "poisson_mesh": {"smoke": {"depth": 6}},
    "voxel_carving": {"smoke": {"resolution": 32}},
    "octree": {"smoke": {"resolution_fraction": 0.04}},
    "tsdf": {"smoke": {"voxel_fraction": 1 / 24}},
    "tiny_nerf": {
        "smoke": {
            "iterations": 30,
            "rays_per_batch": 64,
            "samples_per_ray": 16,
            "hull_resolution": 24,
            "warmup_steps": 5,
            "log_every": 10,
        },
        # 3000 until the quick profile was sized to its CPU-time limit on the 2-core EPYC
        "quick": {"iterations": 750},
        "paper": {"iterations": 5000},
    },
}

#: bench/sweeps/grid.py's RATE_DISTORTION_GRIDS and tsdf's attribute before the presets moved
OLD_PRESETS: dict[str, dict[str, list[Any]]] = {
    "voxel_carving": {"resolution": [32, 64, 128, 256]},
    "octree": {"resolution_fraction": [0.04, 0.02, 0.01]},
    "poisson_mesh": {"depth": [6, 7, 8, 9]},
    "point_cloud": {"voxel_fraction": [0.02, 0.01, 0.005, 0.0]},
    "tiny_nerf": {"iterations": [500, 1000, 2000, 4000]},
    "tsdf": {"voxel_size": [0.04, 0.02, 0.01, 0.005]},
}


@pytest.mark.parametrize("name", sorted(OLD_PROFILES))
def test_builtin_profiles_and_presets_are_unchanged(name: str) -> None:
    cls = load_registry().get(name)
    for profile in PROFILES:
        assert cls.profile_params(profile) == cls.Params(**OLD_PROFILES[name].get(profile, {})), profile
    assert cls.rate_distortion is not None and cls.rate_distortion.grid() == OLD_PRESETS[name]


# ----------------------------------------------------------------------------- presets
def test_rate_distortion_preset() -> None:
    preset = RateDistortion("cells", [2, 4])
    assert preset.values == (2, 4) and preset.grid() == {"cells": [2, 4]}
    with pytest.raises(ValueError, match="has no values"):
        RateDistortion("cells", ())
    with pytest.raises(ValueError, match="must name a parameter"):
        RateDistortion("", (1,))


# ----------------------------------------------------------------------------- optional protocols
def test_optional_hooks_are_protocols() -> None:
    reg = load_registry()
    assert capabilities(reg.get("tsdf")) == ["render", "surface_points", "distance", "online"]
    assert capabilities(Toy) == [] and not isinstance(Toy(), HasStats)
    for name in ("octree", "voxel_carving", "tsdf"):
        assert issubclass(reg.get(name), HasStats), name
    for name in ("octree", "point_cloud", "poisson_mesh"):
        assert issubclass(reg.get(name), HasQueryReference), name
    assert distance_is_signed(reg.get("tsdf")) and not distance_is_signed(Toy())


# ----------------------------------------------------------------------------- static checks
def _variant(qualname: str, **attrs: Any) -> type[Representation[Any]]:
    """`Toy` with some class attributes changed, named `qualname`."""
    cls = type(qualname, (Toy,), attrs)
    cls.__qualname__ = qualname
    return cls


@dataclass(frozen=True)
class UndocParams(RepParams):
    cells: int = param(8, "", ge=1)


class NotADataclass(RepParams):
    cells: int = param(8, "Cells.")


class Abstract(Representation[ToyParams]):
    name: ClassVar[str] = "abstract"
    description: ClassVar[str] = "No methods."
    suffix: ClassVar[str] = ".x"


BAD: list[tuple[Any, str]] = [
    (int, "<class 'int'> is not a Representation subclass"),
    (_variant("Camel", name="MyMap"), "Camel.name 'MyMap' must be snake_case (e.g. 'my_map')"),
    (_variant("TwoLines", description="one\ntwo"), "TwoLines.description must be one non-empty line"),
    (_variant("Blank", description=" "), "Blank.description must be one non-empty line"),
    (
        _variant("NoDot", suffix="npz"),
        "NoDot.suffix 'npz' must start with '.' (a file extension, e.g. '.ply')",
    ),
    (
        _variant("Slash", suffix="./x"),
        "Slash.suffix './x' must start with '.' (a file extension, e.g. '.ply')",
    ),
    (_variant("Signed", distance_signed=1), "Signed.distance_signed must be a bool, got 1"),
    (_variant("Plain", Params=int), "Plain.Params must subclass RepParams"),
    (
        _variant("Undec", Params=NotADataclass),
        "Undec.Params (NotADataclass) must be a @dataclass(frozen=True)",
    ),
    (
        _variant("Mismatch", Params=UndocParams),
        "Mismatch.Params is UndocParams but the class is Representation[ToyParams]",
    ),
    (
        _variant("Fast", profiles={"fast": {}}),
        "Fast.profiles: unknown profile 'fast'; choose from smoke, quick, paper",
    ),
    (
        _variant("BadProfile", profiles={"smoke": {"cells": 0}}),
        "BadProfile.profiles['smoke']: ToyParams.cells: must be >= 1, got 0",
    ),
    (
        _variant("Typo", profiles={"quick": {"cels": 1}}),
        "Typo.profiles['quick']: Typo.profiles['quick']: unknown parameter 'cels'",
    ),
    (
        _variant("NoField", rate_distortion=RateDistortion("size", (1, 2))),
        "NoField.rate_distortion: 'size' is not a parameter of ToyParams",
    ),
    (
        _variant("OutOfRange", rate_distortion=RateDistortion("cells", (8, 128))),
        "OutOfRange.rate_distortion: ToyParams.cells: must be <= 64, got 128",
    ),
    (
        _variant("Dict", rate_distortion={"cells": [1]}),
        "Dict.rate_distortion must be a RateDistortion or None, got {'cells': [1]}",
    ),
    (
        _variant("Legacy", rate_distortion_grid={"cells": [1]}),
        "Legacy.rate_distortion_grid is not read: declare rate_distortion = RateDistortion(param, values)",
    ),
    (Abstract, "Abstract does not implement build, load, query, save"),
]


def test_the_valid_toy_has_no_problems() -> None:
    assert contract_problems(Toy) == []
    registry = Registry()
    registry.add(Toy)
    assert registry.get("toy") is Toy


@pytest.mark.parametrize(("cls", "message"), BAD, ids=[m.split(" ")[0] for _, m in BAD])
def test_registry_add_and_the_suite_give_the_same_message(cls: Any, message: str) -> None:
    assert message in contract_problems(cls)
    with pytest.raises(TypeError, match=re.escape(message)):
        Registry().add(cls)
    with pytest.raises(AssertionError, match=re.escape(message)):
        ConformanceSuite().test_metadata(cls)


def test_undocumented_field() -> None:
    class Undocumented(Representation[UndocParams]):
        name: ClassVar[str] = "undocumented"
        description: ClassVar[str] = "A field without a doc line."
        suffix: ClassVar[str] = ".x"
        build, save, load, query = Toy.build, Toy.save, Toy.load, Toy.query

    message = "Undocumented.Params.cells has no doc line (declare it with param(default, 'doc'))"
    assert contract_problems(Undocumented) == [message]
    with pytest.raises(TypeError, match=re.escape(message)):
        Registry().add(Undocumented)


def test_every_problem_is_reported_at_once() -> None:
    cls = _variant("Twice", name="Twice", suffix="x")
    assert len(contract_problems(cls)) == 2
    with pytest.raises(TypeError, match=r"must be snake_case .*; Twice\.suffix 'x'"):
        Registry().add(cls)
