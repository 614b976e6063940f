"""Typed, documented, validated build parameters.

A plugin's `Params` is a frozen dataclass whose fields are declared with `param(...)`, which
records a one-line doc and optional bounds. Values are checked in `__post_init__`, so a bad
value fails when the parameters are made, with a message naming the field:

    @dataclass(frozen=True)
    class Params(RepParams):
        resolution: int = param(128, "Voxels along the longest side of the bounds.", ge=1)
"""

from __future__ import annotations

import dataclasses
import math
import operator
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

from repbench.core.errors import ParamError

_SCALARS = (bool, int, float, str)


def param(
    default: Any,
    doc: str,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
) -> Any:
    """A dataclass field with a doc line and bounds, for `RepParams` subclasses.

    Args:
        default: the default value (a bool, int, float or str).
        doc: one line shown by `repbench list`.
        ge, gt, le, lt: inclusive/exclusive numeric bounds.
        choices: the allowed values, for str fields.
    """
    meta = {"doc": doc, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices}
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class ParamInfo:
    """What `repbench list` shows of one parameter."""

    name: str
    type: str
    default: Any
    doc: str
    constraint: str


@dataclass(frozen=True)
class RepParams:
    """Base of every plugin's `Params`; validates each field on construction."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _check_type(type(self).__qualname__, f.name, hints[f.name], value)
            _check_bounds(type(self).__qualname__, f, value)
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; raise `ParamError` naming the field. Override when needed."""

    @classmethod
    def describe(cls) -> list[ParamInfo]:
        """The documented fields, in declaration order."""
        hints = typing.get_type_hints(cls)
        out = []
        for f in dataclasses.fields(cls):
            out.append(
                ParamInfo(
                    name=f.name,
                    type=_type_name(hints[f.name]),
                    default=f.default,
                    doc=str(f.metadata.get("doc", "")),
                    constraint=_constraint_text(f),
                )
            )
        return out

    @classmethod
    def from_strings(cls, values: Mapping[str, str], *, owner: str = "") -> Self:
        """Build from `{"field": "text"}` as given on the command line (`--set p.field=v`).

        Raises:
            ParamError: an unknown field (the known ones are listed) or an unparsable value.
        """
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        prefix = f"{owner}." if owner else ""
        kwargs: dict[str, Any] = {}
        for key, text in values.items():
            if key not in names:
                known = ", ".join(sorted(names)) or "(none)"
                raise ParamError(f"unknown parameter '{prefix}{key}'; known: {known}")
            kwargs[key] = _parse(f"{prefix}{key}", hints[key], text)
        return cls(**kwargs)

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return dataclasses.asdict(self)


def _type_name(tp: Any) -> str:
    args = typing.get_args(tp)
    if typing.get_origin(tp) is typing.Literal:
        return "|".join(str(a) for a in args)
    return getattr(tp, "__name__", str(tp))


def _constraint_text(f: dataclasses.Field[Any]) -> str:
    m = f.metadata
    parts = []
    for key, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if m.get(key) is not None:
            parts.append(f"{sym} {m[key]}")
    if m.get("choices"):
        parts.append("one of " + ", ".join(map(str, m["choices"])))
    return ", ".join(parts)


def _check_type(owner: str, name: str, tp: Any, value: Any) -> None:
    if typing.get_origin(tp) is typing.Literal:
        if value not in typing.get_args(tp):
            allowed = ", ".join(map(repr, typing.get_args(tp)))
            raise ParamError(f"{owner}.{name}: {value!r} is not one of {allowed}")
        return
    if tp not in _SCALARS:
        return
    ok = isinstance(value, tp) and not (tp is int and isinstance(value, bool))
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        ok = True  # an int where a float is wanted is fine (lr=1)
    if not ok:
        raise ParamError(f"{owner}.{name}: expected {tp.__name__}, got {value!r}")
    if tp is float and not math.isfinite(float(value)):
        raise ParamError(f"{owner}.{name}: must be finite, got {value!r}")


def _check_bounds(owner: str, f: dataclasses.Field[Any], value: Any) -> None:
    m = f.metadata
    checks = (
        ("ge", operator.ge, ">="),
        ("gt", operator.gt, ">"),
        ("le", operator.le, "<="),
        ("lt", operator.lt, "<"),
    )
    for key, ok, sym in checks:
        bound = m.get(key)
        if bound is not None and not ok(value, bound):
            raise ParamError(f"{owner}.{f.name}: must be {sym} {bound}, got {value!r}")
    choices = m.get("choices")
    if choices and value not in choices:
        raise ParamError(f"{owner}.{f.name}: {value!r} is not one of {', '.join(map(str, choices))}")


def _parse(name: str, tp: Any, text: str) -> Any:
    if typing.get_origin(tp) is typing.Literal:
        for arg in typing.get_args(tp):
            if str(arg) == text:
                return arg
        return text  # rejected with the allowed values by _check_type
    try:
        if tp is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if tp is int:
            return int(text)
        if tp is float:
            return float(text)
    except ValueError:
        raise ParamError(f"{name}: cannot read {text!r} as {_type_name(tp)}") from None
    return text
