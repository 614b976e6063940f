"""Scenes: presets and scene files render deterministically, with an exact union ground truth."""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.geometry import unproject_views
from repbench.datasets.cache import capture_key
from repbench.datasets.formats import load_captures, save_captures
from repbench.datasets.pybullet_capture import (
    INSIDE_NEAR_FRACTION,
    CaptureOptions,
    generate_captures,
    place_scene,
    sphere_near_far,
)
from repbench.datasets.scenes import load_scene, rpy_quaternion, scene_names

TINY = CaptureOptions(views=4, width=32, height=32, gt_samples=2000, gt_grid=16)


def _write(tmp_path: Path, doc: dict[str, Any], name: str = "scene.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def _files(folder: Path) -> dict[Path, bytes]:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _mesh_distance(cs: CaptureSet, points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    gt = cs.ground_truth
    assert gt is not None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(gt.vertices.astype(np.float32)), o3d.core.Tensor(gt.faces.astype(np.uint32))
    )
    return np.asarray(scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy())


def _mask_agreement(cs: CaptureSet) -> float:
    """Share of the pixels masked or hit by a pixel-centre ray into the ground truth that are both."""
    import open3d as o3d

    gt = cs.ground_truth
    assert gt is not None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(gt.vertices.astype(np.float32)), o3d.core.Tensor(gt.faces.astype(np.uint32))
    )
    both = either = 0
    for i, cam in enumerate(cs.cameras):
        o, d = cam.rays()
        rays = o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
        hit = np.isfinite(scene.cast_rays(rays)["t_hit"].numpy()).reshape(cam.height, cam.width)
        both += int((hit & cs.mask[i]).sum())
        either += int((hit | cs.mask[i]).sum())
    return both / either


@pytest.fixture(scope="module")
def tabletop() -> CaptureSet:
    """The tabletop preset, 16 views of 32 x 32."""
    return generate_captures(replace(TINY, scene="tabletop", views=16))


@pytest.mark.parametrize("name", ["tabletop", "room"])
def test_preset_renders_the_same_bytes_twice(tmp_path: Path, name: str) -> None:
    opts = replace(TINY, scene=name)
    a = _files(save_captures(generate_captures(opts), tmp_path / "a"))
    b = _files(save_captures(generate_captures(opts), tmp_path / "b"))
    assert len(a) > 10 and a == b
    md = load_captures(tmp_path / "a").metadata
    assert md["scene"]["name"] == name and md["options"]["scene"] == name
    assert md["scene"]["kind"] == name and len(md["scene"]["bodies"]) > 5


def test_r2d2_preset_is_the_default_object_capture(tmp_path: Path) -> None:
    plain = _files(save_captures(generate_captures(TINY), tmp_path / "object"))
    preset = _files(save_captures(generate_captures(replace(TINY, scene="r2d2")), tmp_path / "scene"))
    assert plain == preset
    assert capture_key(replace(TINY, scene="r2d2")) == capture_key(TINY)
    assert "scene" not in json.loads(plain[Path("transforms.json")])["repbench"]["metadata"]["options"]


def test_cli_scene_r2d2_equals_object_r2d2(tmp_path: Path) -> None:
    args = ["--views", "3", "--size", "16"]
    for out, how in (("obj", ["--object", "r2d2.urdf"]), ("scene", ["--scene", "r2d2"])):
        res = CliRunner().invoke(main, ["capture", str(tmp_path / out), *how, *args])
        assert res.exit_code == 0, res.output
    assert _files(tmp_path / "obj") == _files(tmp_path / "scene")


