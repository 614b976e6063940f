"""Suite files: a declared list of cases (a capture recipe, the plugins, the profile, seeds) in TOML.

A suite file (the packaged ones are `bench/suites/<name>.toml`; docs/suite.md shows the format)::

    name = "smoke"                    # default: the file's stem
    description = "two tiny cases"
    seeds = 1                         # seeds per case (a case may set its own)
    profile = "smoke"                 # the plugins' base params (a case may set its own)
    plugins = ["point_cloud", "tsdf"] # or "all"; a case may set its own
    [budget]                          # the neural maps' equal budget: set on every plugin
    iterations = 20                   # whose Params has the field, on every case
    [measure]                         # MeasureOptions fields (query_points, surface_points, ...)
    query_points = 20000
    [defaults]                        # capture fields every case starts from
    views = 12
    size = [32, 24]
    [[case]]
    name = "duck"                     # lower case, digits, "-" and "_": a folder name
    object = "duck_vhacd.urdf"        # or scene = "tabletop"; then path, views, size, fov,
    path = "hemisphere"               # noise, radius, ... as `repbench capture` takes them

A case's capture keys are `CaptureOptions` fields or `repbench capture`'s option names for
them (`fov`, `elevation`, `wrist_tilt`, `frame_rate`, `extrapolation_turn`), `size` (N,
[W, H] or "WxH") and `noise` (a `--noise` text). The case's `seed` is not a key: seed s of a
case sets the capture's seed (its camera jitter, split and sensor-noise draw,
`CaptureOptions.seed`) and every plugin's `seed` parameter to s, and nothing else.

Everything is checked when the file is read, before anything runs or is written: TOML syntax
(the message names the file, line and column), unknown keys, the capture options (an unknown
object or scene, through `pybullet_capture.check_capture_options`), the plugins and their
params at every seed, and the case names.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from repbench.bench.run import plugin_params
from repbench.core.errors import InputError, ParamError
from repbench.core.registry import Registry
from repbench.core.representation import PROFILES
from repbench.datasets.pybullet_capture import CaptureOptions, check_capture_options
from repbench.datasets.scenes import load_scene
from repbench.datasets.sensor_noise import parse_noise

SUITE_SUFFIX = ".toml"
MAX_SEEDS = 100
_TOP_KEYS = frozenset(
    {"name", "description", "seeds", "profile", "plugins", "budget", "measure", "defaults", "case"}
)
_CASE_KEYS = frozenset({"name", "plugins", "profile", "seeds"})
# `repbench capture`'s option names for CaptureOptions fields
_ALIASES = {
    "fov": "fov_deg",
    "elevation": "orbit_elevation_deg",
    "wrist_tilt": "wrist_tilt_deg",
    "frame_rate": "frame_rate_hz",
    "extrapolation_turn": "extrapolation_turn_deg",
}
# the capture fields a suite leaves to itself: the seed is the suite's
_NOT_CAPTURE_KEYS = frozenset({"seed", "noise", "width", "height"})
_MEASURE_KEYS = (
    "query_points",
    "surface_points",
    "gt_points",
    "saved_renders",
    "fscore_fraction",
    "distance_points",
)
_CASE_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
# a sweep compares quality across settings; 100k points time the query well enough (as sweep)
DEFAULT_QUERY_POINTS = 100_000


@dataclass(frozen=True)
class SuiteCase:
    """One case of a suite: a capture recipe and the plugins built on it, at `seeds` seeds.

    Attributes:
        name: the case's name (a folder name).
        capture: the capture options at seed 0 (`options(seed)` for another).
        noise: the `noise` text as written ("none" when not given).
        plugins: the plugin names, in the order given ("all": the registry's order).
        profile: the plugins' base params.
        seeds: how many seeds (0 .. seeds-1) the case runs.
    """

    name: str
    capture: CaptureOptions
    noise: str
    plugins: tuple[str, ...]
    profile: str
    seeds: int

    def options(self, seed: int) -> CaptureOptions:
        """The capture options of seed `seed`: only the capture's seed differs."""
        return dataclasses.replace(self.capture, seed=seed)

    def description(self) -> str:
        """The recipe in words: "duck_vhacd.urdf, hemisphere, 48 views 120x90, fov 50"."""
        c = self.capture
        subject = f"scene {c.scene}" if c.scene is not None else c.object
        path = c.path or (load_scene(c.scene).default_path if c.scene is not None else None)
        words = [
            subject,
            path or "hemisphere",
            f"{c.views} views {c.width}x{c.height}",
            f"fov {c.fov_deg:g}",
        ]
        if c.noise is not None:
            words.append(f"noise {self.noise}")
        return ", ".join(words)


@dataclass(frozen=True)
class SuiteSpec:
    """A suite read from its file (`load_suite`).

    Attributes:
        name: the suite's name.
        file: the file as given (a path, or the packaged name).
        description: one line.
        budget: {param: value} set on every plugin whose Params has the field.
        measure: MeasureOptions fields.
        cases: the cases to run (`select` may filter them).
        all_cases: every case of the file (the folder's settings key covers them all, so a
            filtered run and the whole suite share a folder).
    """

    name: str
    file: str
    description: str
    budget: dict[str, Any]
    measure: dict[str, Any]
    cases: tuple[SuiteCase, ...]
    all_cases: tuple[SuiteCase, ...]

    def select(self, names: Sequence[str] | None = None, seeds: int | None = None) -> SuiteSpec:
        """The suite with only the cases `names` (None: all) and every case at `seeds` seeds.

        Raises:
            InputError: an unknown case name, or seeds < 1.
        """
        cases = list(self.cases)
        if names:
            known = {c.name: c for c in self.cases}
            unknown = [n for n in names if n not in known]
            if unknown:
                raise InputError(
                    f"--cases: unknown case {unknown[0]!r} in {self.file}; cases: {', '.join(known)}"
                )
            cases = [known[n] for n in dict.fromkeys(names)]
        if seeds is not None:
            _check_seeds(seeds, "--seeds")
            cases = [dataclasses.replace(c, seeds=seeds) for c in cases]
        return dataclasses.replace(self, cases=tuple(cases))

    def budget_text(self, registry: Registry) -> str:
        """The budget in words: "iterations=300 on gaussian_splats, hash_nerf, tiny_nerf"."""
        if not self.budget:
            return "none (each plugin at its profile's params)"
        names = sorted({p for c in self.all_cases for p in c.plugins})
        parts = []
        for key, value in self.budget.items():
            on = [n for n in names if key in _param_names(registry.get(n))]
            parts.append(f"{key}={value} on {', '.join(on)}")
        return "; ".join(parts) + ", the same on every case"


def packaged_suites() -> list[str]:
    """The names of the suites shipped in the package (`bench/suites/*.toml`)."""
    folder = resources.files("repbench.bench") / "suites"
    return sorted(p.name[: -len(SUITE_SUFFIX)] for p in folder.iterdir() if p.name.endswith(SUITE_SUFFIX))


def read_suite_text(name_or_file: str) -> tuple[str, str]:
    """(label, TOML text) of a packaged suite name or a suite file path.

    Raises:
        InputError: neither a packaged suite nor a readable file.
    """
    path = Path(name_or_file)
    if path.suffix == SUITE_SUFFIX or path.exists() or "/" in name_or_file:
        try:
            return str(path), path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(
                f"{path}: cannot read the suite file ({getattr(exc, 'strerror', None) or exc})"
            ) from None
    if name_or_file not in packaged_suites():
        raise InputError(
            f"{name_or_file!r}: no such suite file, and no packaged suite of that name "
            f"(packaged: {', '.join(packaged_suites())})"
        )
    text = (resources.files("repbench.bench") / "suites" / f"{name_or_file}{SUITE_SUFFIX}").read_text("utf-8")
    return name_or_file, text


def load_suite(name_or_file: str, registry: Registry) -> SuiteSpec:
    """Read and check a suite (a packaged name or a file path).

    Raises:
        InputError / ParamError: a TOML syntax error (file, line, column), an unknown key, a
            bad capture option, an unknown object, scene or plugin, a case without a plugin,
            a duplicated case name, seeds < 1: the message names the file and the case.
    """
    label, text = read_suite_text(name_or_file)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{label}: TOML syntax error: {exc}") from None
    _check_keys(doc, _TOP_KEYS, label, "the suite")
    top = _Top.of(doc, label)
    raw_cases = doc.get("case")
    if not isinstance(raw_cases, list) or not raw_cases:
        raise InputError(f"{label}: no cases (add [[case]] tables)")
    cases: list[SuiteCase] = []
    for index, raw in enumerate(raw_cases, 1):
        case = _case(raw, index, top, label, registry)
        if case.name in {c.name for c in cases}:
            raise InputError(
                f"{label}: case {case.name!r} is declared twice (case {index}); give each a name of its own"
            )
        cases.append(case)
    budget = _table(doc, "budget", label)
    spec = SuiteSpec(
        name=_text(doc.get("name", Path(label).stem), label, "name"),
        file=label,
        description=_text(doc.get("description", ""), label, "description"),
        budget=budget,
        measure=_measure(_table(doc, "measure", label), label),
        cases=tuple(cases),
        all_cases=tuple(cases),
    )
    _check_budget(spec, registry)
    return spec


@dataclass(frozen=True)
class _Top:
    """The suite-wide defaults a case starts from."""

    seeds: int
    profile: str
    plugins: Any
    capture: dict[str, Any]

    @classmethod
    def of(cls, doc: Mapping[str, Any], label: str) -> _Top:
        seeds = doc.get("seeds", 1)
        _check_seeds(seeds, f"{label}: seeds")
        profile = _profile(doc.get("profile", "quick"), f"{label}: profile")
        return cls(seeds, profile, doc.get("plugins"), _table(doc, "defaults", label))


def _case(raw: Any, index: int, top: _Top, label: str, registry: Registry) -> SuiteCase:
    """One [[case]] table, checked (`load_suite`)."""
    if not isinstance(raw, dict):
        raise InputError(f"{label}: case {index} is not a table")
    name = raw.get("name")
    if not isinstance(name, str) or not _CASE_NAME.match(name):
        raise InputError(
            f"{label}: case {index}: name {name!r} must be lower-case letters, digits, '-' or '_' "
            "(at most 64; it names the case's folder)"
        )
    where = f"{label}: case {name!r}"
    seeds = raw.get("seeds", top.seeds)
    _check_seeds(seeds, f"{where}: seeds")
    profile = _profile(raw.get("profile", top.profile), f"{where}: profile")
    recipe = {**top.capture, **{k: v for k, v in raw.items() if k not in _CASE_KEYS}}
    capture, noise = capture_of(recipe, where)
    plugins = _plugins(raw.get("plugins", top.plugins), where, registry)
    case = SuiteCase(name, capture, noise, plugins, profile, seeds)
    for plugin in plugins:
        for seed in sorted({0, seeds - 1}):
            try:
                case_params(case, registry.get(plugin), {}, seed)
            except ParamError as exc:
                raise ParamError(f"{where}: {exc}") from None
    return case


def capture_of(recipe: Mapping[str, Any], where: str) -> tuple[CaptureOptions, str]:
    """The `CaptureOptions` (seed 0) and the noise text of a case's capture keys, checked as
    `repbench capture` checks them (`check_capture_options`: an unknown object or scene too).

    Raises:
        InputError: an unknown key, a value of the wrong type, or what the capture refuses.
    """
    fields = {f.name: f for f in dataclasses.fields(CaptureOptions)}
    allowed = sorted((set(fields) - _NOT_CAPTURE_KEYS) | set(_ALIASES) | {"size", "noise"})
    values: dict[str, Any] = {}
    for key, value in recipe.items():
        name = _ALIASES.get(key, key)
        if key == "size":
            values["width"], values["height"] = _size(value, where)
            continue
        if key == "noise" or name not in fields or name in _NOT_CAPTURE_KEYS:
            if key != "noise":
                raise InputError(f"{where}: unknown key {key!r}; known: {', '.join(allowed)}")
            continue
        if name in values:
            raise InputError(f"{where}: {key!r} given twice (as {name} and its alias)")
        values[name] = _typed(value, str(fields[name].type), f"{where}: {key}")
    noise = recipe.get("noise", "none")
    if not isinstance(noise, str):
        raise InputError(f'{where}: noise must be a text such as "kinect" or "none", got {noise!r}')
    try:
        opts = CaptureOptions(**values, noise=parse_noise(noise))
        check_capture_options(opts)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return opts, noise


def case_params(case: SuiteCase, cls: Any, budget: Mapping[str, Any], seed: int) -> Any:
    """The params of plugin `cls` on `case` at seed `seed`: its profile's, the suite's budget
    where its Params has the field, and `seed` as its seed parameter when it has one.

    Raises:
        ParamError: a budget value or seed its Params refuse (named).
    """
    names = _param_names(cls)
    overrides = {k: _param_text(v) for k, v in budget.items() if k in names}
    if "seed" in names:
        overrides["seed"] = str(seed)
    return plugin_params(cls, case.profile, overrides)


def _param_names(cls: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(cls.Params)}


def _param_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _check_budget(spec: SuiteSpec, registry: Registry) -> None:
    """Every budget key must be a parameter of some plugin of the suite, with a value every
    such plugin takes on every case."""
    for key in spec.budget:
        takers = [(c, p) for c in spec.all_cases for p in c.plugins if key in _param_names(registry.get(p))]
        if not takers:
            raise InputError(f"{spec.file}: budget.{key}: no plugin of this suite has a parameter {key!r}")
        for case, plugin in takers:
            try:
                case_params(case, registry.get(plugin), spec.budget, 0)
            except ParamError as exc:
                raise ParamError(f"{spec.file}: budget on case {case.name!r}: {exc}") from None


def _plugins(value: Any, where: str, registry: Registry) -> tuple[str, ...]:
    if value == "all":
        names = registry.names()
    elif isinstance(value, list) and all(isinstance(v, str) for v in value):
        names = list(dict.fromkeys(value))
    else:
        raise InputError(f'{where}: plugins must be a list of plugin names or "all", got {value!r}')
    if not names:
        raise InputError(f'{where}: no plugin (give plugins = ["point_cloud", ...] or "all")')
    for n in names:
        try:
            registry.get(n)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
    return tuple(names)


def _size(value: Any, where: str) -> tuple[int, int]:
    """(width, height) of `size`: N, [W, H] or "WxH"."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value, value
    if (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        return value[0], value[1]
    if isinstance(value, str):
        w, sep, h = value.lower().partition("x")
        if sep and w.strip().isdecimal() and h.strip().isdecimal():
            return int(w), int(h)
    raise InputError(f'{where}: size {value!r}: expected N, [W, H] or "WxH" pixels')


def _typed(value: Any, annotation: str, where: str) -> Any:
    """`value` checked against a CaptureOptions field's annotation (bool, int, float, str)."""
    if value is None:
        raise InputError(f"{where}: no value")
    kinds: list[type] = []
    if "bool" in annotation:
        kinds.append(bool)
    if "int" in annotation:
        kinds.append(int)
    if "float" in annotation:
        kinds += [int, float]
    if "str" in annotation:
        kinds.append(str)
    ok = isinstance(value, tuple(kinds)) and (bool in kinds or not isinstance(value, bool))
    if not ok:
        raise InputError(f"{where}: {value!r} is not a {' or '.join(sorted({k.__name__ for k in kinds}))}")
    return float(value) if "float" in annotation and not isinstance(value, bool) else value


def _measure(table: Mapping[str, Any], label: str) -> dict[str, Any]:
    out: dict[str, Any] = {"query_points": DEFAULT_QUERY_POINTS}
    for key, value in table.items():
        if key not in _MEASURE_KEYS:
            raise InputError(f"{label}: measure.{key}: unknown; known: {', '.join(_MEASURE_KEYS)}")
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not number or value <= 0 or (key != "fscore_fraction" and not isinstance(value, int)):
            raise InputError(
                f"{label}: measure.{key} = {value!r}: must be a positive {'number' if key == 'fscore_fraction' else 'integer'}"
            )
        out[key] = value
    return out


def _check_seeds(value: Any, where: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SEEDS:
        raise InputError(f"{where} = {value!r}: must be an integer in 1..{MAX_SEEDS}")


def _profile(value: Any, where: str) -> str:
    if value not in PROFILES:
        raise InputError(f"{where} = {value!r}: choose one of {', '.join(PROFILES)}")
    return str(value)


def _table(doc: Mapping[str, Any], key: str, label: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise InputError(f"{label}: {key} must be a table ([{key}])")
    return dict(value)


def _text(value: Any, label: str, key: str) -> str:
    if not isinstance(value, str):
        raise InputError(f"{label}: {key} must be a text, got {value!r}")
    return value


def _check_keys(doc: Mapping[str, Any], known: frozenset[str], label: str, what: str) -> None:
    unknown = sorted(set(doc) - known)
    if unknown:
        raise InputError(f"{label}: unknown key {unknown[0]!r} in {what}; known: {', '.join(sorted(known))}")
