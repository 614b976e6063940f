"""Voxel carving (shape from silhouette): a dense grid carved by every train view's mask.

Rule (the plugin's carving): a voxel survives iff, in every train view, the pixel containing
the projection of the voxel *centre* is an object pixel (pixel (i, j) covers
[j, j+1) x [i, i+1), the `Camera` convention). A centre projecting outside a view's image, or
behind its camera, counts as "not object" unless `keep_outside_image` is set; this matches
Open3D's `carve_silhouette(..., keep_voxels_outside_image=False)` default, which removes them.

Open3D's `VoxelGrid.carve_silhouette` (kept here as `open3d_carve`, the reference) differs on
purpose in two ways, so the two agree only within a tolerance: (1) it keeps a voxel if *any*
of its 8 corners lands on the silhouette (conservative: one extra shell of surface voxels),
and (2) it samples the float mask bilinearly with pixel centres at integer coordinates, so any
nonzero neighbour counts (a further half-pixel dilation), and its "inside the image" test is
u in [0, W-1], v in [0, H-1]. Both make Open3D's hull a superset of the plugin's, larger by
about one voxel shell plus half a pixel: at 128^3 on 100x100 views Open3D keeps 1.10x as many
voxels on the analytic sphere and 1.22x on the default R2D2 capture (thin parts gain most); on
the coarse 32x32 test fixture at 32^3, 1.45x (tested:
plugin <= Open3D <= 1.6x plugin, and never a plugin voxel that Open3D carves).

The fast carving (`carve_fast`, in the shared `_carving` module, on `Camera.project`) is
hierarchical and exact for the centre rule: blocks of voxels are projected as boxes; with a
per-view summed-area table of the mask a block whose footprint (the pixel rectangle around its
projected centre box) has no object pixel is carved whole, one with only object pixels is
settled for that view, and only mixed (block, view) pairs are split into 8 children.
`carve_reference` is the plain per-voxel loop; they agree exactly (tested).

Colour: each surface voxel (occupied with a free or out-of-grid 6-neighbour) averages the
pixels its centre projects to over the train views where it is *visible*: in the silhouette
and not behind the captured depth (voxel depth <= pixel depth + one voxel diagonal, so the
visual hull's phantom volume in front of a concavity takes the colour of what the camera saw
there, and voxels on the far side are skipped). Surface voxels seen by no view fall back to
the average over views where the centre is in silhouette; interior voxels (never seen) take
the mean surface colour.

Online (`core.incremental.Incremental`): `integrate` carves the grid with one frame's
silhouette (the hull is the intersection of the per-view carvings, so the order and the
grouping of the views do not change it: the first frame with `carve_fast` on that view alone,
every later one by projecting only the voxels still occupied, since a carved voxel never comes
back) and adds that frame's colour sums for every voxel still occupied (the sums the colour
rule above needs, whichever voxels end up on the surface: a voxel occupied at the end was
occupied at every frame), from the same projection. The colours are derived from the sums when next asked for. Before the first silhouette the map is
empty (an uncarved box is no evidence of an object): query 0, no voxel, the background.
`build` is `integrate_all` of the train frames, so the online map after the last frame is the
batch map exactly.

File format: binary little-endian PLY in Open3D's VoxelGrid layout (what
`open3d.io.write_voxel_grid` writes and `read_voxel_grid` reads, at the right voxel size and
origin): one-row elements `origin` (double x, y, z: the grid's lower corner, metres),
`rotation` (identity) and `voxel_size` (double val, metres), then one `vertex` per occupied
voxel with `ushort x, y, z` (its integer grid index) and `uchar red, green, blue`, 9 bytes a
voxel; world centre = origin + (index + 0.5) * voxel_size. repbench's own fields (grid dims,
render background) are `comment` lines. A plain point-cloud reader (trimesh, MeshLab) sees the
vertices in grid units, not metres: open it as a voxel grid. Loading accepts the same layout
as Open3D writes it (double indices, no comments); grids are capped at MAX_DIM per axis and
MAX_CELLS voxels, checked before allocation.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import Frame, FrameGate, integrate_all
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.plugins._carving import (
    carve_fast,
    carve_reference,
    pixel_hits,
    pixel_index,
    silhouette_problem,
)
from repbench.plugins._distance import GridDistance, cached_field
from repbench.plugins._grid import (
    grid_for_bounds,
    grid_lookup,
    render_grid,
    sample_surface_voxels,
    surface_mask,
    voxel_centres,
)
from repbench.plugins._ply import PlyFile, background_comment, parse_background, ply_size, read_ply, write_ply

_MAGIC = "repbench voxel_carving 2"
#: a loaded grid has at most this many voxels per axis and in all (a dense bool grid of
#: MAX_CELLS is 128 MiB): a small file cannot ask for a huge allocation
MAX_DIM = 4096
MAX_CELLS = 1 << 27
_VERTEX = np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


# ---------------------------------------------------------------------------------------- carving
def open3d_carve(
    masks: NDArray[np.bool_],
    cams: list[Camera],
    origin: NDArray[np.float64],
    voxel: float,
    dims: tuple[int, int, int],
    keep_outside_image: bool = False,
) -> NDArray[np.bool_]:
    """Reference: Open3D's `VoxelGrid.create_dense` + `carve_silhouette` on the same grid.

    Open3D's camera is OpenCV (x right, y down, z forward; extrinsic world-to-camera) and its
    image samples have pixel centres at integer coordinates, so the OpenGL c2w is flipped in y
    and z, and the principal point shifted by half a pixel.
    """
    import open3d as o3d

    grid = o3d.geometry.VoxelGrid.create_dense(
        origin=np.asarray(origin, np.float64),
        color=np.zeros(3),
        voxel_size=voxel,
        width=dims[0] * voxel,
        height=dims[1] * voxel,
        depth=dims[2] * voxel,
    )
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    for mask, cam in zip(masks, cams, strict=True):
        params = o3d.camera.PinholeCameraParameters()
        params.intrinsic = o3d.camera.PinholeCameraIntrinsic(
            cam.width, cam.height, cam.fx, cam.fy, cam.cx - 0.5, cam.cy - 0.5
        )
        params.extrinsic = flip @ np.linalg.inv(cam.c2w)
        grid.carve_silhouette(o3d.geometry.Image(mask.astype(np.float32)), params, keep_outside_image)
    occ = np.zeros(dims, bool)
    idx = np.array([v.grid_index for v in grid.get_voxels()], np.int64).reshape(-1, 3)
    idx = idx[(idx >= 0).all(1) & (idx < np.array(dims)).all(1)]
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return occ


def colour_voxels(
    occ: NDArray[np.bool_], origin: NDArray[np.float64], voxel: float, captures: CaptureSet
) -> NDArray[np.uint8]:
    """(K, 3) uint8 colours of the occupied voxels in `np.nonzero(occ)` order (see module doc),
    from every view of `captures` at once (the reference of the per-frame sums)."""
    surf = surface_mask(occ)[occ]
    seen, seen_any = _surface_colour_sums(
        voxel_centres(np.argwhere(occ)[surf], origin, voxel), voxel, captures
    )
    return colours_from_sums(surf, seen, seen_any)


_Sums = tuple[NDArray[np.float64], NDArray[np.float64]]


def colours_from_sums(surf: NDArray[np.bool_], seen: _Sums, seen_any: _Sums) -> NDArray[np.uint8]:
    """(K, 3) uint8 colours of K occupied voxels from the colour sums of the surface ones.

    Args:
        surf: (K,) bool, which occupied voxels are on the surface.
        seen, seen_any: (sums (S, 3), counts (S,)) of the S surface voxels' pixel colours where
            visible, and where merely in silhouette.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        colour = np.where(
            seen[1][:, None] > 0, seen[0] / seen[1][:, None], seen_any[0] / seen_any[1][:, None]
        )
    colour = np.where(np.isfinite(colour), colour, np.nan)
    mean = np.nanmean(colour, axis=0) if np.isfinite(colour).any() else np.full(3, 128.0)
    colour = np.where(np.isfinite(colour), colour, mean)
    out = np.empty((len(surf), 3))
    out[:] = mean
    out[surf] = colour
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _surface_colour_sums(pts: NDArray[np.float64], voxel: float, captures: CaptureSet) -> tuple[_Sums, _Sums]:
    """Colour sums and counts of surface voxel centres `pts` (K, 3) over the views: (where
    visible, where merely in silhouette); visible = not behind the depth by a voxel diagonal."""
    acc = np.zeros((len(pts), 8))
    for i, cam in enumerate(captures.cameras):
        add_view_colours(acc, pts, voxel, cam, captures.mask[i], captures.rgb[i], captures.depth[i])
    return (acc[:, 0:3], acc[:, 3]), (acc[:, 4:7], acc[:, 7])


