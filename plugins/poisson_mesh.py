"""Poisson surface mesh: screened Poisson reconstruction of the ray-cast point cloud.

The cloud is the one point_cloud builds too (`_cloud.build_cloud`: unproject every train view, voxel
down-sample, statistical outlier removal). Normals are estimated with Open3D
(`estimate_normals`, hybrid radius / k-NN search) and oriented towards the cameras that saw
each point: every raw sample carries the unit direction to its camera, down-sampling averages
them per voxel, and a normal whose dot product with that direction is negative is flipped.
Open3D's `create_from_point_cloud_poisson` then meshes the oriented cloud (one thread: see
`poisson`), and the mesh is trimmed to the surface the input supports.

Trim rule: a vertex is kept when it lies within `trim_distance` (2) point spacings of the
nearest point of the cloud Poisson meshed (a scipy cKDTree), the spacing being the larger of
the cloud's median nearest-neighbour distance (at least the down-sampling voxel) and the
finest Poisson cell (`poisson_cell`), and when its Poisson density is not below the
`trim_quantile` (2 %) quantile; a triangle is kept when its three vertices are. So no
surface is farther than 2 spacings from an input point. The watertight Poisson surface
closes every region no camera saw (the underside of a table top, the inner faces of its
legs) with surface far from any input point, which a low density quantile leaves in.
Measured on the quick profile (F-score at 1 % of the diagonal, PSNR on the held-out views):

- table (pybullet_data `table/table.urdf`, 1.65 m, 48 views of 96x72, 30 degrees): density
  trim alone F 0.678, 16.4 dB (blobs under the top); within 1, 1.5, 2, 3 spacings F 0.971,
  0.973, 0.969, 0.949 and 27.9, 28.0, 26.8, 25.3 dB; a density quantile of 0.2 instead
  F 0.972, 28.3 dB.
- R2D2 (the default capture, 1 m): F 0.970, 25.6 dB untrimmed; 0.985, 0.986, 0.983, 0.975
  and 25.8, 25.8, 25.7, 25.6 dB; the 0.2 density quantile eats into the seen surface there
  (F 0.949, 22.7 dB), so the rule is the distance, not a quantile.
- tray (`tray/traybox.urdf`, 0.65 m, a thin-walled box): F 0.969, 22.4 dB untrimmed; 0.999
  and 0.997, 26.4 and 26.1 dB within 1.5 and 2 spacings.
- duck (`duck_vhacd.urdf`, 9 cm, seen nearly all round): F 0.965, 32.0 dB untrimmed; 0.958,
  0.962, 0.964 and 32.2, 32.1, 32.1 dB within 1.5, 2 and 2.5 spacings (little to remove).

2 rather than 1.5 spacings: a sparse cloud (few or small views) has gaps of more than three
median spacings on seen surface, which 1.5 would open (tests/plugins/test_distance.py's
12-view 32x32 sphere). Both lengths scale with the object. The trimmed mesh is open where no
camera looked: see `PoissonMesh` for what `query` does there; `render`, `surface_points`
and `distance` use the trimmed mesh as it is (the distance is unsigned).

The cloud's down-sampling voxel is `voxel_size` metres or, by default, `voxel_fraction` (1 %)
of the scene bounds' longest side, and Poisson's depth is relative to the cloud's extent, so
the defaults fit any object size.

Online (`core.incremental.Incremental`): `integrate` merges one frame into the cloud
(`_cloud.CloudAccumulator`, per-voxel sums: a cost per frame that does not grow with the map);
the mesh is re-solved only when a query, render, surface sample, distance, size or save asks for
it after new frames (that solve is part of what an online run measures). `build` is
`integrate_all` of the train frames, then the solve, so the online map after the last frame is
the batch map exactly. Fewer than 4 filtered points (no frame with depth yet): an empty mesh.

The file is a binary little-endian PLY: float32 vertex positions, uchar vertex colours and
int32 triangles, readable by Open3D, MeshLab and trimesh; any PLY mesh of triangles loads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.geometry import sample_surface
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import Frame, FrameGate, integrate_all
from repbench.core.params import param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.core.resources import Resources
from repbench.plugins._cloud import (
    SEED,
    CloudAccumulator,
    CloudData,
    CloudParams,
    has_depth,
    median_spacing,
)
from repbench.plugins._distance import (
    NODES_PER_TRIANGLE,
    SampledDistance,
    cached_field,
    mesh_distance_reference,
    node_budget,
    sampled_box,
)
from repbench.plugins._ply import (
    background_comment,
    parse_background,
    ply_size,
    points_and_colors,
    read_ply,
    triangles,
    vertex_array,
    write_ply,
)
from repbench.plugins._raycast import raycasting_scene, render_mesh

#: normals are fitted to the neighbours within this many point spacings (at most NORMAL_MAX_NN)
NORMAL_RADIUS_FACTOR = 3.0
NORMAL_MAX_NN = 30
#: PoissonRecon's bounding cube over the cloud's bounding box (Open3D's `scale` default)
POISSON_SCALE = 1.1
#: rays per occupancy query (odd): the majority of their parity votes decides, see `query`
OCCUPANCY_RAYS = 9


def sphere_directions(n: int) -> NDArray[np.float64]:
    """`n` unit vectors spread evenly over the sphere (a Fibonacci lattice, turned by 0.3 rad so
    that none lies in an axis plane, where it would graze the edges of axis-aligned faces).

    Returns:
        (n, 3) float64 unit vectors, the same for every call.
    """
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i + 0.3
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


#: the fixed ray directions of `query` and `query_reference`
OCCUPANCY_DIRS = sphere_directions(OCCUPANCY_RAYS)
#: points per batch of `query`'s ray casts (a 24 MB float32 ray buffer)
QUERY_CHUNK = 1 << 20


def poisson(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    colors: NDArray[np.float64],
    depth: int,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Open3D screened Poisson reconstruction, single-threaded and quiet.

    Open3D's Poisson is known to hang or crash when called repeatedly with several threads
    (isl-org/Open3D issues on PoissonRecon's thread pool), so it always runs with
    `n_threads=1`; one thread also makes the result reproducible bit for bit. Its progress
    chatter is silenced with a verbosity context.

    Args:
        points, normals: (N, 3) float64 positions (metres) and unit outward normals.
        colors: (N, 3) float64 in [0, 1], interpolated onto the vertices by PoissonRecon.
        depth: octree depth (the finest grid is at most 2^depth per side).

    Returns:
        vertices (V, 3) float64, triangles (F, 3) int64, vertex colours (V, 3) float64,
        densities (V,) float64 (how many samples support each vertex).
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points)
    pcd.normals = o3d.utility.Vector3dVector(normals)
    pcd.colors = o3d.utility.Vector3dVector(colors)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth, n_threads=1)
    return (
        np.asarray(mesh.vertices),
        np.asarray(mesh.triangles, np.int64),
        np.asarray(mesh.vertex_colors),
        np.asarray(dens),
    )


def oriented_normals(cloud: CloudData, radius: float) -> NDArray[np.float64]:
    """Open3D normals (hybrid search), flipped to face the cameras that saw each point.

    Args:
        cloud: the filtered cloud with per-point view directions.
        radius: neighbourhood radius in metres (at most NORMAL_MAX_NN neighbours).

    Returns:
        (N, 3) float64 unit normals n with n . view_dir >= 0.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=NORMAL_MAX_NN))
    n = np.asarray(pcd.normals).copy()
    flip = (n * cloud.view_dirs).sum(1) < 0
    n[flip] *= -1
    return n


