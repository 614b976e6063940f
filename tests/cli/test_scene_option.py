"""`--scene` beside `--object` on `repbench run` and `repbench sweep`: one or the other, cached."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.cli.options import resolve_captures
from repbench.datasets.formats import load_captures

SCENE = {"kind": "tabletop", "bodies": [{"shape": "box", "size": [0.2, 0.1, 0.1], "rest_on": "ground"}]}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--scene", "tabletop", "--object", "r2d2.urdf"], "give one of them"),
        (["run", "--scene", "nowhere.json"], "scene file 'nowhere.json': no such file"),
        (["run", "--scene", "tabletop", "--captures", "somewhere"], "give --captures or --object/--scene"),
        (
            ["sweep", "voxel_carving", "--grid", "resolution=8", "--scene", "attic"],
            "scene 'attic': not a preset",
        ),
    ],
)
def test_bad_scene_options_exit_2_and_write_nothing(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "out"
    res = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_scene_reaches_the_cached_capture(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import repbench.datasets.pybullet_capture as pc

    monkeypatch.setenv("REPBENCH_CACHE", str(tmp_path / "cache"))
    real = pc.generate_captures
    seen: list[Any] = []

    def small(
        opts: Any, *args: Any, **kwargs: Any
    ) -> Any:  # the cache renders 106 views of 100 x 100; 2 of 16 x 16 here
        seen.append(opts)
        return real(replace(opts, views=2, width=16, height=16, gt_samples=200, gt_grid=4), *args, **kwargs)

    monkeypatch.setattr(pc, "generate_captures", small)
    path = tmp_path / "box.json"
    path.write_text(json.dumps(SCENE))
    folder = resolve_captures(None, f"scene:{path}")
    assert [o.scene for o in seen] == [str(path)]
    assert folder.name.startswith("box-")
    assert load_captures(folder).metadata["scene"]["name"] == "box"
    assert resolve_captures(None, f"scene:{path}") == folder and len(seen) == 1  # cached