def add_view_colours(
    acc: NDArray[np.floating],
    pts: NDArray[np.float64],
    voxel: float,
    cam: Camera,
    mask: NDArray[np.bool_],
    rgb: NDArray[np.uint8],
    depth: NDArray[np.floating],
) -> None:
    """Add one view's pixel colours to `acc` (K, 8) for voxel centres `pts` (K, 3): columns
    0-2 and 3 the colour sum and count where visible (in the silhouette, not behind the depth
    by more than a voxel diagonal), 4-6 and 7 where merely in the silhouette."""
    tol = voxel * np.sqrt(3.0)
    inside, vi, ui, z = pixel_hits(cam, pts)
    sel = np.flatnonzero(inside)
    m = mask[vi, ui]
    sel, ui, vi = sel[m], ui[m], vi[m]
    col = rgb[vi, ui].astype(np.float64)
    acc[sel, 4:7] += col
    acc[sel, 7] += 1
    vis = ~(z[sel] > np.nan_to_num(depth[vi, ui], nan=np.inf) + tol)
    acc[sel[vis], 0:3] += col[vis]
    acc[sel[vis], 3] += 1


# ---------------------------------------------------------------------------------------- plugin
@dataclass(frozen=True)
class VoxelCarvingParams(RepParams):
    """Build parameters of `VoxelCarving`."""

    resolution: int = param(128, "Voxels along the longest side of the scene bounds.", ge=1, le=4096)
    keep_outside_image: bool = param(
        False,
        "Keep voxels whose centre projects outside a view's image (Open3D's keep_voxels_outside_image).",
    )
    carver: str = param(
        "fast",
        "fast: hierarchical exact carving; reference: per-voxel loop (same result).",
        choices=("fast", "reference"),
    )


