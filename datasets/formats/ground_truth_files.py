"""The ground-truth files of a capture folder (`ground_truth/`): the mesh as binary PLY, the
surface samples as .npy, the occupancy grid as .npz; written by `save_captures`, read back
through the bounded readers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import GroundTruth
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import resolve_inside
from repbench.datasets.safe_read import ply_element_counts, read_npy, read_npz

MAX_GT_GRID = 512  # the ground-truth occupancy grid's largest side (the generator's own cap)


def save_ground_truth(gt: GroundTruth, folder: Path) -> dict[str, Any]:
    import trimesh

    folder.mkdir()
    mesh = trimesh.Trimesh(gt.vertices, gt.faces, process=False)
    (folder / "mesh.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    np.save(folder / "surface_points.npy", gt.surface_points.astype(np.float32), allow_pickle=False)
    np.savez_compressed(
        folder / "occupancy.npz",
        occupancy=gt.occupancy,
        origin=gt.occupancy_origin,
        voxel=np.float64(gt.occupancy_voxel),
    )
    spec = {
        "mesh": "ground_truth/mesh.ply",
        "surface_points": "ground_truth/surface_points.npy",
        "occupancy": "ground_truth/occupancy.npz",
    }
    if gt.visible_points is not None:
        np.save(folder / "visible_points.npy", gt.visible_points.astype(np.float32), allow_pickle=False)
        spec["visible_points"] = "ground_truth/visible_points.npy"
    return spec


def _gt_path(folder: Path, spec: dict[str, Any], key: str, where: Path) -> Path:
    path = resolve_inside(folder, spec.get(key), f"{where}: repbench.ground_truth.{key}")
    if not path.is_file():
        raise CaptureError(f"{where}: ground-truth file {path} does not exist")
    return path


def _gt_points(path: Path) -> NDArray[np.float32]:
    pts = read_npy(path, kinds="f", ndim=2, expect=(None, 3))
    if not len(pts):
        raise CaptureError(f"{path}: no surface points (shape {pts.shape})")
    if not np.isfinite(pts).all():
        raise CaptureError(f"{path}: surface points must be finite")
    return pts.astype(np.float32)


def read_gt_mesh(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(V, 3) float64 vertices and (F, 3) int64 faces of a PLY triangle mesh, bounded by its size."""
    import trimesh

    ply_element_counts(path)  # bounds what trimesh allocates by the file's size
    try:
        mesh: Any = trimesh.load(path, force="mesh", process=False)
        vertices = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(mesh.faces, np.int64)
    except Exception as exc:  # trimesh raises many kinds on a corrupt PLY
        raise CaptureError(f"{path}: cannot read the mesh ({type(exc).__name__}: {exc})") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not len(vertices):
        raise CaptureError(f"{path}: mesh has no vertices")
    if not np.isfinite(vertices).all():
        raise CaptureError(f"{path}: mesh vertices must be finite")
    if faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
        raise CaptureError(f"{path}: mesh has no triangles (faces of shape {faces.shape})")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise CaptureError(f"{path}: face indices must be in 0..{len(vertices) - 1}")
    return vertices, faces


def _gt_occupancy(path: Path) -> tuple[NDArray[np.bool_], NDArray[np.float64], float]:
    z = read_npz(
        path,
        {
            # the generator writes at most MAX_GT_GRID^3 (512^3): refused before inflating
            "occupancy": {"kinds": "bui", "ndim": 3, "expect": None, "max_elements": MAX_GT_GRID**3},
            "origin": {"kinds": "f", "ndim": 1, "expect": (3,)},
            "voxel": {"kinds": "f", "ndim": 0, "expect": ()},
        },
    )
    occ, origin, voxel = z["occupancy"].astype(bool), z["origin"].astype(np.float64), float(z["voxel"])
    if min(occ.shape) < 2:
        raise CaptureError(f"{path}: occupancy grid {occ.shape} needs at least 2 voxels per axis")
    if not np.isfinite(origin).all():
        raise CaptureError(f"{path}: occupancy origin must be finite")
    if not (math.isfinite(voxel) and voxel > 0):
        raise CaptureError(f"{path}: occupancy voxel must be a finite length > 0, got {voxel}")
    return occ, origin, voxel


def load_ground_truth(folder: Path, spec: Any, where: Path) -> GroundTruth:
    vertices, faces = read_gt_mesh(_gt_path(folder, spec, "mesh", where))
    pts = _gt_points(_gt_path(folder, spec, "surface_points", where))
    occ, origin, voxel = _gt_occupancy(_gt_path(folder, spec, "occupancy", where))
    visible = (
        _gt_points(_gt_path(folder, spec, "visible_points", where)) if "visible_points" in spec else None
    )
    return GroundTruth(
        vertices=vertices,
        faces=faces,
        surface_points=pts,
        occupancy=occ,
        occupancy_origin=origin,
        occupancy_voxel=voxel,
        visible_points=visible,
    )
