"""A recorded sequence's reference mesh as its ground truth: the full geometry metrics without
a simulator.

Replica ships each scene's mesh (`room0_mesh.ply` beside `room0/`), ScanNet each scan's
reconstruction (`scene0000_00_vh_clean_2.ply`). Put one inside the capture folder (paths read
from a dataset stay inside it, so a file beside the folder is not looked for) under one of the
names `reference_names` lists, and the sequence gets a `GroundTruth` made from it as
repbench's own captures have:

- the mesh itself (vertices and faces, metres, the poses' world frame);
- `surface_points`: area-weighted samples on it (`core.geometry.sample_surface`, seeded);
- `visible_points`: those samples some camera of the capture sees (`core.visibility`, the
  mesh its own occluder), the headline reference of the geometry metrics;
- `occupancy`: the inside test of the mesh (`datasets.ground_truth`'s, which handles the
  holes of a scan) at the centres of a grid over the capture's bounds.

The PLY is read through the same bounded reader as a capture's own `ground_truth/mesh.ply`
(the header's counts checked against the file's length before anything is allocated).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import GroundTruth
from repbench.core.errors import CaptureError
from repbench.core.geometry import sample_surface
from repbench.core.visibility import visible_points
from repbench.datasets.formats._common import resolve_inside
from repbench.datasets.formats.ground_truth_files import read_gt_mesh

REFERENCE_GRID = 64  # occupancy voxels along the bounds' longest side, as a simulated capture's
REFERENCE_SAMPLES = 200_000  # surface samples, as a simulated capture's


def reference_names(folder: Path) -> list[str]:
    """The file names a reference mesh is looked for under, in order: `reference_mesh.ply`,
    Replica's `<folder>_mesh.ply`, ScanNet's `<folder>_vh_clean_2.ply` and `_vh_clean.ply`."""
    name = folder.name
    return ["reference_mesh.ply", f"{name}_mesh.ply", f"{name}_vh_clean_2.ply", f"{name}_vh_clean.ply"]


def find_reference_mesh(folder: Path) -> Path | None:
    """The first reference mesh `reference_names` finds in `folder`, or None.

    Raises:
        CaptureError: the name exists but leads outside the folder (a symlink) or is not a file.
    """
    for rel in reference_names(folder):
        if not (folder / rel).exists() and not (folder / rel).is_symlink():
            continue
        path = resolve_inside(folder, rel, f"{folder}: reference mesh")
        if not path.is_file():
            raise CaptureError(f"{folder / rel}: a reference mesh must be a PLY file")
        return path
    return None


def reference_ground_truth(
    path: Path,
    cameras: Sequence[Camera],
    bounds: NDArray[np.floating],
    *,
    grid: int = REFERENCE_GRID,
    samples: int = REFERENCE_SAMPLES,
    seed: int = 0,
) -> GroundTruth:
    """The ground truth of a sequence from its reference mesh (see the module docstring).

    Args:
        path: the PLY mesh, metres, in the frame of the sequence's poses.
        cameras: the capture's cameras (train and test views): what counts as seen.
        bounds: (2, 3) the capture's AABB (min, max), metres: the occupancy grid covers it.
        grid: voxels along the longest side of `bounds` (cubic voxels).
        samples: surface samples. seed: seed of the sampling.

    Raises:
        CaptureError: a PLY that is not a readable triangle mesh (naming the file).
    """
    import trimesh

    from repbench.datasets.ground_truth import mesh_inside

    vertices, faces = read_gt_mesh(path)
    rng = np.random.default_rng(seed)
    surface = sample_surface(vertices, faces, samples, rng, str(path)).astype(np.float32)
    b = np.asarray(bounds, np.float64).reshape(2, 3)
    voxel = float((b[1] - b[0]).max() / grid)
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    inside = mesh_inside(trimesh.Trimesh(vertices, faces, process=False))
    occupancy = inside(b[0] + (idx + 0.5) * voxel).reshape(grid, grid, grid)
    return GroundTruth(
        vertices=vertices,
        faces=faces,
        surface_points=surface,
        occupancy=occupancy,
        occupancy_origin=b[0].copy(),
        occupancy_voxel=voxel,
        visible_points=visible_points(surface, vertices, faces, list(cameras)),
    )