def test_two_sphere_file_ground_truth_holds_each_body(tmp_path: Path) -> None:
    centres, radii = np.array([[-0.3, 0.1, 0.0], [0.35, -0.1, 0.0]]), np.array([0.2, 0.1])
    doc = {
        "name": "two spheres",
        "kind": "tabletop",
        "bodies": [
            {"shape": "sphere", "radius": float(r), "position": c.tolist(), "rest_on": "ground"}
            for c, r in zip(centres, radii, strict=True)
        ],
    }
    path = _write(tmp_path, doc)
    cs = generate_captures(replace(TINY, scene=str(path), gt_samples=4000))
    centres[:, 2] = radii  # resting on the ground: each centre one radius up
    gt = cs.ground_truth
    assert gt is not None
    d = np.linalg.norm(gt.surface_points[:, None] - centres[None], axis=-1) - radii  # (M, 2)
    which = np.abs(d).argmin(1)
    # the icosphere's facets lie within r (1 - cos(edge angle)) of the true sphere, ~1e-3 r
    assert (np.abs(d[np.arange(len(d)), which]) < 2e-3 * radii[which]).all()
    share = np.bincount(which, minlength=2) / len(which)
    np.testing.assert_allclose(share, radii**2 / (radii**2).sum(), atol=0.03)  # area-weighted
    inside = gt.occupancy.sum() * gt.occupancy_voxel**3
    assert inside == pytest.approx(4 / 3 * math.pi * (radii**3).sum(), rel=0.25)
    assert _mask_agreement(cs) > 0.9, "the mask is every body's pixels (edges differ at 32 x 32)"
    md = cs.metadata["scene"]
    assert md["name"] == "two spheres" and md["file"] == str(path)
    assert md["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    np.testing.assert_allclose([b["position"] for b in md["bodies"]], centres, atol=1e-3)


def test_tabletop_depth_lands_on_the_ground_truth_mesh(tabletop: CaptureSet) -> None:
    pts = unproject_views(tabletop)
    dist = _mesh_distance(tabletop, pts.points)
    cam = tabletop.cameras[0]
    footprint = float(np.nanmedian(tabletop.depth)) / cam.fx  # metres one pixel covers
    assert np.median(dist) < 0.05 * footprint, (np.median(dist), footprint)
    assert dist.mean() < 0.2 * footprint, (dist.mean(), footprint)
    assert np.array_equal(np.isfinite(tabletop.depth), tabletop.mask)
    assert _mask_agreement(tabletop) > 0.95
    gt = tabletop.ground_truth
    assert gt is not None and gt.visible_points is not None
    assert 0.3 < len(gt.visible_points) / len(gt.surface_points) < 0.95, "the table hides its underside"


def test_tabletop_ground_is_not_masked_and_hides_nothing(tabletop: CaptureSet) -> None:
    bare = generate_captures(
        replace(TINY, scene="tabletop", views=16, ground=False, gt_samples=100, gt_grid=4)
    )
    assert np.array_equal(bare.mask, tabletop.mask), "the plane is never in the mask"
    assert (tabletop.rgb[~tabletop.mask] != 255).any(axis=-1).mean() > 0.5, "the plane shows"
    assert (bare.rgb[~bare.mask] == 255).all()
    assert not tabletop.metadata["scene"].get("default_path")


def test_tabletop_objects_rest_on_the_table_apart(tmp_path: Path) -> None:
    import pybullet as p

    from repbench.datasets.ground_truth import body_parts, parts_mesh

    scene = load_scene("tabletop")
    client = p.connect(p.DIRECT)
    try:
        ids, _, _ = place_scene(client, scene, tmp_path)
        boxes = [parts_mesh(body_parts(client, i)).bounds for i in ids]
    finally:
        p.disconnect(physicsClientId=client)
    table, objects = boxes[0], boxes[1:]
    assert abs(table[0][2]) < 1e-9, "the table stands on the ground"
    for name, (lo, hi) in zip([b.name for b in scene.bodies[1:]], objects, strict=True):
        assert abs(lo[2] - table[1][2]) < 1e-9, name
        assert (lo[:2] > table[0][:2]).all() and (hi[:2] < table[1][:2]).all(), f"{name} is on the top"
    for i, (lo_a, hi_a) in enumerate(objects):
        for lo_b, hi_b in objects[i + 1 :]:
            assert ((hi_a < lo_b) | (hi_b < lo_a)).any(), "two objects' boxes overlap"


def test_room_is_its_own_floor_and_walls(tmp_path: Path) -> None:
    cs = generate_captures(replace(TINY, scene="room"))
    md = cs.metadata["scene"]
    assert md["kind"] == "room" and md["default_path"] == "mobile" and md["ground"] is False
    assert cs.metadata["visibility"]["ground_occludes"] is False
    assert (cs.rgb[~cs.mask] == 255).all(), "no ground plane: only sky off the bodies"
    gt = cs.ground_truth
    assert gt is not None
    assert gt.vertices[:, 2].min() == pytest.approx(-0.05), "the floor slab is ground truth"
    assert np.array_equal(np.isfinite(cs.depth), cs.mask)


def test_cameras_inside_the_room_have_a_near_plane_close_to_them() -> None:
    """A radius inside the room's bounding sphere: near is tiny, far spans the room."""
    cs = generate_captures(
        replace(
            TINY, scene="room", path="hemisphere", radius=1.0, min_elevation_deg=-10, max_elevation_deg=20
        )
    )
    gt = cs.ground_truth
    assert gt is not None
    lo, hi = gt.vertices.min(0), gt.vertices.max(0)
    r_bs = float(np.linalg.norm(gt.vertices - (lo + hi) / 2, axis=1).max())
    assert cs.near == pytest.approx(INSIDE_NEAR_FRACTION * r_bs)
    assert cs.far == pytest.approx(1.0 + r_bs)
    z = cs.depth[cs.mask]
    assert cs.mask.mean() > 0.99, "from inside, the walls fill every view"
    assert cs.near < z.min() and z.max() < cs.far
    with pytest.raises(InputError, match="inside the object's bounding sphere"):
        generate_captures(replace(TINY, scene="tabletop", radius=0.3))


def test_toml_scene_with_rpy_and_a_file_beside_it(tmp_path: Path) -> None:
    import trimesh

    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=(0.4, 0.2, 0.1)).export(tmp_path / "meshes" / "brick.ply")
    path = tmp_path / "scene.toml"
    path.write_text(
        'name = "bricks"\nkind = "tabletop"\n'
        '[[bodies]]\nsource = "meshes/brick.ply"\nrest_on = "ground"\n'
        '[[bodies]]\nsource = "meshes/brick.ply"\nposition = [0.0, 0.0, 0.0]\nrpy_deg = [0, 0, 90]\n'
        'rest_on = "brick_0"\ncolor = [0.2, 0.3, 0.9, 1.0]\n'
    )
    cs = generate_captures(replace(TINY, scene=str(path)))
    gt = cs.ground_truth
    assert gt is not None
    lo, hi = gt.vertices.min(0), gt.vertices.max(0)
    # the second brick is turned a quarter about z and stacked on the first
    np.testing.assert_allclose(hi - lo, [0.4, 0.4, 0.2], atol=1e-9)
    assert [b["name"] for b in cs.metadata["scene"]["bodies"]] == ["brick_0", "brick_1"]


