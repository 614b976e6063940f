"""Exact ground truth of a PyBullet body or scene, from the simulator's own visual shape data.

Every visual shape of every link (boxes, spheres, cylinders, capsules, meshes) is tessellated
finely and placed at its world pose, exactly where the renderer draws it. The parts are kept
separate for the inside tests (each part is a closed solid on its own, their union need not be
a single shell) and concatenated for the surface mesh. Nothing here looks at rendered images,
so the ground truth is independent of the captures. A scene's ground truth is the union of
every body's parts (`scene_parts`); the ground plane is never one of them.

Frames: `getVisualShapeData` reports a visual's `localVisualFrame` relative to the link frame
(the URDF joint frame, as in the URDF's `<visual><origin>`), not relative to the link's
inertial (centre of mass) frame. The link frame's world pose is `getLinkState(...)[4:6]`; for
the base it is the COM pose of `getBasePositionAndOrientation` composed with the inverse of
the base's local inertial frame (`getDynamicsInfo(body, -1)[3:5]`). This was checked against
the renderer: R2D2's legs have an inertial origin equal to their visual origin, and composing
with the COM frame instead puts them 0.3 m off, while with the link frame rendered depth lands
on the mesh to a median under a millimetre (tests/datasets/test_pybullet_capture.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.captures import GroundTruth
from repbench.core.errors import InputError
from repbench.core.geometry import sample_surface
from repbench.datasets.winding import winding_inside
from repbench.datasets.winding import winding_number as winding_number  # the reference, kept here

# tessellation of the primitives: fine enough that the facets sit far below a pixel's footprint
CYLINDER_SECTIONS = 96
SPHERE_SUBDIVISIONS = 4
CAPSULE_COUNT = (48, 96)

# pybullet geometry type codes (pybullet.GEOM_*), fixed by the C API
GEOM_SPHERE, GEOM_BOX, GEOM_CYLINDER, GEOM_MESH, GEOM_PLANE, GEOM_CAPSULE = 2, 3, 4, 5, 6, 7

# budget of point-triangle pairs for the exact winding-number inside test of open meshes
_WINDING_BUDGET = 2_000_000_000

InsideFn = Callable[[NDArray[np.float64]], NDArray[np.bool_]]


@dataclass
class Part:
    """One visual shape placed in the world.

    Attributes:
        mesh: trimesh.Trimesh in world coordinates, metres.
        inside: (P, 3) float64 world points -> (P,) bool, True strictly inside the solid.
        kind: "box", "sphere", "cylinder", "capsule" or "mesh".
        rgba: (4,) the colour PyBullet renders it with.
    """

    mesh: Any
    inside: InsideFn
    kind: str
    rgba: tuple[float, float, float, float]


def quat_matrix(q: tuple[float, ...] | NDArray[np.float64]) -> NDArray[np.float64]:
    """(3, 3) rotation of a PyBullet quaternion (x, y, z, w); normalised first."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pose(pos: Any, quat: Any) -> NDArray[np.float64]:
    m = np.eye(4)
    m[:3, :3] = quat_matrix(quat)
    m[:3, 3] = np.asarray(pos, np.float64)
    return m


def link_frame_pose(client_id: int, body_id: int, link: int) -> NDArray[np.float64]:
    """(4, 4) world pose of a link's frame (the URDF link frame); link -1 is the base.

    Visual frames are relative to this frame, not to the link's centre of mass.
    """
    import pybullet as p

    if link == -1:
        pos, quat = p.getBasePositionAndOrientation(body_id, physicsClientId=client_id)
        dyn = p.getDynamicsInfo(body_id, -1, physicsClientId=client_id)
        # the base pose is its COM frame; undo the local inertial offset to get the link frame
        return _pose(pos, quat) @ np.linalg.inv(_pose(dyn[3], dyn[4]))
    state = p.getLinkState(body_id, link, computeForwardKinematics=1, physicsClientId=client_id)
    return _pose(state[4], state[5])


def body_parts(client_id: int, body_id: int) -> list[Part]:
    """Every visual shape of `body_id` as a world-frame mesh with an exact inside test.

    Raises:
        InputError: a mesh file cannot be read, or the body has no visual shapes.
    """
    import pybullet as p

    parts: list[Part] = []
    for vis in p.getVisualShapeData(body_id, physicsClientId=client_id):
        link, geom, dims, fname = int(vis[1]), int(vis[2]), vis[3], vis[4]
        world = link_frame_pose(client_id, body_id, link) @ _pose(vis[5], vis[6])
        rgba = tuple(float(c) for c in vis[7])
        part = _make_part(geom, dims, fname, world, (rgba[0], rgba[1], rgba[2], rgba[3]))
        if part is not None:
            parts.append(part)
    if not parts:
        raise InputError(f"body {body_id} has no visual shapes to take ground truth from")
    return parts


def _local_inside(world: NDArray[np.float64], test: InsideFn) -> InsideFn:
    """Wrap an inside test written in the shape's local frame."""
    inv = np.linalg.inv(world)

    def inside(points: NDArray[np.float64]) -> NDArray[np.bool_]:
        q = np.asarray(points, np.float64) @ inv[:3, :3].T + inv[:3, 3]
        return test(q)

    return inside


