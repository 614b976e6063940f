"""Truncated signed distance field (TSDF) fused from the depth views, with an ESDF beyond the band.

The map robot arms and mobile bases build today (KinectFusion, voxblox, nvblox): every train
view's depth (NaN -> 0, which Open3D skips) and colour is integrated into Open3D's tensor
`VoxelBlockGrid` (hashed blocks of `block_resolution`^3 voxels allocated around the depth
points; measured faster here than the legacy `ScalableTSDFVolume`, see
benchmarks/test_tsdf_bench.py). Our cameras are OpenGL camera-to-world; Open3D wants an
OpenCV world-to-camera extrinsic, so the extrinsic is `inv(c2w @ diag(1, -1, -1, 1))`.

Open3D samples the TSDF at grid points: voxel (block b, local l) holds the value at world
`(b * r + l) * voxel_size`, in units of the truncation distance (`tsdf * trunc` is metres,
positive in front of the surface, clamped to [-1, 1]). The NumPy arrays that answer (the
blocks, the mesh, and a dense copy over the scene bounds and every block for queries,
distances and the ESDF) are derived from the grid when first asked for after new frames.

Online (`core.incremental.Incremental`): `begin` makes an empty grid over the header's bounds,
`integrate` fuses one frame (Open3D's `integrate`, a cost set by the frame and the blocks it
touches, not by the map), and the derived arrays are recomputed lazily, so a query between
frames pays for the mesh extraction and the ESDF of the map so far. `build` is `integrate_all`
of the train frames (then the derivation), so the online map after the last frame is the
batch map exactly. Before any frame with depth every voxel is unknown: query 0.5, distance
+inf, no mesh.

File (`.npz`, `np.savez_compressed`, loads with `allow_pickle=False`; no object arrays):
`magic` "repbench.tsdf", `version` 1, scalars `voxel_size` (m), `trunc_voxels`,
`block_resolution`, `depth_max` (m), `weight_threshold`; `bounds` (2, 3) float64,
`background` (3,) float32; `block_keys` (B, 3) int32, `tsdf` (B, r, r, r) float16 (units
of the truncation distance), `weight` (B, r, r, r) float16 (observation counts, exact in
float16 up to 2048), `color` (B, r, r, r, 3) uint8; and the extracted marching-cubes mesh
`mesh_vertices` (V, 3) float32, `mesh_faces` (F, 3) int32, `mesh_colors` (V, 3) uint8, saved
in the same file, so `size()` (the file's bytes) counts the mesh.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.geometry import sample_surface
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import Frame, FrameGate, integrate_all
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.core.resources import Resources
from repbench.plugins._grid import grid_lookup, scene_length, trilinear
from repbench.plugins._raycast import raycasting_scene, render_mesh

MAGIC = "repbench.tsdf"
VERSION = 1
#: occupancy of a voxel never observed (or below the weight threshold), as the octree's
UNKNOWN = 0.5
#: the dense query/ESDF grid may hold at most this many voxels (memory and EDT time bound)
MAX_DENSE_VOXELS = 2**25
#: a loaded file's dense grid may hold at most this many times its stored voxels (or
#: LOAD_DENSE_FLOOR), so a small hostile file cannot make a huge grid through wide block keys
LOAD_DENSE_RATIO = 256
LOAD_DENSE_FLOOR = 2**22
#: deflate cannot expand a stored member by more than about 1032x; a larger declared array is hostile
MAX_DEFLATE_RATIO = 1100
#: a saved TSDF inflates to about 4x its file (the default R2D2 map: 3.6 MB from 0.87 MB; its
#: most compressible member, uniform colours, 97x): all members together may declare at most
#: this many times the file's size, or LOAD_BYTES_FLOOR, so a small file cannot ask for gigabytes
MAX_FILE_INFLATE_RATIO = 200
LOAD_BYTES_FLOOR = 64 * 2**20
#: and never more than a map at the dense limit can hold (tsdf, weight and colour per voxel,
#: twice for the blocks' rounding, and its mesh), whatever the file's size
MAX_LOAD_BYTES = 2 * MAX_DENSE_VOXELS * 64
#: OpenGL camera axes (y up, looking down -z) to OpenCV's (y down, looking down +z)
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
SEED = 0

_SCALARS = {
    "voxel_size": np.float64,
    "trunc_voxels": np.float64,
    "block_resolution": np.int64,
    "depth_max": np.float64,
    "weight_threshold": np.float64,
}


# ------------------------------------------------------------------------------- the map arrays
@dataclass(frozen=True)
class Blocks:
    """The integrated voxel blocks, sorted by key (exactly what the file holds).

    Attributes:
        keys: (B, 3) int32 block coordinates. tsdf: (B, r, r, r) float16 in [-1, 1], units of
        the truncation distance. weight: (B, r, r, r) float16 observation counts.
        color: (B, r, r, r, 3) uint8.
    """

    keys: NDArray[np.int32]
    tsdf: NDArray[np.float16]
    weight: NDArray[np.float16]
    color: NDArray[np.uint8]


@dataclass(frozen=True)
class Mesh:
    """The marching-cubes mesh: vertices (V, 3) float32 m, faces (F, 3) int32, colors (V, 3) uint8."""

    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    colors: NDArray[np.uint8]


def opencv_extrinsic(camera: Camera) -> NDArray[np.float64]:
    """(4, 4) OpenCV world-to-camera extrinsic (x right, y down, z forward) of an OpenGL camera."""
    return np.asarray(np.linalg.inv(camera.c2w @ GL_TO_CV), np.float64)


def intrinsic_matrix(camera: Camera) -> NDArray[np.float64]:
    """(3, 3) pinhole K. Open3D truncates the projected u to the pixel index, so pixel j covers
    [j, j+1) as in `Camera.project`: cx and cy are used as they are."""
    return np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])


def new_vbg(voxel: float, block_res: int) -> Any:
    """An empty Open3D `VoxelBlockGrid` with float32 tsdf, weight and colour (3) attributes."""
    import open3d

    o3d: Any = open3d  # Open3D's stubs reject NumPy arrays its pybind API takes
    return o3d.t.geometry.VoxelBlockGrid(
        ("tsdf", "weight", "color"),
        (o3d.core.float32, o3d.core.float32, o3d.core.float32),
        ((1), (1), (3)),
        voxel,
        block_res,
        1000,
    )


def integrate_view(
    vbg: Any,
    cam: Camera,
    depth: NDArray[np.floating],
    rgb: NDArray[np.uint8],
    depth_max: float,
    trunc_voxels: float,
) -> bool:
    """Fuse one view into `vbg`: depth (H, W) metres (NaN -> 0, Open3D's "no measurement"),
    colour float32 in [0, 1]. A view with no depth in (0, depth_max] is skipped (a base's camera
    facing away sees only sky). Returns whether anything was integrated."""
    import open3d

    o3d: Any = open3d
    z = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    used = (z > 0) & (z <= depth_max)
    if not used.any():
        return False
    dimg = o3d.t.geometry.Image(o3d.core.Tensor(z))
    color = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(rgb, np.float32) / 255.0))
    k = o3d.core.Tensor(intrinsic_matrix(cam))
    e = o3d.core.Tensor(opencv_extrinsic(cam))
    coords = _touched_blocks(vbg, cam, z, used, k, e, depth_max, trunc_voxels)
    vbg.integrate(coords, dimg, color, k, e, 1.0, depth_max, trunc_voxels)
    return True


def integrate_vbg(
    train: CaptureSet, voxel: float, block_res: int, trunc_voxels: float, depth_max: float
) -> Any:
    """Integrate every view of `train`, in its order, into a new `VoxelBlockGrid` (`integrate_view`)."""
    vbg = new_vbg(voxel, block_res)
    for i, cam in enumerate(train.cameras):
        integrate_view(vbg, cam, train.depth[i], train.rgb[i], depth_max, trunc_voxels)
    return vbg


def _touched_blocks(
    vbg: Any,
    cam: Camera,
    z: NDArray[np.float32],
    used: NDArray[np.bool_],
    k: Any,
    e: Any,
    depth_max: float,
    trunc_voxels: float,
) -> Any:
    """The block coordinates one view's depth `z` (H, W) metres touches, for `integrate`.

    Open3D's depth-image overload reads only every 4th pixel of every 4th row (its fixed
    stride) and aborts when none of those is valid: a small or mostly empty view (a base's
    camera that sees a table's edge in 40 of 1024 pixels). Then the blocks come from the
    world points of every `used` pixel (the point-cloud overload) instead.
    """
    import open3d

    o3d: Any = open3d
    try:
        return vbg.compute_unique_block_coordinates(
            o3d.t.geometry.Image(o3d.core.Tensor(z)), k, e, 1.0, depth_max, trunc_voxels
        )
    except RuntimeError:  # "No block is touched in TSDF volume"
        origins, dirs = cam.rays()
        flat = used.reshape(-1)
        pts = origins[flat] + dirs[flat] * z.reshape(-1)[flat, None].astype(np.float64)
        return vbg.compute_unique_block_coordinates(
            o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32))), trunc_voxels
        )


def _legacy_frames(train: CaptureSet, depth_max: float) -> Iterator[tuple[Any, Any, NDArray[np.float64]]]:
    """Per view of `train`: the legacy RGBDImage (uint8 colour, float32 metres, NaN -> 0),
    its `PinholeCameraIntrinsic` and OpenCV extrinsic."""
    import open3d

    o3d: Any = open3d  # Open3D's stubs reject NumPy arrays its pybind API takes

    for i, cam in enumerate(train.cameras):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(train.rgb[i])),
            o3d.geometry.Image(np.nan_to_num(train.depth[i], nan=0.0).astype(np.float32)),
            depth_scale=1.0,
            depth_trunc=depth_max,
            convert_rgb_to_intensity=False,
        )
        # the legacy pipeline puts pixel j's centre at j, ours at j + 0.5
        intr = o3d.camera.PinholeCameraIntrinsic(
            cam.width, cam.height, cam.fx, cam.fy, cam.cx - 0.5, cam.cy - 0.5
        )
        yield rgbd, intr, opencv_extrinsic(cam)


def integrate_legacy(
    train: CaptureSet, voxel: float, block_res: int, trunc_voxels: float, depth_max: float
) -> Any:
    """The same fusion with Open3D's legacy `ScalableTSDFVolume` (a benchmark path, not used).

    With Open3D 0.20 it integrates nothing, whatever the call: its `Integrate` picks the
    volume units to allocate from `CreateFromDepthImage(depth, ..., 1000.0, 1000.0, stride)`
    (a hard-coded depth scale) on the RGBDImage's depth, which is float metres, and this
    build divides float depth by that scale too, so the units are allocated 1/1000 of the way
    to the surface (at the camera) and the integration writes only there (tsdf +1, no
    surface). `benchmarks/tsdf_legacy_repro.py` shows it on one synthetic frame;
    `integrate_legacy_uniform` is the legacy pipeline that does integrate.
    """
    import open3d

    o3d: Any = open3d  # Open3D's stubs reject NumPy arrays its pybind API takes

    integ = o3d.pipelines.integration
    vol = integ.ScalableTSDFVolume(
        voxel_length=voxel,
        sdf_trunc=trunc_voxels * voxel,
        color_type=integ.TSDFVolumeColorType.RGB8,
        volume_unit_resolution=block_res,
    )
    for rgbd, intr, extrinsic in _legacy_frames(train, depth_max):
        vol.integrate(rgbd, intr, extrinsic)
    return vol


def integrate_legacy_uniform(
    train: CaptureSet, voxel: float, trunc_voxels: float, depth_max: float, bounds: NDArray[np.float64]
) -> Any:
    """The same fusion with Open3D's legacy `UniformTSDFVolume`: a dense cube of `voxel` cells
    over `bounds` (2, 3) grown by the band on every side (a benchmark path, not used: dense,
    so its memory grows with the cube of the scene's size)."""
    import open3d

    o3d: Any = open3d  # Open3D's stubs reject NumPy arrays its pybind API takes

    integ = o3d.pipelines.integration
    trunc = trunc_voxels * voxel
    lo = np.asarray(bounds[0], np.float64) - trunc
    res = int(np.ceil(((np.asarray(bounds[1]) - np.asarray(bounds[0])).max() + 2 * trunc) / voxel))
    vol = integ.UniformTSDFVolume(res * voxel, res, trunc, integ.TSDFVolumeColorType.RGB8, lo.reshape(3, 1))
    for rgbd, intr, extrinsic in _legacy_frames(train, depth_max):
        vol.integrate(rgbd, intr, extrinsic)
    return vol


def open3d_weight_threshold(weight_threshold: float) -> float:
    """The `weight_threshold` to hand `VoxelBlockGrid.extract_triangle_mesh` for ours.

    Ours keeps a voxel whose weight is >= the threshold (as `query` and `distance` do);
    Open3D's marching cubes keeps only weights strictly above its argument, so at the default
    1.0 every voxel seen by exactly one view (a room or a path seen once) held no mesh. The
    largest float32 below ours makes the two agree; 0 stays 0 (any observed voxel).
    """
    return float(np.nextafter(np.float32(weight_threshold), np.float32(0))) if weight_threshold > 0 else 0.0


def vbg_arrays(vbg: Any, weight_threshold: float) -> tuple[Blocks, Mesh]:
    """The grid's blocks (sorted by key, rounded to the file's dtypes) and its extracted mesh."""
    import open3d as o3d

    hm = vbg.hashmap()
    idx = hm.active_buf_indices().to(o3d.core.int64)
    keys = hm.key_tensor()[idx].numpy().astype(np.int32)
    order = np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))
    r = int(vbg.attribute("tsdf").shape[1])

    def attr(name: str, channels: int) -> NDArray[np.float32]:
        # a block's voxels are stored x fastest (index x + r * (y + r * z)): (B, z, y, x) in C
        # order, transposed here to [block, x, y, z] like the keys
        a = vbg.attribute(name)[idx].numpy().reshape(len(keys), r, r, r, channels)
        return np.ascontiguousarray(a.transpose(0, 3, 2, 1, 4)[order])

    blocks = Blocks(
        keys=np.ascontiguousarray(keys[order]),
        tsdf=attr("tsdf", 1)[..., 0].astype(np.float16),
        weight=attr("weight", 1)[..., 0].astype(np.float16),
        color=np.round(np.clip(attr("color", 3), 0, 1) * 255).astype(np.uint8),
    )
    if len(keys) == 0:  # Open3D's extraction refuses an empty hash map
        empty = np.zeros((0, 3), np.float32)
        return blocks, Mesh(empty, np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8))
    legacy = vbg.extract_triangle_mesh(weight_threshold=open3d_weight_threshold(weight_threshold)).to_legacy()
    v = np.asarray(legacy.vertices, np.float32)
    c = np.asarray(legacy.vertex_colors) if legacy.has_vertex_colors() else np.ones((len(v), 3))
    mesh = canonical_mesh(
        v,
        np.asarray(legacy.triangles, np.int64).reshape(-1, 3),
        np.round(np.clip(c, 0, 1) * 255).astype(np.uint8).reshape(-1, 3),
    )
    return blocks, mesh