def poisson_cell(points: NDArray[np.float64], depth: int) -> float:
    """Edge of the finest Poisson octree cell, metres: PoissonRecon's cube is POISSON_SCALE times
    the cloud's longest bounding-box side, split 2^depth times per side."""
    return float(POISSON_SCALE * np.ptp(points, axis=0).max() / 2**depth)


def near_input(
    vertices: NDArray[np.float64], points: NDArray[np.float64], max_distance: float
) -> NDArray[np.bool_]:
    """Vertices within `max_distance` metres of their nearest input point (scipy cKDTree).

    Args:
        vertices: (V, 3) mesh vertices, metres.
        points: (N, 3) the cloud Poisson meshed, metres.
        max_distance: the largest kept distance, metres; <= 0 or inf keeps every vertex.

    Returns:
        (V,) bool.
    """
    from scipy.spatial import cKDTree

    if not max_distance > 0 or not np.isfinite(max_distance) or len(vertices) == 0:
        return np.ones(len(vertices), bool)
    # the upper bound stops each search at the threshold: the far vertices report inf
    d, _ = cKDTree(points).query(vertices, k=1, distance_upper_bound=max_distance * (1 + 1e-9))
    return np.asarray(d <= max_distance)


def trim(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    densities: NDArray[np.float64],
    quantile: float,
    near: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Drop the vertices below the `quantile` quantile of the densities or not in `near`, and
    every face that touches a dropped vertex.

    Args:
        vertices, faces, densities: Poisson's output, (V, 3), (F, 3) and (V,).
        quantile: density quantile in [0, 1); 0 keeps every density.
        near: (V,) bool of the vertices close enough to the input (`near_input`); None: all.

    Returns:
        keep (V,) bool of kept vertices, faces (F', 3) int64 re-indexed into the kept ones.
    """
    keep = np.ones(len(vertices), bool) if quantile <= 0 else densities >= np.quantile(densities, quantile)
    if near is not None:
        keep &= near
    remap = (np.cumsum(keep) - 1).astype(np.int64)
    faces = faces[keep[faces].all(1)]
    return keep, remap[faces]


def parity_occupancy(
    vertices: NDArray[np.floating],
    faces: NDArray[np.integer],
    points: NDArray[np.float64],
    direction: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Odd number of crossings of the ray `p + t d, t > 0` (NumPy Möller-Trumbore, all triangles).

    A plain O(N F) reference, chunked; use on a few hundred points.
    """
    v = vertices.astype(np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    e1, e2 = b - a, c - a
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    pvec = np.cross(d, e2)  # (F, 3), the same for every point: the direction is shared
    det = (e1 * pvec).sum(1)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    out = np.zeros(len(points), bool)
    for s in range(0, len(points), 64):
        p = points[s : s + 64]
        tvec = p[:, None, :] - a[None]  # (P, F, 3)
        u = (tvec * pvec[None]).sum(2) * inv
        qvec = np.cross(tvec, e1[None])
        w = (qvec * d).sum(2) * inv
        t = (qvec * e2[None]).sum(2) * inv
        hit = ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
        out[s : s + 64] = hit.sum(1) % 2 == 1
    return out


def mesh_cloud(
    cloud: CloudData, voxel: float, p: PoissonMeshParams
) -> tuple[NDArray[np.float32], NDArray[np.uint8], NDArray[np.int32]]:
    """The trimmed Poisson mesh of a filtered cloud: vertices (V, 3) float32 m, colours (V, 3)
    uint8, faces (F, 3) int32; all empty for fewer than 4 points."""
    if len(cloud.points) < 4:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.int32)
    spacing = max(voxel, median_spacing(cloud.points.astype(np.float32)))
    normals = oriented_normals(cloud, NORMAL_RADIUS_FACTOR * spacing)
    verts, faces, cols, dens = poisson(cloud.points, normals, cloud.colors, p.depth)
    reach = p.trim_distance * max(spacing, poisson_cell(cloud.points, p.depth))
    near = near_input(verts, cloud.points, reach) if p.trim_distance > 0 else None
    keep, faces = trim(verts, faces, dens, p.trim_quantile, near)
    return (
        verts[keep].astype(np.float32),
        np.round(np.clip(cols[keep], 0, 1) * 255).astype(np.uint8),
        faces.astype(np.int32),
    )


@dataclass(frozen=True)
class PoissonMeshParams(CloudParams):
    """Build parameters of `PoissonMesh`: the cloud's (`_cloud.CloudParams`), then Poisson's."""

    depth: int = param(8, "Poisson octree depth (finest grid at most 2^depth per side).", ge=4, le=12)
    trim_quantile: float = param(
        0.02, "Drop vertices below this quantile of the Poisson density.", ge=0.0, lt=1.0
    )
    trim_distance: float = param(
        2.0,
        "Drop vertices farther from the cloud than this many point spacings (the larger of the "
        "cloud's median spacing and the finest Poisson cell); 0 keeps them.",
        ge=0.0,
        le=100.0,
    )


class PoissonMesh(Representation[PoissonMeshParams]):
    """Screened Poisson mesh of the filtered, camera-oriented ray-cast cloud, trimmed to the
    surface near the input (see the module docstring).

    Query: a point is inside when the majority of OCCUPANCY_RAYS (9) rays from it, along the
    fixed, evenly spread OCCUPANCY_DIRS, cross the mesh an odd number of times (Open3D
    `RaycastingScene.count_intersections`), so the answer is 0 or 1. The trimmed mesh is
    open where no camera looked (under the object, the hidden side of a thin part), so a ray
    can leave through a hole and miscount: inside and outside of an open mesh are not
    defined, and the vote is what this map answers there. A wrong answer needs five of the
    nine rays to escape; a point below an open sheet (the unseen underside of a table top)
    is outside when most of its rays do not pass through the sheet. On the same trimmed
    meshes (quick profile) this vote scores occupancy IoU 0.69 on the table and 0.92 on R2D2
    of the module docstring, against 0.13 and 0.77 for Open3D's
    `compute_occupancy(nsamples=3)` that it replaced, at about 3.5 times its CPU time (3.5 s
    against 0.9 s for 1M points on R2D2's mesh, 2-core AMD EPYC). `query_reference` is the
    same vote in plain NumPy.
    """

    name: ClassVar[str] = "poisson_mesh"
    description: ClassVar[str] = (
        "Screened Poisson mesh of the ray-cast cloud, trimmed to the input (binary PLY)"
    )
    suffix: ClassVar[str] = ".ply"
    resources = Resources(memory_bytes=1 << 30)

    Params = PoissonMeshParams
    #: smoke: depth 6 (the 32x32 fixtures have few points); quick and paper: the defaults
    profiles: ClassVar[Profiles] = {"smoke": {"depth": 6}}
    #: `repbench sweep --rate-distortion`: the Poisson octree depth
    rate_distortion = RateDistortion("depth", (6, 7, 8, 9))

    def __init__(self, params: PoissonMeshParams | None = None) -> None:
        super().__init__(params)
        self._vertices: NDArray[np.float32] = np.zeros((0, 3), np.float32)
        self._colors: NDArray[np.uint8] = np.zeros((0, 3), np.uint8)
        self._faces: NDArray[np.int32] = np.zeros((0, 3), np.int32)
        self.background: NDArray[np.float32] = np.ones(3, np.float32)
        self._scene: Any = None
        self._acc: CloudAccumulator | None = None
        self._stale = False  # frames were integrated since the mesh was solved
        self._gate: FrameGate | None = None

    @property
    def vertices(self) -> NDArray[np.float32]:
        """(V, 3) float32 mesh vertices, metres (solved from the frames so far)."""
        self._sync()
        return self._vertices

    @property
    def colors(self) -> NDArray[np.uint8]:
        """(V, 3) uint8 vertex colours."""
        self._sync()
        return self._colors

    @property
    def faces(self) -> NDArray[np.int32]:
        """(F, 3) int32 triangles."""
        self._sync()
        return self._faces

    def build(self, captures: CaptureSet) -> None:
        """Integrate every train frame, then solve: cloud, oriented normals, Poisson, trim
        (see the module docstring).

        Raises:
            InputError: no valid depth pixels, or too few points left to mesh.
        """
        if not has_depth(captures):
            raise InputError(
                f"poisson_mesh: the capture has no valid depth pixels in its {captures.train_set().num_views} "
                "train views (all depth is NaN or <= 0): nothing to mesh"
            )
        integrate_all(self, captures)
        assert self._acc is not None  # begun by integrate_all
        kept = len(self._acc.cloud().points)
        if kept < 4:
            raise InputError(f"only {kept} points survive filtering: too few to mesh")
        self._sync()

    def begin(self, header: CaptureSet) -> None:
        """Start an empty cloud (and mesh) over `header.bounds` with `header.background`."""
        self._acc = self.params.accumulator(header.bounds)
        self._gate = FrameGate(header)
        self.background = header.background.astype(np.float32)
        self._set(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.int32))

    def integrate(self, frame: Frame) -> None:
        """Add one frame's depth points to the cloud; the mesh is re-solved when next asked for.

        Raises:
            InputError: `begin` was not called, or the frame is unusable (names it and the field).
        """
        if self._gate is None or self._acc is None:
            raise InputError("poisson_mesh: integrate() before begin()")
        self._gate.check(frame)
        self._acc.add_frame(frame)  # raises before any change
        self._stale = True
        self._gate.accept(frame)

    def _sync(self) -> None:
        """Solve the mesh of the cloud so far when frames came since the last solve."""
        if self._stale and self._acc is not None:
            self._set(*mesh_cloud(self._acc.cloud(), self._acc.voxel_size, self.params))

    def _set(
        self, vertices: NDArray[np.float32], colors: NDArray[np.uint8], faces: NDArray[np.int32]
    ) -> None:
        self._vertices, self._colors, self._faces = vertices, colors, faces
        self._scene = None
        self._stale = False

    # --------------------------------------------------------------------- files
    def _elements(self) -> list[tuple[str, NDArray[Any]]]:
        return [("vertex", vertex_array(self.vertices, self.colors))]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Binary PLY: float32 xyz + uchar rgb vertices, int32 triangles; background in a comment."""
        return write_ply(path, self._elements(), self.faces, comments=(background_comment(self.background),))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read any PLY with a `vertex` element (x, y, z; colours optional) and triangle faces.

        A mesh Open3D, trimesh or MeshLab re-saved loads (see `_ply.read_ply`).
        """
        ply = read_ply(path, {"face": {"vertex_indices": 3, "vertex_index": 3}})
        points, colors = points_and_colors(ply)
        rep = cls()
        faces = triangles(ply, len(points))
        # `element face 0` over vertices: nothing to render, query or measure; no vertices and
        # no faces is the empty map a stream saves before its first frame with depth
        if not len(faces) and len(points):
            raise InputError(f"{ply.name}: the mesh has no triangles")
        rep._set(points, colors, faces)
        rep.background = parse_background(ply.name, ply.comments)
        return rep

    def size(self) -> int:
        """The saved file's bytes, computed from the vertex and face counts."""
        return ply_size(self._elements(), len(self.faces), (background_comment(self.background),))

    # --------------------------------------------------------------------- queries
    def _raycasting_scene(self) -> Any:
        self._sync()
        if self._scene is None:
            self._scene = raycasting_scene(self.vertices, self.faces)
        return self._scene

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Inside (1) or outside (0) by a 9-ray parity vote (see the class docstring).

        Nine BVH ray casts through the whole mesh per point: the slowest occupancy query of
        the explicit maps, and kept so: a shortcut through a cached grid (corners that agree
        and no surface in the cell) is exact only for a watertight mesh, where parity is
        constant between surfaces; this mesh is open where no camera looked, and the parity
        of a ray that leaves through a hole changes across the hole's shadow, away from any
        surface, where such a grid would answer wrongly without knowing it.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32, each 0 or 1.
        """
        import open3d as o3d

        pts = check_points(points)
        if len(pts) == 0 or len(self.faces) == 0:
            return np.zeros(len(pts), np.float32)
        scene = self._raycasting_scene()
        votes = np.zeros(len(pts), np.int32)
        rays = np.empty((min(len(pts), QUERY_CHUNK), 6), np.float32)
        for s in range(0, len(pts), QUERY_CHUNK):
            chunk = pts[s : s + QUERY_CHUNK]
            r = rays[: len(chunk)]
            r[:, :3] = chunk
            for d in OCCUPANCY_DIRS:
                r[:, 3:] = d
                hits = scene.count_intersections(o3d.core.Tensor.from_numpy(r)).numpy()
                votes[s : s + len(chunk)] += hits.reshape(-1) % 2
        return (votes * 2 > OCCUPANCY_RAYS).astype(np.float32)

    def query_reference(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Majority of parity votes along OCCUPANCY_DIRS in plain NumPy (slow: a few hundred points)."""
        pts = check_points(points)
        if len(pts) == 0 or len(self.faces) == 0:
            return np.zeros(len(pts), np.float32)
        pts32 = pts.astype(np.float32).astype(np.float64)  # what the fast path sees
        votes = np.zeros(len(pts32), np.int64)
        for d in OCCUPANCY_DIRS:
            votes += parity_occupancy(self.vertices, self.faces, pts32, d)
        return (votes * 2 > OCCUPANCY_RAYS).astype(np.float32)

    # --------------------------------------------------------------------- capabilities
    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Ray-cast every pixel; colour is the barycentric mix of the hit triangle's vertex colours.

        Rays use `Camera.rays()` directions (scaled so t is depth), so `t_hit` is the depth.
        """
        scene = self._raycasting_scene() if len(self.faces) else None
        return render_mesh(scene, self.faces, self.colors, camera, self.background)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """`n` points on the mesh, area-weighted, seed SEED (`core.geometry.sample_surface`).

        An empty mesh (no frame with depth integrated yet) gives (0, 3).

        Raises:
            InputError: the mesh has faces but no area.
        """
        if len(self.faces) == 0:
            return np.zeros((0, 3), np.float32)
        return sample_surface(self.vertices, self.faces, n, SEED, "the mesh").astype(np.float32)

    # --------------------------------------------------------------------- distance
    #: unsigned: the trimmed mesh is open where no camera looked (not watertight), and Open3D's
    #: `compute_signed_distance` takes the sign from ray parity, which such holes break
    distance_signed: ClassVar[bool] = False

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Unsigned distance to the nearest point of the mesh, metres: the fast path.

        `distance_exact` (Open3D `RaycastingScene.compute_distance`) sampled once on a
        lattice and interpolated (`_distance.SampledDistance`: 96 cells along the longest
        side of the mesh's box grown by a tenth, at most 8 nodes per triangle; made on the
        first distance query after a build or load). Exact within one cell of the mesh and
        outside the box; in between it overestimates by at most 0.375 cell and underestimates
        by at most 0.87 cell (the bound is derived in `SampledDistance`). `distance_reference` is the exact one in NumPy.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 metres, >= 0; +inf everywhere while the mesh is empty (no frame with
            depth integrated yet: no obstacle is known).

        Raises:
            InputError: `points` not (N, 3) or not finite.
        """
        pts = check_points(points)
        if len(self.faces) == 0:
            return np.full(len(pts), np.inf, np.float32)
        if len(pts) == 0:
            return np.zeros(0, np.float32)
        return self._sampled()(pts)

    def distance_exact(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """The exact distance: Open3D `RaycastingScene.compute_distance` on the scene `query`
        and `render` use (float32)."""
        import open3d as o3d

        pts = check_points(points)
        self._check_mesh()
        q = o3d.core.Tensor.from_numpy(np.ascontiguousarray(pts, np.float32))
        d = self._raycasting_scene().compute_distance(q).numpy()
        return np.ascontiguousarray(d, np.float32).reshape(len(pts))

    def _sampled(self) -> SampledDistance:
        """The mesh's `SampledDistance`, kept until the mesh changes."""

        def make() -> SampledDistance:
            lo, hi = sampled_box(self.vertices)
            budget = node_budget(len(self.faces), NODES_PER_TRIANGLE)
            return SampledDistance(self.distance_exact, lo, hi, max_nodes=budget)

        return cached_field(self, (self.vertices, self.faces), make)

    def _check_mesh(self) -> None:
        if len(self.faces) == 0:
            raise InputError(
                "poisson_mesh: the mesh has no triangle; there is no surface to measure a distance to"
            )

    def distance_reference(self, points: NDArray[np.floating]) -> NDArray[np.float64]:
        """Closest-point distance to every triangle in NumPy (`_distance.mesh_distance_reference`),
        on the float32 points the fast path sees (slow: a few hundred points)."""
        pts = check_points(points).astype(np.float32).astype(np.float64)
        self._check_mesh()
        return mesh_distance_reference(self.vertices, self.faces, pts)


@hookimpl
def repbench_register_representations(registry: Any) -> None:
    """Register `PoissonMesh`."""
    registry.add(PoissonMesh)
