"""What the viewer draws for one saved map: display geometry read from the map's open format.

The plugin's own loader (through the registry) is the gate: a file it refuses is refused here
too (a wrong kind, a corrupt file). What is then drawn comes from the same file read by its
open, documented format, as MeshLab, octovis or a splat viewer would read it, so the bench
needs to know no plugin and a third-party map in one of these formats is drawn the same way:

- PLY with a `face` element: a triangle mesh with its vertex colours (Poisson).
- PLY whose `vertex` element has the 3DGS properties (f_dc_0..2, opacity, scale_0..2,
  rot_0..3): Gaussian splats (centres, covariances, degree-0 colours, opacities).
- PLY in Open3D's VoxelGrid layout (one-row `origin` and `voxel_size` elements, integer
  vertex indices): occupied voxels as boxes of their true edge.
- any other PLY with x, y, z: points (and their colours, grey without).
- an OctoMap `.ot` / `.bt` stream: occupied leaves as boxes of their true size and colour
  (free space optional), read with octomap-python after the plugin's loader validated it.
- an `.npz` holding `mesh_vertices` (V, 3), `mesh_faces` (F, 3) and optionally `mesh_colors`
  (V, 3) uint8 (the TSDF's extracted mesh): that mesh.
- anything else (network weights): what it can show honestly, a density iso-surface, marching
  cubes (Open3D's) at occupancy 0.5 over the map's own `query` on a grid over the bounds; the
  layer's label says so.

Large layers are decimated for display (the file is never changed) and the label states the
count shown and the count in the file.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.errors import InputError

#: the most points, triangles, boxes or splats one layer shows (decimated above)
MAX_POINTS = 300_000
MAX_TRIANGLES = 400_000
MAX_BOXES = 150_000
MAX_SPLATS = 300_000
#: cells per axis of the grid the iso-surface of a map without drawable geometry is taken on
ISO_GRID = 64
#: the occupancy the iso-surface is drawn at ("more likely occupied than free")
ISO_LEVEL = 0.5
#: points queried at once (bounds the memory of a network's query)
QUERY_CHUNK = 1 << 16
GREY = np.array([170, 170, 170], np.uint8)
SEED = 0
_GS_PROPS = ("f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0")
#: 3DGS stores colour as the degree-0 spherical-harmonic coefficient: rgb = 0.5 + C0 * f_dc
SH_C0 = 0.28209479177387814


@dataclass
class Layer:
    """One map's display geometry, world frame, metres.

    Attributes:
        kind: "points", "mesh", "boxes" or "splats".
        what: what is drawn, e.g. "points" (`label` adds the counts and `detail`).
        positions: (N, 3) float32 points, mesh vertices, box centres or splat centres.
        colors: (N, 3) uint8 colours of the points, vertices, boxes or splats.
        faces: (F, 3) int32 triangles ("mesh" only).
        sizes: (N,) float32 box edge lengths ("boxes" only).
        covariances: (N, 3, 3) float32 ("splats" only).
        opacities: (N, 1) float32 in [0, 1] ("splats" only).
        point_size: the drawn point size in metres ("points" only).
        shown, total: how many elements are drawn and how many the file holds.
        free: (M, 3) float32 centres and (M,) sizes of free leaves (an octree), or None.
    """

    kind: str
    what: str
    positions: NDArray[np.float32]
    colors: NDArray[np.uint8]
    faces: NDArray[np.int32] | None = None
    sizes: NDArray[np.float32] | None = None
    covariances: NDArray[np.float32] | None = None
    opacities: NDArray[np.float32] | None = None
    point_size: float = 0.01
    shown: int = 0
    total: int = 0
    free: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None
    notes: list[str] = field(default_factory=list)
    #: said after the counts, e.g. a box layer's edge lengths
    detail: str = ""

    @property
    def label(self) -> str:
        """What is drawn and how many, e.g. "points: 12,000 of 48,210 shown (decimated ...)"."""
        text = _counted(self.what, self.shown, self.total)
        return f"{text}; {self.detail}" if self.detail else text

    def nbytes(self) -> int:
        """Bytes of the arrays this layer sends to a browser (what a page export holds)."""
        arrays: list[NDArray[Any] | None] = [
            self.positions,
            self.colors,
            self.faces,
            self.sizes,
            self.covariances,
            self.opacities,
        ]
        return int(sum(a.nbytes for a in arrays if a is not None))


def _sample(n: int, keep: int) -> NDArray[np.int64]:
    """Sorted indices of `keep` of `n` elements, the same on every call (seeded)."""
    if n <= keep:
        return np.arange(n, dtype=np.int64)
    return np.sort(np.random.default_rng(SEED).choice(n, keep, replace=False)).astype(np.int64)


def _counted(what: str, shown: int, total: int) -> str:
    if total == 0:
        return f"{what}: none (nothing to draw)"
    if shown == total:
        return f"{what}: {total:,}"
    return f"{what}: {shown:,} of {total:,} shown (decimated for display; the file is unchanged)"


# ------------------------------------------------------------------------------- PLY
def _read_ply(path: Path) -> Any:
    import plyfile

    try:
        return plyfile.PlyData.read(str(path))
    except Exception as exc:  # plyfile raises several types on a bad body
        raise InputError(f"{path}: not a readable PLY file ({type(exc).__name__}: {exc})") from None


def _rgb(vertex: Any, n: int) -> NDArray[np.uint8]:
    names = vertex.data.dtype.names or ()
    for keys in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        if all(k in names for k in keys):
            cols = np.stack([np.asarray(vertex[k]) for k in keys], -1)
            if cols.dtype.kind == "f":  # some writers store colour as float in [0, 1]
                cols = np.clip(cols * 255.0 + 0.5, 0, 255)
            return np.asarray(cols, np.uint8).reshape(n, 3)
    return np.tile(GREY, (n, 1))


def _xyz(vertex: Any) -> NDArray[np.float64]:
    return np.stack([np.asarray(vertex[k], np.float64) for k in ("x", "y", "z")], -1)


def ply_layer(path: Path) -> Layer:
    """The display geometry of a PLY file (see the module docstring for the four layouts).

    Raises:
        InputError: not a PLY file plyfile can read, or no `vertex` x, y, z.
    """
    ply = _read_ply(path)
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise InputError(f"{path}: the PLY file has no vertex element")
    vertex = ply["vertex"]
    props = vertex.data.dtype.names or ()
    if not all(k in props for k in ("x", "y", "z")):
        raise InputError(f"{path}: the PLY vertex element has no x, y, z")
    if all(k in props for k in _GS_PROPS):
        return _splat_layer(vertex)
    if "origin" in names and "voxel_size" in names:
        return _voxel_layer(ply, vertex, path)
    xyz = _xyz(vertex)
    colors = _rgb(vertex, len(xyz))
    if "face" in names and ply["face"].count > 0:
        return _mesh_layer(xyz, _faces(ply["face"], len(xyz), path), colors, "mesh triangles")
    return points_layer(xyz, colors, "points")


def _faces(face: Any, n_vertices: int, path: Path) -> NDArray[np.int32]:
    key = next((k for k in ("vertex_indices", "vertex_index") if k in (face.data.dtype.names or ())), None)
    if key is None:
        raise InputError(f"{path}: the PLY face element has no vertex_indices")
    lists = face[key]
    tris = [np.asarray(f, np.int64) for f in lists]
    if not all(len(t) == 3 for t in tris):
        # fan-triangulate polygons (a file re-saved by MeshLab may hold quads)
        tris = [np.stack([t[[0, i, i + 1]] for i in range(1, len(t) - 1)]) for t in tris if len(t) >= 3]
        faces = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    else:
        faces = np.stack(tris) if tris else np.zeros((0, 3), np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError(f"{path}: a face indexes a vertex outside 0..{n_vertices - 1}")
    return faces.astype(np.int32)


def points_layer(xyz: NDArray[np.floating], colors: NDArray[np.uint8], what: str) -> Layer:
    """Points drawn as squares about one point spacing wide (the median nearest-neighbour
    distance of a sample), decimated above `MAX_POINTS`."""
    from scipy.spatial import cKDTree

    total = len(xyz)
    keep = _sample(total, MAX_POINTS)
    pts = np.asarray(xyz, np.float32)[keep]
    size = 0.01
    if len(pts) >= 2:
        probe = pts[_sample(len(pts), 2000)]
        d, _ = cKDTree(pts).query(probe, k=2)
        spacing = float(np.median(d[:, 1]))
        if spacing > 0:
            size = spacing * 1.5
    return Layer("points", what, pts, colors[keep], point_size=size, shown=len(keep), total=total)


def _mesh_layer(
    vertices: NDArray[np.floating],
    faces: NDArray[np.int32],
    colors: NDArray[np.uint8],
    what: str,
    max_triangles: int = MAX_TRIANGLES,
    total: int | None = None,
) -> Layer:
    """A triangle mesh, reduced by Open3D's quadric decimation above `max_triangles`; `total`
    is the file's triangle count (default: `len(faces)`)."""
    total = len(faces) if total is None else total
    v, f, c = np.asarray(vertices, np.float32), faces, colors
    if len(faces) > max_triangles:
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v.astype(np.float64)), o3d.utility.Vector3iVector(f)
        )
        mesh.vertex_colors = o3d.utility.Vector3dVector(c.astype(np.float64) / 255.0)
        small = mesh.simplify_quadric_decimation(max_triangles)
        v = np.asarray(small.vertices, np.float32)
        f = np.asarray(small.triangles, np.int32)
        c = np.clip(np.asarray(small.vertex_colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return Layer("mesh", what, v, c, faces=f, shown=len(f), total=total)


def _splat_layer(vertex: Any) -> Layer:
    """3DGS Gaussians: covariance R S S^T R^T from log scales and (w, x, y, z) quaternions,
    colour from the degree-0 coefficient, opacity the sigmoid of the stored logit."""
    total = vertex.count
    keep = _sample(total, MAX_SPLATS)
    means = _xyz(vertex)[keep]
    scales = np.exp(np.stack([np.asarray(vertex[f"scale_{i}"], np.float64) for i in range(3)], -1)[keep])
    q = np.stack([np.asarray(vertex[f"rot_{i}"], np.float64) for i in range(4)], -1)[keep]
    q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    w, x, y, z = q.T
    rot = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )
    rs = rot * scales[:, None, :]
    cov = rs @ rs.transpose(0, 2, 1)
    dc = np.stack([np.asarray(vertex[f"f_dc_{i}"], np.float64) for i in range(3)], -1)[keep]
    rgb = np.clip(0.5 + SH_C0 * dc, 0.0, 1.0)
    opacity = 1.0 / (1.0 + np.exp(-np.asarray(vertex["opacity"], np.float64)[keep]))
    return Layer(
        "splats",
        "Gaussian splats",
        means.astype(np.float32),
        (rgb * 255.0 + 0.5).astype(np.uint8),
        covariances=cov.astype(np.float32),
        opacities=opacity.astype(np.float32)[:, None],
        shown=len(keep),
        total=total,
    )


def _voxel_layer(ply: Any, vertex: Any, path: Path) -> Layer:
    """Open3D's VoxelGrid PLY: centre = origin + (index + 0.5) * voxel_size."""
    origin = np.array([float(np.asarray(ply["origin"][k])[0]) for k in ("x", "y", "z")])
    voxel = float(np.asarray(ply["voxel_size"]["val"])[0])
    if not (np.isfinite(origin).all() and np.isfinite(voxel) and voxel > 0):
        raise InputError(f"{path}: voxel origin {origin.tolist()} and size {voxel} must be finite, > 0")
    centres = origin + (_xyz(vertex) + 0.5) * voxel
    colors = _rgb(vertex, len(centres))
    return boxes_layer(centres, np.full(len(centres), voxel), colors, "voxels")


def boxes_layer(
    centres: NDArray[np.floating], sizes: NDArray[np.floating], colors: NDArray[np.uint8], what: str
) -> Layer:
    """Cells drawn as instanced cubes of their true edge, decimated above `MAX_BOXES`."""
    total = len(centres)
    keep = _sample(total, MAX_BOXES)
    edge = np.asarray(sizes, np.float32)[keep]
    detail = ""
    if len(edge):
        lo, hi = float(edge.min()), float(edge.max())
        detail = f"edge {lo * 100:.3g} cm" if lo == hi else f"edges {lo * 100:.3g}-{hi * 100:.3g} cm"
    return Layer(
        "boxes",
        what,
        np.asarray(centres, np.float32)[keep],
        colors[keep],
        sizes=edge,
        shown=len(keep),
        total=total,
        detail=detail,
    )


# ------------------------------------------------------------------------------- others
def octomap_layer(path: Path, *, free_space: bool = False) -> Layer:
    """Occupied leaves of an OctoMap `.ot` (ColorOcTree, coloured) or `.bt` (grey) stream.

    Call only after the plugin's loader accepted the file: OctoMap's reader recurses on the
    stream's child flags and trusts them.
    """
    import octomap

    data = path.read_bytes()
    import tempfile

    colour = data.startswith(b"# Octomap OcTree file")
    with tempfile.TemporaryDirectory(prefix="repbench-view-") as tmp:
        copy = Path(tmp) / ("map.ot" if colour else "map.bt")
        copy.write_bytes(data)
        if colour:
            tree = octomap.ColorOcTree.read(str(copy).encode())
        else:
            tree = octomap.OcTree(0.1)
            if not tree.readBinary(str(copy).encode()):
                tree = None
    if tree is None:
        raise InputError(f"{path}: OctoMap could not read this file")
    centres, sizes, colors, free_c, free_s = [], [], [], [], []
    coloured = hasattr(tree, "averageNodeColor")
    for leaf in tree.begin_leafs():
        if tree.isNodeOccupied(leaf):
            centres.append(leaf.getCoordinate())
            sizes.append(leaf.getSize())
            colors.append(leaf.getColor() if coloured else tuple(GREY))
        elif free_space:
            free_c.append(leaf.getCoordinate())
            free_s.append(leaf.getSize())
    layer = boxes_layer(
        np.asarray(centres, np.float64).reshape(-1, 3),
        np.asarray(sizes, np.float64),
        np.asarray(colors, np.uint8).reshape(-1, 3),
        "occupied leaves",
    )
    if free_space:
        keep = _sample(len(free_c), MAX_BOXES)
        layer.free = (
            np.asarray(free_c, np.float32).reshape(-1, 3)[keep],
            np.asarray(free_s, np.float32)[keep],
        )
        layer.notes.append(_counted("free leaves", len(keep), len(free_c)))
    return layer


def npz_mesh_layer(path: Path) -> Layer | None:
    """The mesh an `.npz` map carries (`mesh_vertices`, `mesh_faces`, `mesh_colors`), or None
    when it has none. Loaded with `allow_pickle=False`; only those members are read."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            if not {"mesh_vertices", "mesh_faces"} <= set(npz.files):
                return None
            v = np.asarray(npz["mesh_vertices"], np.float32)
            f = np.asarray(npz["mesh_faces"], np.int64)
            c = np.asarray(npz["mesh_colors"], np.uint8) if "mesh_colors" in npz.files else None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from None
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{path}: mesh_vertices {v.shape} and mesh_faces {f.shape} must be (N, 3)")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(f"{path}: mesh_faces index a vertex outside 0..{len(v) - 1}")
    if c is None or c.shape != v.shape:
        c = np.tile(GREY, (len(v), 1))
    return _mesh_layer(v, f.astype(np.int32), c, "mesh triangles")


def iso_surface_layer(rep: Any, bounds: NDArray[np.float64], grid: int = ISO_GRID) -> Layer:
    """The iso-surface `query == ISO_LEVEL` of a map, by marching cubes over a cube grid.

    The grid is `grid` cells along the longest side of `bounds` (a cube holding them: Open3D's
    uniform volume is a cube); occupancy is asked at the cell centres, and the mesh is
    Open3D's marching cubes of `ISO_LEVEL - occupancy` (positive where free). The colour is a
    flat grey: the occupancy field has none.
    """
    import open3d as o3d

    lo, hi = np.asarray(bounds, np.float64)
    side = float((hi - lo).max())
    if not (np.isfinite(side) and side > 0):
        raise InputError(f"the scene bounds {np.asarray(bounds).tolist()} are empty: no grid to query")
    centre = (lo + hi) / 2
    origin = centre - side / 2
    cell = side / grid
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = origin + (idx + 0.5) * cell
    occ = np.concatenate(
        [np.asarray(rep.query(pts[i : i + QUERY_CHUNK]), np.float64) for i in range(0, len(pts), QUERY_CHUNK)]
    )
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=side,
        resolution=grid,
        sdf_trunc=cell,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=origin,
    )
    # Open3D's volume orders voxels with z fastest ([ix, iy, iz] C order), as idx above
    values = np.stack([np.clip(ISO_LEVEL - occ, -1.0, 1.0), np.ones_like(occ)], -1)
    volume.inject_volume_tsdf(o3d.utility.Vector2dVector(values))
    mesh = volume.extract_triangle_mesh()
    v = np.asarray(mesh.vertices, np.float32)
    f = np.asarray(mesh.triangles, np.int32)
    layer = _mesh_layer(v, f, np.tile(GREY, (len(v), 1)), "density iso-surface triangles")
    layer.detail = (
        f"marching cubes at occupancy {ISO_LEVEL} over the map's query on a {grid}^3 grid "
        f"({cell * 100:.3g} cm cells); not the map's own geometry, which its file does not hold"
    )
    if not len(f):
        layer.notes.append(f"the map's query is below {ISO_LEVEL} everywhere on the grid: no surface")
    return layer


def map_layer(path: Path, rep: Any, bounds: NDArray[np.float64] | None, *, free_space: bool = False) -> Layer:
    """The display geometry of one saved map that its plugin's loader accepted (`rep`).

    Raises:
        InputError: the file cannot be read by its format, or a map drawn from its `query`
            has no bounds to query over.
    """
    suffix = path.suffix.lower()
    with path.open("rb") as f:
        head = f.read(64)
    if head.startswith(b"ply"):
        return ply_layer(path)
    if head.startswith(b"# Octomap OcTree"):
        return octomap_layer(path, free_space=free_space)
    if suffix == ".npz":
        mesh = npz_mesh_layer(path)
        if mesh is not None:
            return mesh
    if bounds is None:
        raise InputError(
            f"{path}: this map is drawn as an iso-surface of its query, which needs the scene "
            "bounds: pass --captures with the capture folder it was built from"
        )
    return iso_surface_layer(rep, bounds)


def shrink(layer: Layer, fraction: float) -> Layer:
    """A copy of `layer` keeping about `fraction` of its elements (for a size-capped page).

    Points, boxes and splats keep a seeded sample; a mesh is reduced by quadric decimation.
    The label states the new count against the file's.
    """
    if fraction >= 1.0:
        return layer
    if layer.kind == "mesh":
        assert layer.faces is not None
        keep_faces = max(1, int(len(layer.faces) * fraction))
        small = _mesh_layer(layer.positions, layer.faces, layer.colors, layer.what, keep_faces, layer.total)
        small.notes, small.detail = list(layer.notes), layer.detail
        return small
    keep = _sample(len(layer.positions), max(1, int(len(layer.positions) * fraction)))
    return Layer(
        layer.kind,
        layer.what,
        layer.positions[keep],
        layer.colors[keep],
        sizes=None if layer.sizes is None else layer.sizes[keep],
        covariances=None if layer.covariances is None else layer.covariances[keep],
        opacities=None if layer.opacities is None else layer.opacities[keep],
        # fewer points drawn wider, so the surface still reads as one (spacing ~ 1 / sqrt(density))
        point_size=layer.point_size / np.sqrt(fraction) if layer.kind == "points" else layer.point_size,
        shown=len(keep),
        total=layer.total,
        notes=list(layer.notes),
        detail=layer.detail,
    )
