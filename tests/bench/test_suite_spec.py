"""Suite files: the packaged suites, the format, the seeds' meaning and every refusal of bad input."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from repbench.bench.sweeps import suite_spec as SS
from repbench.core.errors import InputError, ParamError
from repbench.core.registry import Registry, load_registry

ROOT = Path(__file__).resolve().parents[2]

HEAD = """
name = "mine"
seeds = 2
profile = "smoke"
plugins = ["point_cloud", "tiny_nerf"]
[budget]
iterations = 7
[defaults]
views = 6
size = [24, 16]
"""


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_registry()


def write(tmp_path: Path, body: str, head: str = HEAD) -> Path:
    path = tmp_path / "mine.toml"
    path.write_text(head + body)
    return path


# ----------------------------------------------------------------------------- packaged
def test_the_packaged_suites_are_in_the_wheel_and_parse(registry: Registry) -> None:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "suites/*.toml" in data["repbench.bench"]
    on_disk = sorted(p.stem for p in (ROOT / "bench" / "suites").glob("*.toml"))
    assert SS.packaged_suites() == on_disk and {"smoke", "standard"} <= set(on_disk)
    for name in on_disk:
        spec = SS.load_suite(name, registry)
        assert spec.name == name and spec.cases


def test_standard_runs_every_plugin_on_every_case_at_three_seeds(registry: Registry) -> None:
    spec = SS.load_suite("standard", registry)
    assert all(c.plugins == tuple(registry.names()) and c.seeds == 3 for c in spec.cases)
    scenes = {(c.capture.scene, c.capture.path) for c in spec.cases if c.capture.scene}
    assert scenes == {("tabletop", "wrist"), ("tabletop", "orbit"), ("room", "mobile")}
    paper = next(c for c in spec.cases if c.name == "r2d2-paper").capture
    assert (paper.object, paper.views, paper.width, paper.height, paper.fov_deg) == (
        "r2d2.urdf",
        106,
        100,
        100,
        17.70,
    )
    assert any(c.capture.noise is not None for c in spec.cases)
    # the same training steps for every neural map on every case
    neural = [
        n
        for n in registry.names()
        if "iterations" in {f.name for f in dataclasses.fields(registry.get(n).Params)}
    ]
    for case in spec.cases:
        assert {SS.case_params(case, registry.get(n), spec.budget, 0).iterations for n in neural} == {400}


def test_smoke_has_two_tiny_cases(registry: Registry) -> None:
    spec = SS.load_suite("smoke", registry)
    assert len(spec.cases) == 2
    assert all(c.capture.views * c.capture.width * c.capture.height <= 16 * 32 * 24 for c in spec.cases)


# ----------------------------------------------------------------------------- the format
def test_a_case_takes_capture_options_by_field_or_capture_option_name(
    tmp_path: Path, registry: Registry
) -> None:
    path = write(
        tmp_path,
        """
