"""Typed parameters: defaults, bounds, parsing from the command line, listing."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass
from typing import Literal

import pytest

from repbench.core.errors import ParamError
from repbench.core.params import RepParams, param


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