def canonical_mesh(
    vertices: NDArray[np.float32], faces: NDArray[np.int64], colors: NDArray[np.uint8]
) -> Mesh:
    """The mesh in an order independent of Open3D's threads and hash map: vertices sorted by
    position, each face rotated to start at its smallest index (orientation kept), faces sorted.

    Args:
        vertices: (V, 3) float32. faces: (F, 3) int vertex indices. colors: (V, 3) uint8.
    """
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0]))
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    f = rank[faces]
    shift = np.argmin(f, axis=1)
    f = np.take_along_axis(f, (shift[:, None] + np.arange(3)) % 3, axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return Mesh(
        np.ascontiguousarray(vertices[order]), f.astype(np.int32), np.ascontiguousarray(colors[order])
    )


# ------------------------------------------------------------------------------- the dense index
@dataclass(frozen=True)
class DenseIndex:
    """Dense copies over one box of grid points, for constant-time lookups.

    Grid point (i, j, k) of the arrays is at world `(origin_index + (i, j, k)) * voxel`.

    Attributes:
        origin_index: (3,) int64 grid index of array element (0, 0, 0).
        voxel: voxel edge, metres.
        state: int8, -1 unobserved (or below the weight threshold), 0 observed in front of the
            surface, 1 observed behind it (inside).
        signed: float32 signed distance, metres: the TSDF inside the band, the signed ESDF
            beyond it (magnitude: the distance to the nearest surface grid point; sign: the
            TSDF's where observed, else that of the nearest observed grid point).
        surface: (S, 3) float64 world surface grid points (the ESDF's sources).
        observed: whether any grid point reached the weight threshold (False: an empty map,
            every query unknown, every distance +inf).
    """

    origin_index: NDArray[np.int64]
    voxel: float
    state: NDArray[np.int8]
    signed: NDArray[np.float32]
    surface: NDArray[np.float64]
    observed: bool = True


def dense_box(
    keys: NDArray[np.int32], block_res: int, bounds: NDArray[np.float64], voxel: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The grid-index box (origin, dims) that holds every block and the scene bounds, plus one
    voxel of margin."""
    lo = np.floor(bounds[0] / voxel).astype(np.int64) - 1
    hi = np.ceil(bounds[1] / voxel).astype(np.int64) + 2
    if len(keys):
        lo = np.minimum(lo, keys.min(0).astype(np.int64) * block_res - 1)
        hi = np.maximum(hi, (keys.max(0).astype(np.int64) + 1) * block_res + 1)
    return lo, hi - lo


def dense_index(
    blocks: Blocks,
    block_res: int,
    bounds: NDArray[np.float64],
    voxel: float,
    trunc_voxels: float,
    weight_threshold: float,
    what: str,
    limit: int = MAX_DENSE_VOXELS,
) -> DenseIndex:
    """Scatter the blocks into a dense box and compute the ESDF (scipy `distance_transform_edt`).

    No grid point at the weight threshold (no frame with depth yet) gives an empty index
    (`observed` False: all unknown, distances +inf).

    Raises:
        InputError: the box would exceed `limit` voxels (`what` names the file or the build).
    """
    from scipy import ndimage

    origin, dims = dense_box(blocks.keys, block_res, bounds, voxel)
    total = int(np.prod(dims))
    if total > limit:
        raise InputError(
            f"{what}: the dense distance grid would hold {total} voxels (> {limit}); "
            "block_keys or bounds span too much for the voxel_size"
        )
    tsdf = np.ones(tuple(dims), np.float32)
    weight = np.zeros(tuple(dims), np.float32)
    local = np.stack(np.meshgrid(*[np.arange(block_res)] * 3, indexing="ij"), -1).reshape(-1, 3)
    idx = (blocks.keys.astype(np.int64)[:, None, :] * block_res + local[None] - origin).reshape(-1, 3)
    flat = np.ravel_multi_index(idx.T, tuple(dims))
    tsdf.reshape(-1)[flat] = blocks.tsdf.reshape(-1)
    weight.reshape(-1)[flat] = blocks.weight.reshape(-1)
    observed = (weight > 0) & (weight >= weight_threshold)
    if not observed.any():
        state = np.full(tuple(dims), -1, np.int8)
        signed = np.full(tuple(dims), np.inf, np.float32)
        return DenseIndex(origin, voxel, state, signed, np.zeros((0, 3)), observed=False)
    state = np.where(observed, (tsdf < 0).astype(np.int8), np.int8(-1)).astype(np.int8)
    surf = _surface_points(tsdf, observed)
    trunc = trunc_voxels * voxel
    # nearest observed grid point of every grid point: its TSDF sign is the sign beyond the band
    _, near = ndimage.distance_transform_edt(~observed, return_distances=True, return_indices=True)
    sign = np.where(tsdf[tuple(near)] < 0, -1.0, 1.0).astype(np.float32)
    if surf.any():
        esdf = ndimage.distance_transform_edt(~surf, sampling=voxel).astype(np.float32)
    else:  # every observed voxel is on one side: nothing is nearer than the box
        esdf = np.full(tuple(dims), float(np.linalg.norm(dims) * voxel), np.float32)
    band = observed & (np.abs(tsdf) < 1.0)
    signed = np.where(band, tsdf * trunc, sign * np.maximum(esdf, trunc)).astype(np.float32)
    surface = (np.argwhere(surf) + origin) * voxel
    return DenseIndex(origin, voxel, state, signed, surface.astype(np.float64))


def _surface_points(tsdf: NDArray[np.float32], observed: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Observed grid points with an observed 6-neighbour of the other sign (a zero crossing)."""
    neg = tsdf < 0
    surf = np.zeros(tsdf.shape, bool)
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        cross = observed[tuple(a)] & observed[tuple(b)] & (neg[tuple(a)] != neg[tuple(b)])
        surf[tuple(a)] |= cross
        surf[tuple(b)] |= cross
    return surf


# ------------------------------------------------------------------------------- the plugin
@dataclass(frozen=True)
class TsdfParams(RepParams):
    """Build parameters of `Tsdf`."""

    voxel_fraction: float = param(
        1 / 128,
        "Voxel edge as a fraction of the bounds' longest side (when voxel_size is 0).",
        gt=0.0,
        le=0.25,
    )
    voxel_size: float = param(0.0, "Voxel edge in metres; 0: voxel_fraction of the bounds.", ge=0.0, le=1.0)
    trunc_voxels: float = param(
        4.0, "Truncation distance (the band's half-width) in voxels.", ge=1.0, le=64.0
    )
    block_resolution: int = param(8, "Voxels per side of a hashed block.", ge=2, le=32)
    depth_max: float = param(
        0.0, "Depths beyond this (metres) are ignored; 0: the capture's far plus the band.", ge=0.0
    )
    weight_threshold: float = param(
        1.0, "Voxels with less integration weight count as unobserved (and hold no mesh).", ge=0.0
    )


class Tsdf(Representation[TsdfParams]):
    """A TSDF (Open3D VoxelBlockGrid) with an ESDF beyond its band (see the module docstring).

    `distance` is signed (`distance_signed = True`): positive outside, negative inside.
    """

    name: ClassVar[str] = "tsdf"
    description: ClassVar[str] = (
        "Truncated signed distance field fused from depth (Open3D VoxelBlockGrid, .npz)"
    )
    suffix: ClassVar[str] = ".npz"
    resources = Resources(memory_bytes=1 << 30)
    distance_signed: ClassVar[bool] = True
    #: `repbench sweep --rate-distortion`: voxel edge in metres, as the octree's leaf sizes
    rate_distortion = RateDistortion("voxel_size", (0.04, 0.02, 0.01, 0.005))

    Params = TsdfParams
    #: smoke: 1/24 of the bounds (the 32x32 fixtures); quick and paper: the defaults
    profiles: ClassVar[Profiles] = {"smoke": {"voxel_fraction": 1 / 24}}

    def __init__(self, params: TsdfParams | None = None) -> None:
        super().__init__(params)
        self.voxel = 0.0
        self.bounds = np.zeros((2, 3), np.float64)
        self.background = np.ones(3, np.float32)
        self.depth_max = 0.0
        self._blocks = Blocks(
            np.zeros((0, 3), np.int32),
            np.zeros((0, 1, 1, 1), np.float16),
            np.zeros((0, 1, 1, 1), np.float16),
            np.zeros((0, 1, 1, 1, 3), np.uint8),
        )
        self._mesh = Mesh(
            np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8)
        )
        self._index: DenseIndex | None = None
        self._scene: Any = None
        self._tree: Any = None
        self._vbg: Any = None  # the Open3D grid of a map being integrated (None once loaded)
        self._stale = False  # frames were integrated since the arrays were derived
        self._gate: FrameGate | None = None

    @property
    def blocks(self) -> Blocks:
        """The integrated voxel blocks (derived from the grid when new frames came)."""
        self._sync()
        return self._blocks

    @property
    def mesh(self) -> Mesh:
        """The marching-cubes mesh of the frames so far."""
        self._sync()
        return self._mesh

    def voxel_for(self, captures: CaptureSet) -> float:
        """The voxel edge in metres: `voxel_size`, or `voxel_fraction` of the bounds' longest side."""
        p = self.params
        return scene_length(p.voxel_size, p.voxel_fraction, captures.bounds)

    def build(self, captures: CaptureSet) -> None:
        """Integrate every train frame in stream order, extract the mesh, index the grid.

        Raises:
            InputError: no train view has a valid depth pixel.
            ParamError: the voxel size makes the dense grid too large (names voxel_size).
        """
        train = captures.train_set()
        if not (np.isfinite(train.depth) & (train.depth > 0)).any():
            raise InputError(
                f"tsdf: the capture has no depth (no finite, positive depth pixel in its "
                f"{train.num_views} train views); a TSDF is fused from depth images"
            )
        integrate_all(self, captures)
        self._sync()

    def begin(self, header: CaptureSet) -> None:
        """Start an empty grid for a stream over `header.bounds` (voxel, depth_max from it).

        Raises:
            ParamError: the voxel size makes the dense grid too large (names voxel_size).
        """
        p = self.params
        voxel = self.voxel_for(header)
        depth_max = p.depth_max if p.depth_max > 0 else float(header.far + p.trunc_voxels * voxel)
        _, dims = dense_box(np.zeros((0, 3), np.int32), p.block_resolution, header.bounds, voxel)
        if int(np.prod(dims)) > MAX_DENSE_VOXELS:
            raise ParamError(
                f"Tsdf.Params.voxel_size: {voxel:.4g} m gives {int(np.prod(dims))} voxels over the bounds "
                f"(> {MAX_DENSE_VOXELS}); use a larger voxel_size or voxel_fraction"
            )
        self.voxel, self.depth_max = voxel, depth_max
        self.bounds = header.bounds.astype(np.float64).copy()
        self.background = header.background.astype(np.float32).copy()
        self._vbg = new_vbg(voxel, p.block_resolution)
        self._gate = FrameGate(header)
        self._stale = True

    def integrate(self, frame: Frame) -> None:
        """Fuse one frame's depth and colour into the grid (Open3D `VoxelBlockGrid.integrate`).

        Raises:
            InputError: `begin` was not called, or the frame is unusable (names it and the field).
        """
        if self._gate is None or self._vbg is None:
            raise InputError("tsdf: integrate() before begin()")
        self._gate.check(frame)
        if integrate_view(
            self._vbg, frame.camera, frame.depth, frame.rgb, self.depth_max, self.params.trunc_voxels
        ):
            self._stale = True
        self._gate.accept(frame)

    def _sync(self) -> None:
        """Derive the blocks, mesh and dense index from the grid when frames came since."""
        if self._stale and self._vbg is not None:
            self._stale = False
            blocks, mesh = vbg_arrays(self._vbg, self.params.weight_threshold)
            self._set(blocks, mesh, "tsdf map")

    def _set(self, blocks: Blocks, mesh: Mesh, what: str, limit: int = MAX_DENSE_VOXELS) -> None:
        p = self.params
        self._blocks, self._mesh = blocks, mesh
        self._stale = False
        self._index = dense_index(
            blocks,
            p.block_resolution,
            self.bounds,
            self.voxel,
            p.trunc_voxels,
            p.weight_threshold,
            what,
            limit,
        )
        self._scene = self._tree = None

    def _dense(self) -> DenseIndex:
        self._sync()
        if self._index is None:
            raise InputError("tsdf: the map is not built or loaded yet")
        return self._index

    # ------------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the `.npz` described in the module docstring (compressed), atomically."""
        p = self.params
        arrays: dict[str, NDArray[Any]] = {
            "magic": np.array(MAGIC),
            "version": np.array(VERSION, np.int64),
            "voxel_size": np.array(self.voxel, np.float64),
            "trunc_voxels": np.array(p.trunc_voxels, np.float64),
            "block_resolution": np.array(p.block_resolution, np.int64),
            "depth_max": np.array(self.depth_max, np.float64),
            "weight_threshold": np.array(p.weight_threshold, np.float64),
            "bounds": self.bounds,
            "background": self.background,
            "block_keys": self.blocks.keys,
            "tsdf": self.blocks.tsdf,
            "weight": self.blocks.weight,
            "color": self.blocks.color,
            "mesh_vertices": self.mesh.vertices,
            "mesh_faces": self.mesh.faces,
            "mesh_colors": self.mesh.colors,
        }
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            np.savez_compressed(fh, allow_pickle=False, **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a file written by `save` (no pickle; every array's dtype and shape checked).

        Raises:
            FileNotFoundError: no such file.
            InputError: not a repbench TSDF file, or a field malformed; names the file and field.
        """
        path = Path(path)
        arrays = read_npz(path)
        scalars = {k: _scalar(arrays, k, t, path.name) for k, t in _SCALARS.items()}
        try:
            params = cls.Params(
                voxel_size=float(scalars["voxel_size"]),
                trunc_voxels=float(scalars["trunc_voxels"]),
                block_resolution=int(scalars["block_resolution"]),
                depth_max=float(scalars["depth_max"]),
                weight_threshold=float(scalars["weight_threshold"]),
            )
        except ParamError as exc:
            raise InputError(f"{path.name}: {exc}") from None
        if params.voxel_size <= 0:
            raise InputError(f"{path.name}: field voxel_size must be > 0")
        rep = cls(params)
        rep.voxel, rep.depth_max = params.voxel_size, params.depth_max
        rep.bounds = _array(arrays, "bounds", np.float64, (2, 3), path.name)
        rep.background = _array(arrays, "background", np.float32, (3,), path.name)
        if not (np.isfinite(rep.bounds).all() and (rep.bounds[0] <= rep.bounds[1]).all()):
            raise InputError(f"{path.name}: field bounds must be finite with min <= max")
        if not (
            np.isfinite(rep.background).all() and (rep.background >= 0).all() and (rep.background <= 1).all()
        ):
            raise InputError(f"{path.name}: field background must lie in [0, 1]")
        blocks, mesh = _read_map(arrays, params.block_resolution, path.name)
        limit = min(MAX_DENSE_VOXELS, max(LOAD_DENSE_FLOOR, LOAD_DENSE_RATIO * blocks.tsdf.size))
        rep._set(blocks, mesh, path.name, limit)
        return rep

    # ------------------------------------------------------------------------ queries
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Occupancy from the TSDF at the nearest grid point.

        1.0 observed behind the surface (TSDF < 0, inside), 0.0 observed in front of it,
        `UNKNOWN` (0.5) where unobserved or below the weight threshold (as the octree): a
        TSDF only observes its band around the surface, so deep inside a solid and far from
        it are unknown.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 in {0, 0.5, 1}.
        """
        pts = check_points(points)
        ix = self._dense()
        k = np.floor(pts / ix.voxel + 0.5) - ix.origin_index  # the nearest grid point
        lut = np.array([0.0, 1.0, UNKNOWN], np.float32)  # state -1 indexes the last entry
        return lut[grid_lookup(ix.state, k, -1)]

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Signed distance to the nearest surface, metres: positive outside, negative inside.

        Inside the truncation band the (weight-averaged, projective) TSDF; beyond it the ESDF
        (Euclidean distance transform of the surface grid points, computed once at build or
        load), signed by the TSDF, as voxblox does; trilinear between grid points. Points
        outside the dense box: the distance to the nearest surface grid point (a KD-tree),
        positive.

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 metres; +inf everywhere on an empty map (no frame with depth yet).
        """
        pts = check_points(points)
        ix = self._dense()
        if not ix.observed:
            return np.full(len(pts), np.inf, np.float32)
        f = pts / ix.voxel - ix.origin_index
        inside = ((f >= 0) & (f <= np.array(ix.signed.shape) - 1)).all(1)
        out = np.empty(len(pts), np.float32)
        out[inside] = trilinear(ix.signed, f[inside])
        if (~inside).any():
            out[~inside] = self._far_distance(pts[~inside])
        return out

    def _far_distance(self, pts: NDArray[np.float64]) -> NDArray[np.float32]:
        from scipy.spatial import cKDTree

        ix = self._dense()
        if len(ix.surface) == 0:
            lo = ix.origin_index * ix.voxel
            hi = (ix.origin_index + np.array(ix.signed.shape) - 1) * ix.voxel
            return np.linalg.norm(pts - np.clip(pts, lo, hi), axis=1).astype(np.float32)
        if self._tree is None:
            self._tree = cKDTree(ix.surface)
        d, _ = self._tree.query(pts)
        return np.asarray(d, np.float32)

    # ------------------------------------------------------------------------ capabilities
    def _raycasting_scene(self) -> Any:
        self._sync()
        if self._scene is None:
            self._scene = raycasting_scene(self.mesh.vertices, self.mesh.faces)
        return self._scene

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Ray-cast the extracted mesh (Open3D `RaycastingScene`), barycentric vertex colours.

        Why the mesh and not `VoxelBlockGrid.ray_cast`: on the CPU build of Open3D 0.20 the
        grid's ray cast returned no hits at all on our captures (its range-map estimate failed),
        and the mesh is the TSDF's own zero crossing (marching cubes), saved in the file, so
        a loaded map renders without rebuilding a hash map. Depth is along the optical axis
        (`Camera.rays` scales directions so t is depth); the background where nothing is hit.
        """
        scene = self._raycasting_scene() if len(self.mesh.faces) else None
        return render_mesh(scene, self.mesh.faces, self.mesh.colors, camera, self.background)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """`n` area-weighted samples of the extracted mesh, seed 0 (`core.geometry.sample_surface`).

        An empty mesh (no frame with depth yet, or no zero crossing) gives (0, 3).

        Raises:
            InputError: the mesh has faces but no area.
        """
        if len(self.mesh.faces) == 0:
            return np.zeros((0, 3), np.float32)
        return sample_surface(
            self.mesh.vertices, self.mesh.faces, n, SEED, "tsdf: the extracted mesh"
        ).astype(np.float32)

    def stats(self) -> dict[str, Any]:
        """Counts for benchmark extra_info."""
        return {
            "voxel_size_m": self.voxel,
            "blocks": len(self.blocks.keys),
            "mesh_vertices": len(self.mesh.vertices),
            "mesh_faces": len(self.mesh.faces),
        }


# ------------------------------------------------------------------------------- reading files
def read_npz(path: Path) -> dict[str, NDArray[Any]]:
    """Every member of a `.npz`, with declared sizes bounded before anything is allocated.

    Raises:
        FileNotFoundError: no such file. InputError: not a zip of `.npy` members, an object
            array, or a member declaring more bytes than its compressed size can hold.
    """
    size = path.stat().st_size
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise InputError(f"{path.name}: not a repbench TSDF file (not an .npz zip archive)") from None
    out: dict[str, NDArray[Any]] = {}
    with zf:
        declared = sum(info.file_size for info in zf.infolist())
        allowed = min(MAX_LOAD_BYTES, max(LOAD_BYTES_FLOOR, MAX_FILE_INFLATE_RATIO * size))
        if declared > allowed:
            raise InputError(
                f"{path.name}: its arrays declare {declared} bytes in all, over the {allowed} a "
                f"TSDF file of {size} bytes can hold (at most {MAX_FILE_INFLATE_RATIO}x its size, "
                f"{MAX_LOAD_BYTES} in any case)"
            )
        for info in zf.infolist():
            name = info.filename.removesuffix(".npy")
            if info.file_size > MAX_DEFLATE_RATIO * max(info.compress_size, 1) or info.compress_size > size:
                raise InputError(
                    f"{path.name}: field {name} declares {info.file_size} bytes; not a real array"
                )
            try:
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _, dtype = read_header(fh)
                    if dtype.hasobject:
                        raise InputError(f"{path.name}: field {name} is an object array (refused: no pickle)")
                    if int(np.prod(shape, dtype=np.int64)) * dtype.itemsize > info.file_size:
                        raise InputError(f"{path.name}: field {name} declares more data than it holds")
                with zf.open(info) as fh:
                    out[name] = np.lib.format.read_array(fh, allow_pickle=False)
            except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
                if isinstance(exc, InputError):
                    raise
                raise InputError(f"{path.name}: field {name} is not a valid array ({exc})") from None
    magic = out.get("magic")
    if magic is None or magic.shape != () or str(magic) != MAGIC:
        raise InputError(f"{path.name}: not a repbench TSDF file (field magic is not {MAGIC!r})")
    fmt = out.get("version")
    if fmt is None or fmt.shape != () or int(fmt) != VERSION:
        raise InputError(f"{path.name}: field version must be {VERSION}")
    return out


def _array(
    arrays: dict[str, NDArray[Any]], key: str, dtype: Any, shape: tuple[int | None, ...], name: str
) -> NDArray[Any]:
    """arrays[key], checked for dtype and shape (None: any length)."""
    a = arrays.get(key)
    if a is None:
        raise InputError(f"{name}: field {key} is missing")
    if (
        a.dtype != np.dtype(dtype)
        or a.ndim != len(shape)
        or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True))
    ):
        raise InputError(
            f"{name}: field {key} must be {np.dtype(dtype)} of shape {shape}, got {a.dtype} {a.shape}"
        )
    return a


def _scalar(arrays: dict[str, NDArray[Any]], key: str, dtype: Any, name: str) -> Any:
    a = _array(arrays, key, dtype, (), name)
    if not np.isfinite(a):
        raise InputError(f"{name}: field {key} must be finite")
    return a.item()


def _read_map(arrays: dict[str, NDArray[Any]], r: int, name: str) -> tuple[Blocks, Mesh]:
    keys = _array(arrays, "block_keys", np.int32, (None, 3), name)
    b = len(keys)
    blocks = Blocks(
        keys=keys,
        tsdf=_array(arrays, "tsdf", np.float16, (b, r, r, r), name),
        weight=_array(arrays, "weight", np.float16, (b, r, r, r), name),
        color=_array(arrays, "color", np.uint8, (b, r, r, r, 3), name),
    )
    if not (np.isfinite(blocks.tsdf).all() and np.isfinite(blocks.weight).all()):
        raise InputError(f"{name}: fields tsdf and weight must be finite")
    if len(np.unique(keys, axis=0)) != b:
        raise InputError(f"{name}: field block_keys has repeated blocks")
    verts = _array(arrays, "mesh_vertices", np.float32, (None, 3), name)
    mesh = Mesh(
        vertices=verts,
        faces=_array(arrays, "mesh_faces", np.int32, (None, 3), name),
        colors=_array(arrays, "mesh_colors", np.uint8, (len(verts), 3), name),
    )
    if not np.isfinite(verts).all():
        raise InputError(f"{name}: field mesh_vertices must be finite")
    if len(mesh.faces) and (mesh.faces.min() < 0 or mesh.faces.max() >= len(verts)):
        raise InputError(f"{name}: field mesh_faces indexes past mesh_vertices")
    return blocks, mesh


@hookimpl
def repbench_register_representations(registry: Any) -> None:
    """Register `Tsdf`."""
    registry.add(Tsdf)