def _make_part(
    geom: int,
    dims: Any,
    fname: bytes | str,
    world: NDArray[np.float64],
    rgba: tuple[float, float, float, float],
) -> Part | None:
    import trimesh

    d = [float(x) for x in dims]
    mesh: Any
    if geom == GEOM_BOX:
        half = np.array(d[:3]) / 2  # pybullet reports full extents
        mesh = trimesh.creation.box(extents=2 * half)
        test: InsideFn = lambda q: np.asarray((np.abs(q) < half).all(axis=1))  # noqa: E731
        kind = "box"
    elif geom == GEOM_SPHERE:
        r = d[0]
        mesh = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=r)
        test = lambda q: np.asarray((q * q).sum(axis=1) < r * r)  # noqa: E731
        kind = "sphere"
    elif geom == GEOM_CYLINDER:
        # pybullet reports (length, radius) for cylinders and capsules, axis along local z
        length, r = d[0], d[1]
        mesh = trimesh.creation.cylinder(radius=r, height=length, sections=CYLINDER_SECTIONS)
        test = lambda q: np.asarray((q[:, 0] ** 2 + q[:, 1] ** 2 < r * r) & (np.abs(q[:, 2]) < length / 2))  # noqa: E731
        kind = "cylinder"
    elif geom == GEOM_CAPSULE:
        length, r = d[0], d[1]
        mesh = trimesh.creation.capsule(height=length, radius=r, count=list(CAPSULE_COUNT))

        def test(q: NDArray[np.float64]) -> NDArray[np.bool_]:
            z = np.clip(q[:, 2], -length / 2, length / 2)
            return np.asarray(q[:, 0] ** 2 + q[:, 1] ** 2 + (q[:, 2] - z) ** 2 < r * r)

        kind = "capsule"
    elif geom == GEOM_MESH:
        name = fname.decode() if isinstance(fname, bytes) else str(fname)
        try:
            mesh = trimesh.load(name, force="mesh")
        except Exception as exc:
            raise InputError(
                f"cannot read mesh file {name!r} for ground truth ({type(exc).__name__}: {exc})"
            ) from None
        if len(mesh.faces) == 0:
            raise InputError(f"mesh file {name!r} has no triangles")
        mesh.apply_scale(np.asarray(d[:3], np.float64))  # meshScale, per axis
        mesh.apply_transform(world)
        return Part(mesh, mesh_inside(mesh), "mesh", rgba)
    else:  # planes and unknown types have no finite solid
        return None
    mesh.apply_transform(world)
    return Part(mesh, _local_inside(world, test), kind, rgba)


def mesh_inside(mesh: Any) -> InsideFn:
    """Inside test of a triangle mesh.

    Closed meshes use Open3D's ray parity (three rays, majority vote, robust to hitting an edge).
    Open meshes (the finger STLs of R2D2 have holes) use the generalised winding number,
    which is exact for closed meshes and degrades gracefully across holes (`winding_inside`
    gives the direct sum's labels without summing every triangle at every point). The budget
    of the direct sum still picks ray parity for very large open meshes, so the labels are
    those of the direct sum wherever it was used before.
    """
    verts = np.asarray(mesh.vertices, np.float64)
    tris = verts[np.asarray(mesh.faces)]
    lo, hi = verts.min(0), verts.max(0)
    watertight = bool(mesh.is_watertight)
    scene = None

    def ray_parity(q: NDArray[np.float64]) -> NDArray[np.bool_]:
        nonlocal scene
        import open3d as o3d

        if scene is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor.from_numpy(verts.astype(np.float32)),
                o3d.core.Tensor.from_numpy(np.asarray(mesh.faces, np.uint32)),
            )
        occ = scene.compute_occupancy(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(q, np.float32)), nthreads=1, nsamples=3
        )
        return np.asarray(occ.numpy() > 0.5)

    def inside(points: NDArray[np.float64]) -> NDArray[np.bool_]:
        pts = np.asarray(points, np.float64)
        out = np.zeros(len(pts), bool)
        box = np.flatnonzero(((pts >= lo) & (pts <= hi)).all(axis=1))  # cheap reject first
        if box.size == 0:
            return out
        q = pts[box]
        if watertight or q.shape[0] * len(tris) > _WINDING_BUDGET:
            out[box] = ray_parity(q)
        else:
            out[box] = winding_inside(q, tris)
        return out

    return inside


def parts_mesh(parts: list[Part]) -> Any:
    """The concatenation of the parts as one trimesh.Trimesh (overlaps kept, no boolean union)."""
    import trimesh

    return trimesh.util.concatenate([pt.mesh for pt in parts])


def parts_inside(
    parts: list[Part], points: NDArray[np.floating], *, skip: int | None = None
) -> NDArray[np.bool_]:
    """(P,) True where a point lies inside any part (the union), optionally ignoring part `skip`."""
    pts = np.asarray(points, np.float64)
    out = np.zeros(len(pts), bool)
    for i, part in enumerate(parts):
        if i == skip:
            continue
        todo = np.flatnonzero(~out)
        if todo.size == 0:
            break
        out[todo] |= part.inside(pts[todo])
    return out