[[case]]
name = "duck"
object = "duck_vhacd.urdf"
fov = 30
noise = "low"
[[case]]
name = "room"
scene = "room"
path = "mobile"
size = "40x30"
plugins = ["point_cloud"]
seeds = 1
""",
    )
    spec = SS.load_suite(str(path), registry)
    duck, room = spec.cases
    assert (duck.capture.object, duck.capture.fov_deg, duck.capture.views, duck.capture.width) == (
        "duck_vhacd.urdf",
        30.0,
        6,
        24,
    )
    assert duck.capture.noise is not None and duck.noise == "low" and room.capture.noise is None
    assert duck.plugins == ("point_cloud", "tiny_nerf") and duck.seeds == 2
    assert (room.capture.scene, room.capture.width, room.capture.height, room.plugins, room.seeds) == (
        "room",
        40,
        30,
        ("point_cloud",),
        1,
    )
    assert duck.description() == "duck_vhacd.urdf, hemisphere, 6 views 24x16, fov 30, noise low"
    assert spec.file == str(path) and spec.name == "mine"
    assert spec.budget_text(registry) == "iterations=7 on tiny_nerf, the same on every case"


def test_a_seed_sets_the_capture_seed_and_the_plugins_seed_and_nothing_else(
    tmp_path: Path, registry: Registry
) -> None:
    spec = SS.load_suite(
        str(write(tmp_path, '[[case]]\nname = "duck"\nobject = "duck_vhacd.urdf"\n')), registry
    )
    case = spec.cases[0]
    a, b = case.options(0), case.options(1)
    assert {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)} == {"seed"}
    nerf = registry.get("tiny_nerf")
    p0, p1 = (SS.case_params(case, nerf, spec.budget, s) for s in (0, 1))
    assert (p0.seed, p1.seed, p0.iterations) == (0, 1, 7)
    assert {k for k, v in p0.to_dict().items() if p1.to_dict()[k] != v} == {"seed"}
    cloud = registry.get("point_cloud")  # no seed parameter: the same params at every seed
    assert SS.case_params(case, cloud, spec.budget, 0) == SS.case_params(case, cloud, spec.budget, 1)


def test_select_filters_cases_and_overrides_seeds(tmp_path: Path, registry: Registry) -> None:
    body = (
        '[[case]]\nname = "a"\nobject = "duck_vhacd.urdf"\n[[case]]\nname = "b"\nobject = "duck_vhacd.urdf"\n'
    )
    spec = SS.load_suite(str(write(tmp_path, body)), registry)
    picked = spec.select(["b"], 5)
    assert [(c.name, c.seeds) for c in picked.cases] == [("b", 5)] and len(picked.all_cases) == 2
    with pytest.raises(InputError, match=r"unknown case 'c'.*cases: a, b"):
        spec.select(["c"])
    with pytest.raises(InputError, match="--seeds = 0"):
        spec.select(None, 0)


# ----------------------------------------------------------------------------- bad input
BAD = {
    "unknown object": (
        '[[case]]\nname = "x"\nobject = "no_such.urdf"\n',
        InputError,
        r"case 'x': capture option object='no_such.urdf'",
    ),
    "unknown scene": ('[[case]]\nname = "x"\nscene = "castle"\n', InputError, r"case 'x': .*castle"),
    "no plugin": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nplugins = []\n',
        InputError,
        r"case 'x': no plugin",
    ),
    "unknown plugin": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nplugins = ["nope"]\n',
        InputError,
        r"case 'x': unknown plugin 'nope'",
    ),
    "twice": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\n[[case]]\nname = "x"\nobject = "r2d2.urdf"\n',
        InputError,
        r"case 'x' is declared twice \(case 2\)",
    ),
    "seeds 0": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nseeds = 0\n',
        InputError,
        r"case 'x': seeds = 0: must be an integer",
    ),
    "unknown key": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nviews_ = 3\n',
        InputError,
        r"case 'x': unknown key 'views_'",
    ),
    "bad value": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nviews = 0\n',
        InputError,
        r"case 'x': capture option views=0",
    ),
    "wrong type": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nfov = "wide"\n',
        InputError,
        r"case 'x': fov: 'wide' is not a",
    ),
    "bad size": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nsize = [1, 2, 3]\n',
        InputError,
        r"case 'x': size",
    ),
    "bad noise": (
        '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\nnoise = "loud"\n',
        InputError,
        r"case 'x': .*loud",
    ),
    "bad name": (
        '[[case]]\nname = "My Case"\nobject = "duck_vhacd.urdf"\n',
        InputError,
        r"case 1: name 'My Case'",
    ),
    "no cases": ("", InputError, r"no cases"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_suites_are_refused_naming_the_file_and_case(
    name: str, tmp_path: Path, registry: Registry
) -> None:
    body, error, message = BAD[name]
    path = write(tmp_path, body)
    with pytest.raises(error, match=message) as info:
        SS.load_suite(str(path), registry)
    assert str(info.value).startswith(f"{path}: ")


def test_a_syntax_error_names_the_line(tmp_path: Path, registry: Registry) -> None:
    path = write(tmp_path, '[[case]]\nname = "x"\nobject = duck\n')
    line = (HEAD + '[[case]]\nname = "x"\n').count("\n") + 1
    with pytest.raises(InputError, match=rf"^{path}: TOML syntax error: .*line {line}, column \d+"):
        SS.load_suite(str(path), registry)


def test_suite_wide_bad_values_are_refused(tmp_path: Path, registry: Registry) -> None:
    case = '[[case]]\nname = "x"\nobject = "duck_vhacd.urdf"\n'
    for head, message in (
        (HEAD.replace("seeds = 2", "seeds = 0"), r"seeds = 0"),
        (HEAD.replace('profile = "smoke"', 'profile = "fast"'), r"profile = 'fast'"),
        (HEAD.replace("iterations = 7", "iterations = 0"), r"budget on case 'x'.*iterations"),
        (HEAD.replace("iterations = 7", "nope = 1"), r"budget.nope: no plugin"),
        ("colour = 1\n" + HEAD, r"unknown key 'colour' in the suite"),
        (HEAD + "[measure]\nquery_points = -1\n", r"measure.query_points = -1"),
    ):
        with pytest.raises((InputError, ParamError), match=message):
            SS.load_suite(str(write(tmp_path, case, head)), registry)


def test_an_unknown_suite_lists_the_packaged_ones(registry: Registry) -> None:
    with pytest.raises(
        InputError, match=r"'nosuch': no such suite file, and no packaged suite .*smoke, standard"
    ):
        SS.load_suite("nosuch", registry)
    with pytest.raises(InputError, match=r"missing.toml: cannot read the suite file"):
        SS.load_suite("missing.toml", registry)