class VoxelCarving(Representation[VoxelCarvingParams]):
    """A silhouette-carved dense voxel grid with per-voxel colour (see the module docstring)."""

    name: ClassVar[str] = "voxel_carving"
    description: ClassVar[str] = (
        "Dense voxel grid carved by the train silhouettes (visual hull), coloured per voxel."
    )
    suffix: ClassVar[str] = ".ply"

    Params = VoxelCarvingParams
    #: smoke: 32^3 on the tiny fixtures; quick and paper: 128 voxels on the longest side
    profiles: ClassVar[Profiles] = {"smoke": {"resolution": 32}}
    #: `repbench sweep --rate-distortion`: voxels along the longest side
    rate_distortion = RateDistortion("resolution", (32, 64, 128, 256))

    def __init__(self, params: VoxelCarvingParams | None = None) -> None:
        super().__init__(params)
        self.origin = np.zeros(3)
        self.voxel = 1.0
        self.occ = np.zeros((1, 1, 1), bool)
        self._colours = np.zeros((0, 3), np.uint8)
        self.background = np.ones(3, np.float32)
        self._flat: NDArray[np.int64] | None = None
        self._gate: FrameGate | None = None
        self._carved = False  # a silhouette has carved the grid (before that the map is empty)
        #: (8, K) float32 colour sums of the K occupied voxels (`add_view_colours`' columns as
        #: rows, so each is contiguous), in flat-index order; float32 holds the integer sums
        #: exactly up to 65793 views
        self._sums = np.zeros((8, 0), np.float32)
        #: (K,) flat indices and (K, 3) world centres of the occupied voxels, in flat-index order
        self._alive = np.zeros(0, np.int64)
        self._centres = np.zeros((0, 3), np.float64)
        self._stale = False  # frames were carved since the colours were derived

    @property
    def colours(self) -> NDArray[np.uint8]:
        """(K, 3) uint8 colours of the occupied voxels in `np.nonzero(occ)` order."""
        if self._stale:
            self._stale = False
            surf = surface_mask(self.occ)[self.occ]
            s = self._sums[:, surf].T.astype(np.float64)
            self._colours = colours_from_sums(surf, (s[:, 0:3], s[:, 3]), (s[:, 4:7], s[:, 7]))
        return self._colours

    @classmethod
    def not_applicable(cls, captures: CaptureSet) -> str | None:
        """Silhouette carving needs cameras outside the scene and masks with background
        around the object (`_carving.silhouette_problem`): not a room seen from inside."""
        return silhouette_problem(captures)

    def build(self, captures: CaptureSet) -> None:
        """Carve the grid over `captures.bounds` with every train silhouette, then colour it.

        Raises:
            InputError: no train view has a silhouette pixel.
        """
        train = captures.train_set()
        if not train.mask.any():
            raise InputError("voxel_carving: no train view has any silhouette (mask) pixel")
        integrate_all(self, captures)
        _ = self.colours  # derived in the build, as before: not in the first query's time

    def begin(self, header: CaptureSet) -> None:
        """Start an empty map on the grid over `header.bounds` (`resolution` on its longest side)."""
        origin, voxel, dims = grid_for_bounds(header.bounds, self.params.resolution)
        self.origin, self.voxel = origin, voxel
        self.occ = np.zeros(dims, bool)
        self._sums = np.zeros((8, 0), np.float32)
        self._alive, self._centres = np.zeros(0, np.int64), np.zeros((0, 3), np.float64)
        self._colours = np.zeros((0, 3), np.uint8)
        self._carved, self._stale, self._flat = False, False, None
        self.background = header.background.astype(np.float32).copy()
        self._gate = FrameGate(header)

    def integrate(self, frame: Frame) -> None:
        """Carve the grid with the frame's silhouette and add its colours to the survivors' sums.

        Raises:
            InputError: `begin` was not called, the frame has no mask, or it is unusable
                otherwise (names the frame and the field); the map is then unchanged.
        """
        if self._gate is None:
            raise InputError("voxel_carving: integrate() before begin()")
        self._gate.check(frame)
        if frame.mask is None:
            raise InputError(f"frame {frame.index}: mask is missing; voxel carving carves silhouettes")
        p = self.params
        if self._carved and p.carver == "fast":
            self._carve_alive(frame)
        else:
            carve = carve_fast if p.carver == "fast" else carve_reference
            dims = self.occ.shape
            kept = carve(
                frame.mask[None], [frame.camera], self.origin, self.voxel, dims, p.keep_outside_image
            )
            if self._carved:
                occ = self.occ & kept
                sums = self._sums[:, kept.reshape(-1)[np.flatnonzero(self.occ)]]
            else:
                occ = kept
                sums = np.zeros((8, int(occ.sum())), np.float32)
            self._alive = np.flatnonzero(occ)
            self._centres = voxel_centres(np.argwhere(occ), self.origin, self.voxel)
            add_view_colours(
                sums.T, self._centres, self.voxel, frame.camera, frame.mask, frame.rgb, frame.depth
            )
            self.occ, self._sums = occ, sums
        self._carved, self._stale, self._flat = True, True, None
        self._gate.accept(frame)

    def _carve_alive(self, frame: Frame) -> None:
        """Carve with one silhouette by testing only the voxels still occupied, and add its colours.

        A carved voxel never comes back, so after the first silhouette a frame costs one
        projection of the survivors' centres (kept from frame to frame), shared by the carving
        and the colour sums, not a pass over the grid. The rule is `carve_reference`'s per
        centre, which `carve_fast` equals, so the map is the same as carving the whole grid.
        """
        assert frame.mask is not None
        cam = frame.camera
        inside, pix, z = pixel_index(cam, self._centres)
        keep = np.full(len(inside), self.params.keep_outside_image)
        keep[inside] = frame.mask.reshape(-1)[pix[inside]]
        if not keep.all():
            occ = self.occ.copy()
            occ.reshape(-1)[self._alive[~keep]] = False
            self.occ = occ
            # np.compress, not boolean indexing: 4x faster on (K, 3) rows
            self._alive = self._alive[keep]
            self._centres = np.compress(keep, self._centres, axis=0)
            self._sums = np.compress(keep, self._sums, axis=1)
            inside, pix, z = inside[keep], pix[keep], z[keep]
        # every survivor in front and inside the image is on the silhouette: `add_view_colours`
        # for all survivors at once as masked adds on contiguous rows, no scatter; the sums are
        # integers below 2^24, exact in float32 whatever the order of the additions
        tol = self.voxel * np.sqrt(3.0)
        vis = inside & ~(z > np.nan_to_num(frame.depth.reshape(-1)[pix], nan=np.inf) + tol)
        rgb = frame.rgb.reshape(-1)
        s = self._sums
        for c in range(3):
            col = rgb[pix * 3 + c].astype(np.float32)
            np.add(s[c], col, out=s[c], where=vis)
            np.add(s[4 + c], col, out=s[4 + c], where=inside)
        s[3] += vis
        s[7] += inside

    # ------------------------------------------------------------------ files
    def _comments(self) -> tuple[str, ...]:
        return (
            _MAGIC,
            "dims {} {} {}".format(*self.occ.shape),
            background_comment(self.background),
            "vertex x y z are voxel indices: world centre = origin + (index + 0.5) * voxel_size",
        )

    def _elements(self) -> list[tuple[str, NDArray[Any]]]:
        """Open3D's VoxelGrid PLY layout: origin, rotation, voxel_size, then the voxels."""
        origin = np.array([tuple(self.origin)], [(c, "<f8") for c in "xyz"])
        rotation = np.array(
            [tuple(np.eye(3).reshape(-1))], [(f"r{i}{j}", "<f8") for i in range(3) for j in range(3)]
        )
        voxel = np.array([(self.voxel,)], [("val", "<f8")])
        idx = np.argwhere(self.occ)
        rec = np.empty(len(idx), _VERTEX)
        for a, k in enumerate("xyz"):
            rec[k] = idx[:, a]
        for a, k in enumerate(("red", "green", "blue")):
            rec[k] = self.colours[:, a]
        return [("origin", origin), ("rotation", rotation), ("voxel_size", voxel), ("vertex", rec)]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the binary PLY described in the module docstring, atomically."""
        return write_ply(path, self._elements(), comments=self._comments())

    def size(self) -> int:
        """Bytes of the saved PLY: header, 3 small elements, 9 bytes per occupied voxel."""
        return ply_size(self._elements(), None, self._comments())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a voxel PLY in Open3D's VoxelGrid layout (ours, or one Open3D wrote).

        Needs `origin` (x, y, z), `voxel_size` (val) and `vertex` (x, y, z integer indices,
        colours optional) elements; a `rotation`, if present, must be the identity. The grid's
        dims come from the `dims` comment, else from the largest index; either way at most
        MAX_DIM per axis and MAX_CELLS in all, checked before the grid is allocated.

        Raises:
            FileNotFoundError: no such file. InputError: anything else wrong (names the file).
        """
        ply = read_ply(path)
        origin = _one_row(ply, "origin", ("x", "y", "z"))
        voxel = float(_one_row(ply, "voxel_size", ("val",))[0])
        if not (np.isfinite(origin).all() and np.isfinite(voxel) and voxel > 0):
            raise InputError(
                f"{ply.name}: origin {origin.tolist()} and voxel_size {voxel} must be finite, > 0"
            )
        if "rotation" in ply.elements:
            names = [f"r{i}{j}" for i in range(3) for j in range(3)]
            if not np.allclose(_one_row(ply, "rotation", names), np.eye(3).reshape(-1), atol=1e-9):
                raise InputError(f"{ply.name}: only an identity voxel-grid rotation is supported")
        idx, colours = _voxel_indices(ply)
        dims = _dims(ply, idx)
        occ = np.zeros(dims, bool)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        if int(occ.sum()) != len(idx):
            raise InputError(f"{ply.name}: the file lists a voxel more than once")
        order = np.lexsort((idx[:, 2], idx[:, 1], idx[:, 0]))  # argwhere order
        rep = cls()
        rep.origin, rep.voxel, rep.occ = origin.astype(np.float64), voxel, occ
        rep.background = parse_background(ply.name, ply.comments)
        rep._colours = colours[order]
        rep.params = rep.params.replace(resolution=max(dims))
        return rep

    # ------------------------------------------------------------------ queries
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """1.0 where the containing voxel is occupied, else 0.0 (also outside the grid)."""
        pts = check_points(points)
        return grid_lookup(self.occ, (pts - self.origin) / self.voxel, False).astype(np.float32)

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Ray-cast the voxels (3D-DDA): colour of the first occupied voxel, depth at its entry face.

        A hit voxel's colour is found by binary search of its flat index among the occupied
        ones (the colours' order), so no grid beyond `occ` itself is allocated.
        """
        if self._flat is None:
            self._flat = np.flatnonzero(self.occ)
        flat = self._flat

        def colour(cells: NDArray[np.int64], _axes: NDArray[np.int64]) -> NDArray[np.float32]:
            ci = np.searchsorted(flat, np.ravel_multi_index(cells.T, self.occ.shape))
            return self.colours[ci].astype(np.float32) / 255.0

        return render_grid(self.occ, self.origin, self.voxel, camera, self.background, colour)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """`n` centres of surface voxels, sampled with a fixed seed (with replacement if fewer);
        (0, 3) for an empty grid (no silhouette carved yet)."""
        if not self.occ.any():
            return np.zeros((0, 3), np.float32)
        return sample_surface_voxels(self.occ, self.origin, self.voxel, n, "voxel_carving: the grid is empty")

    def stats(self) -> dict[str, Any]:
        """Counts for benchmark extra_info."""
        return {"dims": list(self.occ.shape), "occupied": int(self.occ.sum()), "voxel_m": self.voxel}

    # ------------------------------------------------------------------ distance
    #: the carved hull is a solid: inside is known, so the distance is signed
    distance_signed: ClassVar[bool] = True

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Signed distance to the carved hull's boundary, metres: positive outside, negative inside.

        A Euclidean distance transform of the occupied voxels (`_distance.GridDistance`,
        computed once, on the first distance query after a build or load): outside, the
        distance to the nearest occupied voxel centre less half a voxel; inside, minus the
        distance to the nearest free centre less half a voxel (beyond the grid is free, as
        `query` says); trilinear between voxel centres. Beyond the grid: a KD-tree of the
        surface voxels' centres (exact, positive). The visual hull contains the object, so
        outside it underestimates the distance to the object (the safe side).

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 metres; +inf everywhere for an empty grid (no silhouette carved yet).

        Raises:
            InputError: `points` not (N, 3) or not finite.
        """
        pts = check_points(points)
        if not self.occ.any():
            return np.full(len(pts), np.inf, np.float32)
        field = cached_field(
            self,
            (self.occ, self.origin, self.voxel),
            lambda: GridDistance(self.occ, self.origin, self.voxel, signed=True, what="voxel_carving"),
        )
        return field(pts)


def _one_row(ply: PlyFile, element: str, props: Sequence[str]) -> NDArray[np.float64]:
    """The single row of a header-like element (origin, voxel_size, rotation) as floats."""
    arr = ply.require(element, props)
    if len(arr) != 1:
        raise InputError(f"{ply.name}: PLY element '{element}' must have exactly 1 row, has {len(arr)}")
    return np.array([float(arr[p][0]) for p in props], np.float64)


def _voxel_indices(ply: PlyFile) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
    """(K, 3) int64 voxel indices (integral, >= 0, < MAX_DIM) and (K, 3) uint8 colours."""
    vert = ply.require("vertex", "xyz")
    raw = np.stack([vert[c].astype(np.float64) for c in "xyz"], 1)
    if not (np.isfinite(raw).all() and (raw == np.round(raw)).all()):
        raise InputError(f"{ply.name}: voxel indices (vertex x, y, z) must be whole numbers")
    if len(raw) and (raw.min() < 0 or raw.max() >= MAX_DIM):
        raise InputError(f"{ply.name}: voxel indices must lie in [0, {MAX_DIM})")
    names = vert.dtype.names or ()
    if all(c in names for c in ("red", "green", "blue")):
        cols = np.stack([vert[c] for c in ("red", "green", "blue")], 1)
        if np.issubdtype(cols.dtype, np.floating) or (len(cols) and (cols.min() < 0 or cols.max() > 255)):
            raise InputError(f"{ply.name}: voxel colours must be integers in [0, 255]")
        colours = cols.astype(np.uint8)
    else:
        colours = np.full((len(raw), 3), 128, np.uint8)
    return raw.astype(np.int64), colours


def _dims(ply: PlyFile, idx: NDArray[np.int64]) -> tuple[int, int, int]:
    """Grid dims from the `dims` comment (or the largest index + 1), bounded before allocation."""
    dims = tuple(int(v) for v in (idx.max(0) + 1 if len(idx) else np.ones(3, np.int64)))
    for c in ply.comments:
        words = c.split()
        if words[:1] == ["dims"]:
            # ASCII digits, at most 9 each: int() of a 5000-digit word raises ValueError
            if len(words) != 4 or not all(w.isascii() and w.isdigit() and len(w) <= 9 for w in words[1:]):
                raise InputError(f"{ply.name}: malformed dims comment {c[:80]!r}")
            dims = tuple(int(w) for w in words[1:])
    if not all(1 <= d <= MAX_DIM for d in dims) or math.prod(dims) > MAX_CELLS:
        raise InputError(
            f"{ply.name}: grid dims {list(dims)} must be 1..{MAX_DIM} per axis and at most {MAX_CELLS} voxels"
        )
    if len(idx) and (idx >= np.array(dims)).any():
        raise InputError(f"{ply.name}: a voxel index lies outside the grid dims {list(dims)}")
    return (dims[0], dims[1], dims[2])


@hookimpl
def repbench_register_representations(registry: Any) -> None:
    """Register `VoxelCarving`."""
    registry.add(VoxelCarving)