def union_surface_samples(parts: list[Part], n: int, *, seed: int = 0) -> NDArray[np.float32]:
    """`n` area-weighted samples on the boundary of the union of the parts.

    Samples of a part that fall strictly inside another part are dropped (they lie inside the
    object, where no camera and no representation can see), and the rest are drawn again until
    `n` are left, so the samples are uniform on the visible outer surface.

    Returns:
        (n, 3) float32 world points, metres.
    """
    areas = np.array([pt.mesh.area for pt in parts], np.float64)
    rng = np.random.default_rng(seed)
    kept: list[NDArray[np.float64]] = []
    have = 0
    for _ in range(20):
        want = max(1024, int((n - have) * 1.3))
        counts = rng.multinomial(want, areas / areas.sum())
        for i, (part, k) in enumerate(zip(parts, counts, strict=True)):
            if k == 0:
                continue
            pts = sample_surface(part.mesh.vertices, part.mesh.faces, int(k), rng, f"part {i} ({part.kind})")
            if len(parts) > 1:
                pts = pts[~parts_inside(parts, pts, skip=i)]
            kept.append(pts)
            have += len(pts)
        if have >= n:
            break
    allp = np.concatenate(kept) if kept else np.zeros((0, 3))
    if len(allp) < n:  # every surface is buried in others: keep the raw samples (same stream)
        whole = parts_mesh(parts)
        allp = np.concatenate(
            [allp, sample_surface(whole.vertices, whole.faces, n - len(allp), rng, "the body")]
        )
    order = rng.permutation(len(allp))[:n]
    return allp[order].astype(np.float32)


def occupancy_grid(
    parts: list[Part], bounds: NDArray[np.floating], grid: int
) -> tuple[NDArray[np.bool_], float]:
    """Voxel centres inside the union of the parts (OR of each part's inside test).

    Parity over the concatenated, overlapping mesh would call a point inside two parts
    "outside"; the OR does not.

    Returns:
        occupancy: (grid, grid, grid) bool, [ix, iy, iz], voxel 0's lower corner at bounds[0].
        voxel: edge length in metres, the largest extent of `bounds` / grid (cubic voxels).
    """
    b = np.asarray(bounds, np.float64).reshape(2, 3)
    voxel = float((b[1] - b[0]).max() / grid)
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = b[0] + (idx + 0.5) * voxel
    return parts_inside(parts, centres).reshape(grid, grid, grid), voxel


def object_ground_truth(
    client_id: int,
    body_id: int,
    bounds: NDArray[np.floating],
    *,
    grid: int = 64,
    samples: int = 200_000,
    seed: int = 0,
) -> GroundTruth:
    """The exact geometry of a PyBullet body in its current pose (`parts_ground_truth`).

    Args:
        client_id: PyBullet physics client. body_id: the body's unique id.
        bounds, grid, samples, seed: as `parts_ground_truth`.
    """
    return parts_ground_truth(body_parts(client_id, body_id), bounds, grid=grid, samples=samples, seed=seed)


def scene_parts(client_id: int, body_ids: list[int]) -> list[Part]:
    """Every visual shape of every body of a scene, body by body, in the order given.

    The ground plane is not a scene body (its plane shape has no finite solid either), so it
    never enters the ground truth; a room's floor and walls are bodies and do.

    Raises:
        InputError: a body with no visual shapes, or a mesh file that cannot be read.
    """
    return [part for body in body_ids for part in body_parts(client_id, body)]


def parts_ground_truth(
    parts: list[Part],
    bounds: NDArray[np.floating],
    *,
    grid: int = 64,
    samples: int = 200_000,
    seed: int = 0,
) -> GroundTruth:
    """The exact geometry of the union of placed visual shapes (one body's or a scene's).

    Args:
        parts: the shapes, world frame (`body_parts`, `scene_parts`).
        bounds: (2, 3) world AABB (min, max) in metres that the occupancy grid covers.
        grid: R, voxels along the longest side of `bounds`; the grid is R^3 cubic voxels.
        samples: M, number of surface samples.
        seed: seed of the surface sampling.

    Returns:
        GroundTruth with the concatenated surface mesh (float64 vertices, int64 faces),
        (M, 3) float32 samples on the union's outer surface and the (R, R, R) occupancy.
    """
    if grid < 1:
        raise InputError(f"grid must be >= 1, got {grid}")
    if samples < 1:
        raise InputError(f"samples must be >= 1, got {samples}")
    mesh = parts_mesh(parts)
    occ, voxel = occupancy_grid(parts, bounds, grid)
    return GroundTruth(
        vertices=np.asarray(mesh.vertices, np.float64),
        faces=np.asarray(mesh.faces, np.int64),
        surface_points=union_surface_samples(parts, samples, seed=seed),
        occupancy=occ,
        occupancy_origin=np.asarray(bounds, np.float64).reshape(2, 3)[0].copy(),
        occupancy_voxel=voxel,
    )
