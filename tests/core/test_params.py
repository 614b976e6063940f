"""Typed parameters: defaults, bounds, parsing from the command line, listing."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass
from typing import Literal

import pytest

from repbench.core.errors import ParamError
from repbench.core.params import RepParams, declaration_problems, param


@dataclass(frozen=True)
class P(RepParams):
    resolution: int = param(128, "Voxels along the longest side.", ge=1, le=1024)
    lr: float = param(5e-4, "Learning rate.", gt=0)
    mode: Literal["fast", "reference"] = param("fast", "Training mode.")
    colour: bool = param(True, "Colour the voxels.")
    name: str = param("a", "A name.", choices=("a", "b"))

    def validate(self) -> None:
        if self.mode == "reference" and self.resolution > 512:
            raise ParamError("P.resolution: reference mode supports at most 512")


def test_defaults_and_frozen() -> None:
    p = P()
    assert (p.resolution, p.lr, p.mode, p.colour) == (128, 5e-4, "fast", True)
    with pytest.raises(FrozenInstanceError):
        p.resolution = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"resolution": 0}, r"P\.resolution: must be >= 1, got 0"),
        ({"resolution": 2000}, r"P\.resolution: must be <= 1024, got 2000"),
        ({"resolution": 1.5}, r"P\.resolution: expected int, got 1.5"),
        ({"resolution": True}, r"P\.resolution: expected int, got True"),
        ({"lr": 0.0}, r"P\.lr: must be > 0, got 0.0"),
        ({"lr": float("nan")}, r"P\.lr: must be finite"),
        ({"mode": "slow"}, r"P\.mode: 'slow' is not one of 'fast', 'reference'"),
        ({"name": "c"}, r"P\.name: 'c' is not one of a, b"),
        ({"mode": "reference", "resolution": 600}, r"at most 512"),
    ],
)
def test_bad_values_name_the_field(kwargs: dict, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        P(**kwargs)


def test_int_is_accepted_for_float() -> None:
    assert P(lr=1).lr == 1


def test_from_strings_parses_by_type() -> None:
    p = P.from_strings({"resolution": "64", "lr": "1e-3", "mode": "reference", "colour": "off"})
    assert (p.resolution, p.lr, p.mode, p.colour) == (64, 1e-3, "reference", False)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"resolutoin": "3"},
            r"unknown parameter 'voxel\.resolutoin'; known: colour, lr, mode, name, resolution",
        ),
        ({"resolution": "lots"}, r"voxel\.resolution: cannot read 'lots' as int"),
        ({"colour": "maybe"}, r"voxel\.colour: cannot read 'maybe' as bool"),
        ({"mode": "slow"}, r"P\.mode: 'slow' is not one of"),
    ],
)
def test_from_strings_errors(values: dict, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        P.from_strings(values, owner="voxel")


def test_describe_lists_fields_in_order() -> None:
    info = P.describe()
    assert [i.name for i in info] == ["resolution", "lr", "mode", "colour", "name"]
    assert info[0].type == "int" and info[0].default == 128 and info[0].constraint == ">= 1, <= 1024"
    assert info[2].type == "fast|reference"
    assert info[4].constraint == "one of a, b"


# ----------------------------------------------------------------------------- declarations
def test_a_sound_declaration_has_no_problems() -> None:
    assert declaration_problems(P, "Voxels.Params") == []


def test_a_number_without_bounds_is_a_problem_naming_the_field() -> None:
    @dataclass(frozen=True)
    class Surfels(RepParams):
        neighbours: int = param(8, "Points averaged per surfel.")
        radius: float = param(0.01, "Surfel radius, metres.")
        levels: int = param(2, "Levels.", choices=(1, 2, 3))  # choices bound it too
        smooth: bool = param(True, "A bool needs no bounds.")

    assert declaration_problems(Surfels, "SurfelMap.Params") == [
        "SurfelMap.Params.neighbours: an int parameter needs bounds, e.g. param(8, ..., ge=...) "
        "(any of ge, gt, le, lt), so that a value the plugin cannot take fails with a message "
        "naming the field, not inside the build",
        "SurfelMap.Params.radius: a float parameter needs bounds, e.g. param(0.01, ..., ge=...) "
        "(any of ge, gt, le, lt), so that a value the plugin cannot take fails with a message "
        "naming the field, not inside the build",
    ]


def test_a_default_outside_its_own_declaration_is_named_once() -> None:
    @dataclass(frozen=True)
    class Bad(RepParams):
        neighbours: int = param(0, "Points averaged per surfel.", ge=1)
        lr: float = param(2.0, "Learning rate.", gt=0, le=1)
        count: int = param(1.5, "Count.", ge=0)  # type: ignore[assignment]
        kind: str = param("disc", "Kind.", choices=("ellipse", "square"))

    assert declaration_problems(Bad, "SurfelMap.Params") == [
        "SurfelMap.Params.neighbours: the default 0 is outside its own bounds (must be >= 1)",
        "SurfelMap.Params.lr: the default 2.0 is outside its own bounds (must be <= 1)",
        "SurfelMap.Params.count: the default 1.5 does not fit its type (expected int, got 1.5)",
        "SurfelMap.Params.kind: the default 'disc' is not among its choices (one of ellipse, square)",
    ]


def test_defaults_that_fail_validate_are_a_problem() -> None:
    @dataclass(frozen=True)
    class Cross(RepParams):
        lo: int = param(5, "Low.", ge=0)
        hi: int = param(1, "High.", ge=0)

        def validate(self) -> None:
            if self.lo > self.hi:
                raise ParamError(f"Cross.lo: must not exceed hi ({self.hi}), got {self.lo}")

    assert declaration_problems(Cross, "M.Params") == [
        "M.Params: the defaults fail validate(): Cross.lo: must not exceed hi (1), got 5"
    ]


def test_check_messages_are_unchanged_by_the_shared_rules() -> None:
    # the bound and choice rules serve both the value checks and the declaration checks
    with pytest.raises(ParamError, match=r"^P\.resolution: must be >= 1, got 0$"):
        P(resolution=0)
    with pytest.raises(ParamError, match=r"^P\.name: 'c' is not one of a, b$"):
        P(name="c")
