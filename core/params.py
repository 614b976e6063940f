"""Typed, documented, validated build parameters.

A plugin's `Params` is a frozen dataclass whose fields are declared with `param(...)`, which
records a one-line doc and bounds. Values are checked in `__post_init__`, so a bad value fails
when the parameters are made, with a message naming the field. An int or float field must
declare bounds (`declaration_problems`, which the registry applies), so that `--set k=0` fails
here rather than deep inside a build:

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
        default: the default value (a bool, int, float or str); it must satisfy the bounds.
        doc: one line shown by `repbench list`.
        ge, gt, le, lt: inclusive/exclusive numeric bounds; an int or float field needs at
            least one of them (or `choices`).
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


def _type_problem(tp: Any, value: Any) -> str | None:
    """Why `value` does not fit the field type `tp` ("expected int, got 'x'"), or None."""
    if typing.get_origin(tp) is typing.Literal:
        if value not in typing.get_args(tp):
            allowed = ", ".join(map(repr, typing.get_args(tp)))
            return f"{value!r} is not one of {allowed}"
        return None
    if tp not in _SCALARS:
        return None
    ok = isinstance(value, tp) and not (tp is int and isinstance(value, bool))
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        ok = True  # an int where a float is wanted is fine (lr=1)
    if not ok:
        return f"expected {tp.__name__}, got {value!r}"
    if tp is float and not math.isfinite(float(value)):
        return f"must be finite, got {value!r}"
    return None


_BOUNDS = (
    ("ge", operator.ge, ">="),
    ("gt", operator.gt, ">"),
    ("le", operator.le, "<="),
    ("lt", operator.lt, "<"),
)


def _broken_bound(f: dataclasses.Field[Any], value: Any) -> str | None:
    """The numeric bound of the field that `value` breaks ("must be >= 1"), or None."""
    for key, ok, sym in _BOUNDS:
        bound = f.metadata.get(key)
        if bound is not None and not ok(value, bound):
            return f"must be {sym} {bound}"
    return None


def _broken_choice(f: dataclasses.Field[Any], value: Any) -> str | None:
    """The allowed values ("one of a, b") when `value` is not among the field's choices, or None."""
    choices = f.metadata.get("choices")
    if choices and value not in choices:
        return f"one of {', '.join(map(str, choices))}"
    return None


def _check_type(owner: str, name: str, tp: Any, value: Any) -> None:
    problem = _type_problem(tp, value)
    if problem:
        raise ParamError(f"{owner}.{name}: {problem}")


def _check_bounds(owner: str, f: dataclasses.Field[Any], value: Any) -> None:
    rule = _broken_bound(f, value)
    if rule:
        raise ParamError(f"{owner}.{f.name}: {rule}, got {value!r}")
    allowed = _broken_choice(f, value)
    if allowed:
        raise ParamError(f"{owner}.{f.name}: {value!r} is not {allowed}")


def _default_problem(tp: Any, f: dataclasses.Field[Any]) -> str | None:
    """How the field's default breaks its own declaration ("is outside its own bounds (must be
    >= 1)"), or None."""
    wrong_type = _type_problem(tp, f.default)
    if wrong_type:
        return f"does not fit its type ({wrong_type})"
    rule = _broken_bound(f, f.default)
    if rule:
        return f"is outside its own bounds ({rule})"
    allowed = _broken_choice(f, f.default)
    return f"is not among its choices ({allowed})" if allowed else None


def declaration_problems(cls: type[RepParams], owner: str) -> list[str]:
    """What is wrong with how `cls` declares its fields, one message each, `owner` first.

    An int or float field without any of ge, gt, le, lt or choices (a value the plugin cannot
    take, such as `neighbours=0`, would reach the build), and a default that breaks its own
    type or bounds (named once, here, rather than by every profile that uses it). When every
    field is sound, the defaults must also pass `validate()`.

    Args:
        cls: a `RepParams` dataclass.
        owner: how messages name it, e.g. "SurfelMap.Params".
    """
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        bounded = any(f.metadata.get(key) is not None for key, _, _ in _BOUNDS) or f.metadata.get("choices")
        if tp in (int, float) and not bounded:
            article = "an" if tp is int else "a"
            out.append(
                f"{owner}.{f.name}: {article} {tp.__name__} parameter needs bounds, e.g. "
                f"param({f.default!r}, ..., ge=...) (any of ge, gt, le, lt), so that a value the "
                "plugin cannot take fails with a message naming the field, not inside the build"
            )
        if f.default is dataclasses.MISSING:
            out.append(f"{owner}.{f.name} has no default")
            continue
        problem = _default_problem(tp, f)
        if problem:
            out.append(f"{owner}.{f.name}: the default {f.default!r} {problem}")
    if not out:
        try:
            cls()
        except ParamError as exc:
            out.append(f"{owner}: the defaults fail validate(): {exc}")
    return out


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
