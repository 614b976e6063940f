"""A recorded sequence with a reference mesh in its folder gets ground truth from it: the
mesh, samples on it, the part the cameras saw and its occupancy; a mesh that is corrupt or
leads outside the folder is refused naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.analytic import analytic_captures
from repbench.core.errors import CaptureError
from repbench.datasets.formats import WRITERS, load_captures

HALF = 0.5  # the analytic box's half-edge, metres


@pytest.fixture(scope="module")
def box() -> object:
    return analytic_captures("box", size=HALF, views=8, width=32, height=24)


def _replica_with_mesh(box: object, root: Path, name: str | None = None) -> Path:
    folder = WRITERS["replica"](box, root / "room0")
    gt = box.ground_truth  # type: ignore[attr-defined]
    mesh = trimesh.Trimesh(gt.vertices, gt.faces, process=False)
    (folder / (name or f"{folder.name}_mesh.ply")).write_bytes(trimesh.exchange.ply.export_ply(mesh))
    return folder


def test_the_reference_mesh_is_the_ground_truth(box: object, tmp_path: Path) -> None:
    cap = load_captures(_replica_with_mesh(box, tmp_path))
    gt = cap.ground_truth
    assert gt is not None and cap.metadata["reference_mesh"] == "room0_mesh.ply"
    assert len(gt.faces) == 12  # the box's triangles, as written
    # the samples lie on the box's faces: one coordinate at +-HALF, the others within
    on_face = np.isclose(np.abs(gt.surface_points), HALF, atol=1e-5).any(1)
    assert on_face.all() and (np.abs(gt.surface_points) <= HALF + 1e-5).all()
    # seen: the box is convex, so a sample is seen exactly when some camera is in front of
    # its face and has it in the image (away from the edges, where the face is ambiguous)
    pts = gt.surface_points.astype(np.float64)
    axis = np.abs(pts).argmax(1)
    normal = np.zeros_like(pts)
    normal[np.arange(len(pts)), axis] = np.sign(pts[np.arange(len(pts)), axis])
    seen = np.zeros(len(pts), bool)
    for cam in cap.cameras:
        uv, z = cam.project(pts)
        inside = (
            (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        )
        seen |= inside & (((cam.origin - pts) * normal).sum(1) > 0)
    interior = np.sort(np.abs(pts), 1)[:, 1] < HALF - 0.01
    got = {tuple(p) for p in gt.visible_points}
    mask = np.array([tuple(p) in got for p in gt.surface_points])
    assert mask.any() and (mask[interior] == seen[interior]).all()
    # occupancy: the exact inside of the box at every cell centre away from its faces
    r = gt.occupancy.shape[0]
    idx = np.stack(np.meshgrid(*[np.arange(r)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = gt.occupancy_origin + (idx + 0.5) * gt.occupancy_voxel
    clear = np.abs(np.abs(centres) - HALF).min(1) > gt.occupancy_voxel
    truth = (np.abs(centres) < HALF).all(1)
    assert truth.any() and (gt.occupancy.reshape(-1)[clear] == truth[clear]).all()


def test_without_a_mesh_there_is_no_ground_truth(box: object, tmp_path: Path) -> None:
    cap = load_captures(WRITERS["replica"](box, tmp_path / "room0"))
    assert cap.ground_truth is None and "reference_mesh" not in cap.metadata


def test_a_corrupt_mesh_is_refused_naming_it(box: object, tmp_path: Path) -> None:
    folder = _replica_with_mesh(box, tmp_path, "reference_mesh.ply")
    path = folder / "reference_mesh.ply"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # the header declares more than the body holds
    with pytest.raises(CaptureError, match=r"reference_mesh\.ply"):
        load_captures(folder)


def test_a_mesh_linked_from_outside_the_folder_is_refused(box: object, tmp_path: Path) -> None:
    folder = WRITERS["replica"](box, tmp_path / "room0")
    outside = tmp_path / "elsewhere.ply"
    gt = box.ground_truth  # type: ignore[attr-defined]
    outside.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(gt.vertices, gt.faces)))
    (folder / "room0_mesh.ply").symlink_to(outside)
    with pytest.raises(CaptureError, match="escapes the capture folder"):
        load_captures(folder)


def test_a_run_scores_geometry_against_the_reference_mesh_as_against_the_simulators(
    box: object, tmp_path: Path
) -> None:
    from repbench.datasets.formats import save_captures

    native = tmp_path / "native"
    save_captures(box, native)  # the same views with the analytic ground truth
    rows = {}
    for name, folder in (("native", native), ("replica", _replica_with_mesh(box, tmp_path))):
        args = ["run", "--captures", str(folder), "--plugin", "point_cloud", "--profile", "smoke"]
        res = CliRunner().invoke(main, [*args, "--out", str(tmp_path / f"run-{name}"), "--json"])
        assert res.exit_code == 0, res.output
        rows[name] = json.loads(res.stdout)["results"][0]
    assert rows["replica"]["geometry_reference"] == "visible"
    # the same surface, sampled 200k times instead of the analytic 20k: the same scores within
    # the sparser reference's error (a predicted point between two of 20k samples can lie
    # farther than the threshold from both: native precision 0.966 against 1.0 here)
    for key in ("precision", "recall", "fscore"):
        assert abs(rows["replica"][key] - rows["native"][key]) < 0.05, key
    assert rows["replica"]["precision"] > 0.99
