"""One validation layer for the documents repbench reads: parse once, check against a schema.

Every JSON document a reader takes from a file goes through `parse_json` (pydantic-core's jiter
parser) and then `validate` against a declared pydantic model. Together they refuse, with an
`InputError` naming the file, the JSON path of the field and the value, the kinds of value that
hand-written `isinstance` checks each missed in a different place:

- integers of more than 4300 digits (Python's int-string limit): jiter refuses them at parse;
- nesting deeper than `MAX_DEPTH`: jiter's recursion limit, never a RecursionError;
- huge or absurd numbers (`10**400`, `1e400`, `1e-300` for a focal length): the bounded number
  types below (`finite`, `count`) state the range a field may take;
- paths with NUL bytes, of absurd length, or not strings (`RelPath`); that a path stays inside
  its folder is checked where it is resolved (`repbench.datasets.formats.resolve_inside`);
- a value of the wrong type (a list where a path goes, `"32"` for a width): models are strict,
  so nothing is coerced.

Why pydantic (v2) rather than msgspec: its errors carry the location of the field as a path
(`frames`, 3, `fl_x`), which is what the message must name; its JSON parser bounds nesting and
integer size; it is already installed with Ray; and plugins (which import `repbench.core`
only) validate their map metadata with the same types.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictFloat, StrictInt, ValidationError
from pydantic_core import from_json

from repbench.core.errors import InputError

#: nesting depth at which parsing stops (jiter's own limit, which no repbench file comes near)
MAX_DEPTH = 200
#: longest path string a document may hold (Linux's PATH_MAX)
MAX_PATH_CHARS = 4096
#: longest free-text string (names, descriptions) a document may hold
MAX_TEXT_CHARS = 10_000

M = TypeVar("M", bound=BaseModel)


class Document(BaseModel):
    """Base of every schema: strict types (nothing coerced), unknown fields kept but unchecked
    (nerfstudio and other tools add their own), and no field named like a pydantic method
    shadowed by accident."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True, protected_namespaces=())


def _no_nul(text: str) -> str:
    if "\x00" in text:
        raise ValueError("contains a NUL byte")
    return text


def finite(
    ge: float | None = None, le: float | None = None, *, gt: float | None = None, lt: float | None = None
) -> Any:
    """A finite number (int or float, not bool) within the given bounds, as a float.

    Usage: `fl_x: Annotated[float, finite(gt=0, le=1e7)]`.
    """
    return Field(ge=ge, le=le, gt=gt, lt=lt, allow_inf_nan=False)


def count(ge: int = 0, le: int = 2**31 - 1) -> Any:
    """An integer (not bool, not a float like 3.0) within [ge, le]."""
    return Field(ge=ge, le=le)


#: a path string: 1 to `MAX_PATH_CHARS` characters, no NUL byte
RelPath = Annotated[str, Field(min_length=1, max_length=MAX_PATH_CHARS), AfterValidator(_no_nul)]
#: a free-text string of at most `MAX_TEXT_CHARS` characters
Text = Annotated[str, Field(max_length=MAX_TEXT_CHARS), AfterValidator(_no_nul)]
#: a number that JSON writes as either 3 or 3.0 (a strict float field takes both)
Number = StrictFloat | StrictInt


def parse_json(data: bytes | str, source: object) -> Any:
    """The JSON document in `data`; `source` (a path, usually) names it in errors.

    Raises:
        InputError: not JSON, nested deeper than `MAX_DEPTH`, or an integer of more than
            4300 digits.
    """
    try:
        return from_json(data, allow_inf_nan=True)
    except ValueError as exc:
        raise InputError(f"{source}: not valid JSON ({exc})") from None


def json_path(loc: Sequence[int | str]) -> str:
    """A pydantic error location as a JSON path: ("frames", 3, "fl_x") -> "frames[3].fl_x"."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(the document)"


def _shown(value: Any) -> str:
    """A short, safe rendering of a bad value for a message (huge ints and strings cut)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        return f"an integer of about {int(math.log10(abs(value))) + 1} digits"
    if isinstance(value, list | dict) and len(value) > 8:
        return f"a {type(value).__name__} of {len(value)} items"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def problems(exc: ValidationError) -> list[str]:
    """One line per field of a `ValidationError`: "frames[3].fl_x: <why> (got <value>)"."""
    lines = []
    for err in exc.errors(include_url=False):
        why = err["msg"][0].lower() + err["msg"][1:]
        got = f" (got {_shown(err['input'])})" if err["type"] != "missing" else ""
        lines.append(f"{json_path(err['loc'])}: {why}{got}")
    return lines


def validate(model: type[M], doc: Any, source: object, *, error: type[InputError] = InputError) -> M:
    """`doc` checked against `model`; `source` names the file in the error.

    Raises:
        `error` (an `InputError`): naming the file, the JSON path of the first field at fault,
            why, and the value (further faults, if any, are counted).
    """
    try:
        return model.model_validate(doc, strict=True)
    except ValidationError as exc:
        lines = problems(exc)
        more = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
        raise error(f"{source}: {lines[0]}{more}") from None
    except RecursionError:  # a Python object nested deeper than the interpreter's stack
        raise error(f"{source}: nested too deeply to read") from None


def read_document(
    data: bytes | str, model: type[M], source: object, *, error: type[InputError] = InputError
) -> M:
    """`parse_json` then `validate`: the one way a JSON document of a known shape is read."""
    try:
        doc = parse_json(data, source)
    except InputError as exc:
        raise error(str(exc)) from None
    return validate(model, doc, source, error=error)