def test_rpy_matches_pybullet() -> None:
    import pybullet as p

    for rpy in ([0.1, -0.7, 2.5], [math.pi / 2, 0, 0], [0.3, 1.2, -3.0]):
        np.testing.assert_allclose(rpy_quaternion(*rpy), p.getQuaternionFromEuler(rpy), atol=1e-12)


def test_scene_file_checksum_is_in_the_cache_key(tmp_path: Path) -> None:
    doc = {"bodies": [{"shape": "box", "size": [0.1, 0.1, 0.1], "rest_on": "ground"}]}
    path = _write(tmp_path, doc)
    key = capture_key(replace(TINY, scene=str(path)))
    doc["bodies"][0]["size"] = [0.2, 0.1, 0.1]
    _write(tmp_path, doc)
    assert capture_key(replace(TINY, scene=str(path))) != key
    assert capture_key(replace(TINY, scene="tabletop")) != capture_key(TINY)


def test_presets_are_listed() -> None:
    assert scene_names() == ("r2d2", "tabletop", "room")
    for name in scene_names():
        assert load_scene(name).name == name


SPHERE = {"shape": "sphere", "radius": 0.1}


def _body(**kw: Any) -> dict[str, Any]:
    return {**SPHERE, **kw}


BAD_DOCS: list[tuple[Any, str]] = [
    (
        {"bodies": [{"source": "no_such_robot.urdf"}]},
        r"body 0: field 'source' = 'no_such_robot.urdf': unknown body",
    ),
    ({"bodies": [{"source": "../outside.urdf"}]}, r"body 0: field 'source' = '../outside.urdf': escapes"),
    (
        {"bodies": [{"source": "/etc/robot.urdf"}]},
        r"body 0: field 'source' = '/etc/robot.urdf': must be relative",
    ),
    ({"bodies": [{"source": "notes.txt"}]}, r"body 0: field 'source' = 'notes.txt': expected a \.urdf"),
    (
        {"bodies": [_body(), _body(position=[0, 1])]},
        r"bodies\[1\]\.position: list should have at least 3 items .*\(got \[0, 1\]\)",
    ),
    (
        {"bodies": [_body(position=[0, float("nan"), 0])]},
        r"bodies\[0\]\.position\[1\]: input should be a finite number \(got nan\)",
    ),
    ({"bodies": [_body(orientation=[0, 0, 0, 2])]}, r"body 0: field 'orientation' .*not a unit quaternion"),
    (
        {"bodies": [_body(orientation=[0, 0, 1])]},
        r"bodies\[0\]\.orientation: list should have at least 4 items",
    ),
    (
        {"bodies": [_body(position=[5000, 0, 0])]},
        r"bodies\[0\]\.position\[0\]: input should be less than or equal to 1000 \(got 5000",
    ),
    (
        {"bodies": [_body(radius=-1)]},
        r"bodies\[0\]\.radius: input should be greater than or equal to 0\.0001 \(got -1\)",
    ),
    (
        {"bodies": [_body(scale=0)]},
        r"bodies\[0\]\.scale: input should be greater than or equal to 0\.001 \(got 0\)",
    ),
    (
        {"bodies": [_body(name="a"), _body(name="a", position=[1, 0, 0])]},
        r"body 1: field 'name' = 'a': duplicate",
    ),
    ({"bodies": [_body(), _body()]}, r"body 1: the same body at the same pose as body 0"),
    ({"bodies": [_body(rest_on="shelf")]}, r"body 0: field 'rest_on' = 'shelf': not 'ground'"),
    ({"bodies": [{"shape": "cone"}]}, r"body 0: field 'shape' = 'cone'"),
    ({"bodies": [{"radius": 0.1}]}, r"body 0: give exactly one of field 'source'"),
    ({"bodies": [_body(colour=[1, 0, 0, 1])]}, r"body 0: unknown field 'colour'"),
    ({"bodies": []}, r"bodies: list should have at least 1 item"),
    ({"kind": "garden", "bodies": [SPHERE]}, r"field 'kind' = 'garden'"),
    ({"bodies": [SPHERE], "camera": 1}, r"unknown field 'camera'"),
    ([SPHERE], r"the top level must be an object"),
]


