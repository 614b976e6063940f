"""Map loaders raise InputError only, for the kinds of value a hand-edited file holds: an ASCII
PLY `uchar` of 999, a mesh of `element face 0`, a 5000-digit integer or 900-deep nesting in a
3DGS PLY's JSON comment."""

from __future__ import annotations

from pathlib import Path

import pytest

from repbench.core.errors import InputError
from repbench.core.registry import load_registry

ASCII_999 = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    "0 0 0 999 0 0\n1 0 0 0 0 0\n0 1 0 0 0 0\n3 0 1 2\n"
)
FACE_0 = (
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
)


@pytest.mark.parametrize("plugin", ["point_cloud", "poisson_mesh"])
def test_an_ascii_uchar_of_999_is_an_input_error(tmp_path: Path, plugin: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_text(ASCII_999)
    with pytest.raises(InputError, match=r"bad\.ply: cannot read PLY"):
        load_registry().get(plugin).load(path)


def test_a_mesh_of_no_faces_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.ply"
    path.write_text(FACE_0)
    with pytest.raises(InputError, match=r"empty\.ply: the mesh has no triangles"):
        load_registry().get("poisson_mesh").load(path)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ('{"iterations": ' + "9" * 5000 + "}", r"number out of range"),
        ("[" * 900 + "]" * 900, r"recursion limit"),
    ],
)
def test_a_3dgs_comment_past_the_parser_s_bounds_is_an_input_error(
    tmp_path: Path, value: str, message: str
) -> None:
    from repbench.plugins._ply import PlyFile
    from repbench.plugins.gaussian_splats import ply as gply

    ply = PlyFile({}, (gply.PARAMS_PREFIX + value,), "map.ply")
    with pytest.raises(InputError, match=rf"map\.ply: malformed params comment: .*{message}"):
        gply._json_comment(ply, gply.PARAMS_PREFIX, dict)
