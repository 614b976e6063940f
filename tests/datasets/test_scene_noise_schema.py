"""Scene and noise files through the schema layer: each kind of bad value is refused with an
InputError naming the file and the field's path, never a traceback (OverflowError,
RecursionError, ValueError of Python's int-string limit)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from repbench.core.errors import InputError
from repbench.datasets.scenes import load_scene
from repbench.datasets.sensor_noise import parse_noise

SPHERE = '{"shape": "sphere", "radius": 0.1, "position": [0, 0, 0.1]}'


def _deep(n: int) -> str:
    return '{"a": ' * n + "1" + "}" * n


SCENES = [
    (
        "5000-digit integer",
        '{"bodies": [{"shape": "sphere", "radius": %s}]}' % ("3" * 5000),
        r"not valid JSON",
    ),
    (
        "10**400",
        '{"bodies": [{"shape": "sphere", "radius": 1%s}]}' % ("0" * 400),
        r"bodies\[0\]\.radius: .*about 401 digits",
    ),
    (
        "1e400",
        '{"bodies": [{"shape": "sphere", "radius": 1e400}]}',
        r"bodies\[0\]\.radius: input should be a finite number",
    ),
    (
        "a string position",
        '{"bodies": [{"shape": "sphere", "radius": 0.1, "position": "up"}]}',
        r"bodies\[0\]\.position: input should be a valid list",
    ),
    ("NUL in a source", '{"bodies": [{"source": "duck\\u0000.urdf"}]}', r"bodies\[0\]\.source: .*NUL"),
    (
        "a list as a source",
        '{"bodies": [{"source": ["duck.urdf"]}]}',
        r"bodies\[0\]\.source: input should be a valid string",
    ),
    (
        "nesting 900 deep",
        f'{{"name": {_deep(900)}, "bodies": [{SPHERE}]}}',
        r"not valid JSON \(recursion limit",
    ),
    (
        "a boolean scale",
        '{"bodies": [{"shape": "sphere", "radius": 0.1, "scale": true}]}',
        r"bodies\[0\]\.scale: input should be a valid number",
    ),
]


def test_toml_scene_with_a_huge_integer_or_deep_nesting(tmp_path: Path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text('[[bodies]]\nshape = "sphere"\nradius = %s\n' % ("3" * 5000))
    with pytest.raises(InputError, match=r"scene\.toml"):
        load_scene(str(path))
    path.write_text("name = " + "[" * 5000 + "]" * 5000 + '\n[[bodies]]\nshape = "sphere"\nradius = 0.1\n')
    with pytest.raises(InputError, match=r"scene\.toml"):
        load_scene(str(path))


NOISES = [
    (
        "scale 1e400 as an integer",
        '{"preset": "kinect", "scale": 1%s}' % ("0" * 400),
        r"scale: .*about 401 digits",
    ),
    ("5000-digit integer", '{"preset": "kinect", "scale": %s}' % ("9" * 5000), r"not valid JSON"),
    ("a string amplitude", '{"axial_base": "lots"}', r"axial_base: input should be a valid number"),
    ("nesting 900 deep", f'{{"preset": "kinect", "x": {_deep(900)}}}', r"not valid JSON \(recursion limit"),
    ("a list as the preset", '{"preset": ["kinect"]}', r"preset: input should be a valid string"),
]


READERS = {"scene": lambda p: load_scene(str(p)), "noise": lambda p: parse_noise(str(p))}
CASES = [("scene", *c) for c in SCENES] + [("noise", *c) for c in NOISES]


@pytest.mark.parametrize(("reader", "kind", "text", "message"), CASES, ids=[f"{c[0]}: {c[1]}" for c in CASES])
def test_bad_values_are_refused_by_field(
    tmp_path: Path, reader: str, kind: str, text: str, message: str
) -> None:
    path = tmp_path / f"{reader}.json"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        READERS[reader](path)
    assert path.name in str(info.value) and len(str(info.value)) < 500


def test_a_noise_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    path = tmp_path / "noise.json"
    os.mkfifo(path)
    with pytest.raises(InputError, match=r"noise\.json: not a regular file"):
        parse_noise(str(path))


def test_the_committed_noise_levels_still_parse() -> None:
    folder = Path(__file__).parents[2] / "docs" / "noise_levels"
    for path in sorted(folder.glob("*.json")):
        assert json.loads(path.read_text())  # a real file
        parse_noise(str(path))