@pytest.mark.parametrize(("doc", "message"), BAD_DOCS)
def test_bad_scene_files_name_file_body_and_field(tmp_path: Path, doc: Any, message: str) -> None:
    (tmp_path / "outside.urdf").write_text("<robot/>")
    folder = tmp_path / "scenes"
    folder.mkdir()
    path = _write(folder, doc)
    with pytest.raises(
        InputError, match=rf"scene file '{path}': {message}" if isinstance(doc, dict) else message
    ):
        load_scene(str(path))


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("scene.json", '{"bodies": [', r"not valid JSON \(EOF while parsing a list at line 1 column 12\)"),
        ("scene.toml", "bodies = [\n", r"malformed TOML"),
        (
            "scene.toml",
            '[[bodies]]\nshape = "sphere"\nradius = inf\n',
            r"bodies\[0\]\.radius: input should be a finite number \(got inf\)",
        ),
        ("scene.yaml", "bodies: []", r"not a preset \(r2d2, tabletop, room\) and not a scene file"),
    ],
)
def test_malformed_scene_files(tmp_path: Path, name: str, text: str, message: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match=message):
        load_scene(str(tmp_path / name))


def test_a_body_outside_the_scene_bounds_is_refused(tmp_path: Path) -> None:
    doc = {
        "bounds": [[-1, -1, 0], [1, 1, 1]],
        "bodies": [_body(rest_on="ground"), _body(position=[0.95, 0, 0.5])],
    }
    path = _write(tmp_path, doc)
    with pytest.raises(
        InputError, match=r"body 1 \('sphere_1'\): field 'position': the body spans .* outside"
    ):
        generate_captures(replace(TINY, scene=str(path)))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scene", "nowhere.json"], r"scene file 'nowhere.json': no such file"),
        (["--scene", "attic"], r"scene 'attic': not a preset"),
        (["--scene", "tabletop", "--object", "r2d2.urdf"], r"give one of them, not both"),
        (["--scene", "BAD"], r"bodies\[0\]\.position: list should have at least 3 items"),
        (["--scene", "OUTSIDE"], r"body 0 \('sphere_0'\): field 'position': the body spans"),
    ],
)
def test_cli_bad_scene_exits_2_and_writes_nothing(tmp_path: Path, args: list[str], message: str) -> None:
    bad = _write(tmp_path, {"bodies": [_body(position=[0, 1])]}, "bad.json")
    outside = _write(tmp_path, {"bounds": [[0, 0, 0], [1, 1, 1]], "bodies": [SPHERE]}, "outside.json")
    args = [{"BAD": str(bad), "OUTSIDE": str(outside)}.get(a, a) for a in args]
    out = tmp_path / "cap"
    res = CliRunner().invoke(main, ["capture", str(out), *args, "--views", "2", "--size", "8"])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert re.search(message, res.output), res.output
    assert not out.exists()


