"""The NeRFs' safetensors metadata goes through declared schemas: a corrupted, huge or deeply
nested entry is an InputError naming the file and the field, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from neural_files import rewrite

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins.hash_nerf.plugin import HashNeRFMap
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

PLUGINS = {"hash_nerf": HashNeRFMap, "tiny_nerf": TinyNeRFMap}


@pytest.fixture(scope="module")
def saved(sphere_captures: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for name, cls in PLUGINS.items():
        rep = cls(cls.profile_params("smoke").replace(iterations=2))
        rep.build(sphere_captures)
        out[name] = rep.save(tmp_path_factory.mktemp(name) / "map.safetensors")
    return out


def _put(key: str, text: str) -> Any:
    return lambda m: m.update({key: text})


def _scene(name: str, value: Any) -> Any:
    def edit(m: dict[str, str]) -> None:
        d = json.loads(m["scene"])
        d[name] = value
        m["scene"] = json.dumps(d)

    return edit


def _scene_text(old: str, new: str) -> Any:
    return lambda m: m.update(scene=m["scene"].replace(old, new, 1))


def _camera(name: str, value: Any) -> Any:
    def edit(m: dict[str, str]) -> None:
        cams = json.loads(m["cameras"])
        cams[0][name] = value
        m["cameras"] = json.dumps(cams)

    return edit


DIGITS = "7" * 5000  # past Python's 4300-digit int-string limit
CASES = [
    (_put("scene", "[" * 1000 + "]" * 1000), "metadata scene"),
    (_put("history", '{"step": [' + DIGITS + "]}"), "metadata history"),
    (_put("params", '{"iterations": ' + DIGITS + "}"), "metadata params"),
    (_put("params", "[1, 2]"), "metadata params: must be a JSON object"),
    (_put("cameras", '{"a": 1}'), "cameras: input should be a valid list"),
    (_put("cameras", "not json"), "metadata cameras: not valid JSON"),
    (_put("history", '{"loss": "x"}'), r"history: loss"),
    (_put("history", '{"loss": [' + ",".join(["0.1"] * 10) + '], "psnr": ["x"]}'), "history: psnr"),
    (_camera("fx", -1.0), r"cameras\[0\]\.fx"),
    (_camera("c2w", [[1, 0, 0]]), r"cameras\[0\]\.c2w"),
    (_scene("background", [2.0, 0, 0]), r"scene: background\[0\]"),
    (_scene("near", True), "scene: near"),
    (_scene_text('"lo": [', '"lo": [1e400, '), r"scene: lo"),
    (_scene("lo", [0.0, 0.0, "x"]), r"scene: lo\[2\]"),
    (lambda m: m.pop("scene"), "no 'scene' entry"),
    (lambda m: m.pop("cameras"), "no 'cameras' entry"),
    (lambda m: m.pop("history"), "no 'history' entry"),
]


@pytest.mark.parametrize("name", PLUGINS)
@pytest.mark.parametrize(("edit", "match"), CASES)
def test_bad_metadata_names_file_and_field(
    saved: dict[str, Path], tmp_path: Path, name: str, edit: Any, match: str
) -> None:
    bad = rewrite(saved[name], tmp_path / "bad.safetensors", edit)
    with pytest.raises(InputError, match=match) as err:
        PLUGINS[name].load(bad)
    assert str(err.value).startswith("bad.safetensors: ")
    assert "cannot read" not in str(err.value)  # the schema's message, not the catch-all's


@pytest.mark.parametrize(
    ("edit", "match"),
    [(_put("stream", '{"frames": -1}'), "stream: frames"), (_put("stream", "{}"), "stream: frames")],
)
def test_hash_nerf_stream_entry_is_checked(
    saved: dict[str, Path], tmp_path: Path, edit: Any, match: str
) -> None:
    bad = rewrite(saved["hash_nerf"], tmp_path / "bad.safetensors", edit)
    with pytest.raises(InputError, match=match):
        HashNeRFMap.load(bad)


@pytest.mark.parametrize("name", PLUGINS)
def test_the_schema_takes_what_save_writes(saved: dict[str, Path], tmp_path: Path, name: str) -> None:
    rep = PLUGINS[name].load(saved[name])
    again = PLUGINS[name].load(rep.save(tmp_path / "again.safetensors"))
    assert again.params == rep.params and again.history.to_dict().keys() == rep.history.to_dict().keys()