def test_the_documented_examples_load_and_agree(tmp_path: Path) -> None:
    """docs/scenes.md's JSON and TOML examples are one valid scene."""
    import trimesh

    text = (Path(__file__).parents[2] / "docs" / "scenes.md").read_text()
    blocks = re.findall(r"```(json|toml)\n(.*?)```", text, re.S)
    assert sorted(kind for kind, _ in blocks) == ["json", "toml"]
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=(0.08, 0.08, 0.1)).export(tmp_path / "meshes" / "mug.obj")
    scenes = []
    for kind, body in blocks:
        (tmp_path / f"scene.{kind}").write_text(body)
        scenes.append(replace(load_scene(str(tmp_path / f"scene.{kind}")), file=None, sha256=None))
    assert scenes[0] == scenes[1] and len(scenes[0].bodies) == 3
    cs = generate_captures(replace(TINY, scene=str(tmp_path / "scene.toml"), gt_samples=500, gt_grid=8))
    assert cs.metadata["scene"]["name"] == "mug on a table"


def test_a_body_without_visual_shapes_is_named(tmp_path: Path) -> None:
    (tmp_path / "ghost.urdf").write_text('<robot name="g"><link name="a"/></robot>')
    path = _write(tmp_path, {"bodies": [{"source": "ghost.urdf"}]})
    with pytest.raises(
        InputError, match=r"body 0 \('ghost_0'\): field 'source' = 'ghost.urdf': .*no visual shapes"
    ):
        generate_captures(replace(TINY, scene=str(path)))


def test_a_body_pybullet_cannot_load_exits_2(tmp_path: Path) -> None:
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'><visual>")
    path = _write(tmp_path, {"bodies": [SPHERE, {"source": "broken.urdf", "position": [1, 0, 0]}]})
    out = tmp_path / "cap"
    res = CliRunner().invoke(main, ["capture", str(out), "--scene", str(path), "--views", "2", "--size", "8"])
    assert res.exit_code == 2, res.output
    assert re.search(
        r"body 1 \('broken_1'\): field 'source' = 'broken.urdf': PyBullet cannot load it", res.output
    )
    assert not out.exists()


def test_sphere_near_far_outside_and_inside() -> None:
    assert sphere_near_far(1.0, 3.0, 4.0, inside_ok=False) == (2.0, 5.0)
    # within 1% of the surface or inside: refused for an object, the room rule for a room
    for d in (1.005, 0.5, 0.0):
        assert sphere_near_far(1.0, d, d, inside_ok=False) is None
        assert sphere_near_far(1.0, d, d, inside_ok=True) == (INSIDE_NEAR_FRACTION, d + 1.0)


def test_a_scene_and_an_object_together_are_refused() -> None:
    with pytest.raises(
        InputError, match=r"scene='tabletop' and object='duck_vhacd.urdf': give a scene or an object"
    ):
        generate_captures(replace(TINY, scene="tabletop", object="duck_vhacd.urdf"))
    with pytest.raises(InputError, match=r"capture option scene='': must be a preset name or a scene file"):
        generate_captures(replace(TINY, scene=""))
