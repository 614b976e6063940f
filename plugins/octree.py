"""OctoMap occupancy octree (octomap-python) fused from the train views' depth.

Every train view's depth points are endpoints (occupied) and the cells along each ray from
its camera are free, with OctoMap's per-scan rule: each cell is updated once per view, and a
cell that holds an endpoint in that view is not also updated as free. Log-odds are summed with
`prob_hit` / `prob_miss` and clamped to [`clamping_min`, `clamping_max`].

Speed (`free_space`): "full" is the reference, `OcTree.insertPointCloud` from the camera
centre, which walks every ray its whole length from the camera (hundreds of cells at 1 cm; the
issue reports over a minute on the default capture). "clipped" (default) does the same fusion in NumPy on a dense log-odds
grid over the scene bounds, with each ray *clipped to the bounds* (exact 3D-DDA cell traversal
from where the ray enters the bounds to its endpoint); the part of a ray outside the bounds
only marks empty space the map does not cover. The result is then written into an
`octomap.OcTree` (one `updateNodes` call for the occupied cells, one for the free cells,
lazily, then `updateInnerOccupancy`). Inside the bounds both modes give the same map up to
cells a ray only grazes (tested).

Leaf size: `resolution` metres, or by default `resolution_fraction` (1 %) of the scene
bounds' longest side (1.02 cm on R2D2, its former fixed 1 cm), so a 9 cm object and a 3 m one
get the same number of cells.

File: OctoMap's full `.ot` stream of a `ColorOcTree` (`write`), which octovis opens in colour:
per node a float log-odds, an RGB colour and a child byte, so it is larger than the `.bt`
binary (2 bits per leaf, no colour; about 30x smaller). Each occupied leaf's colour is the
mean colour of the depth endpoints that fell in it (`_colour_endpoints`); inner nodes take
their children's mean, as ColorOcTree does. The tree is converted to maximum likelihood
(occupied / free / unknown) and pruned before it is written, so query gives 1.0 for an
occupied leaf, 0.0 for a free leaf, and `UNKNOWN` (0.5, "no evidence either way") where no
ray reached, e.g. the inside of a solid object, and a loaded file answers every query
bit-identically. `load` also reads a plain OcTree `.bt` (what ROS exchanges), which renders
grey. Both are validated before OctoMap's reader sees them (`_bt`): its recursion on
untrusted child flags would crash the process.

Fast query: at build/load time the leaves are copied once into a dense int8 grid over their
key range (1 occupied, 0 free, -1 unknown), and a query is an index lookup with OctoMap's own
key arithmetic (floor(coord / resolution)). `query_reference` is the per-point `tree.search`;
they agree (tested). If the known region is too large for a dense grid (full rays at fine
resolution), queries fall back to the binding's vectorised `getLabels`.

Online (`core.incremental.Incremental`): `integrate` fuses one frame (the "clipped" grid's
log-odds update for its rays, or `insertPointCloud` into a live tree for "full") and adds its
endpoint colours to per-cell sums; the OcTree, its file and the lookup grid are rebuilt only
when a query, render, distance, size or save asks after new frames. `build` fuses the train
frames in stream order, several views per traversal (`view_groups`: the same per-view updates
in the same order, so the same map as integrating them one by one), then builds the tree.
Before any frame every cell is unknown (query 0.5, no occupied leaf).

Rendering ray-casts the occupied cells (`_grid.render_grid`, the 3D-DDA voxel_carving uses
too) and takes each hit leaf's colour; leaves without one (a `.bt` file) are grey, shaded by
the axis of the face hit.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.geometry import DepthPoints, ray_box, unproject_views
from repbench.core.hookspecs import hookimpl
from repbench.core.incremental import Frame, FrameGate, stream_frames, stream_header
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.plugins._bt import OT_MAGIC, validate_bt, validate_ot
from repbench.plugins._cloud import unproject_depth
from repbench.plugins._distance import GridDistance, cached_field
from repbench.plugins._grid import (
    KeySums,
    grid_lookup,
    render_grid,
    sample_surface_voxels,
    scene_length,
    voxel_centres,
)

UNKNOWN = 0.5
#: the default leaf as a fraction of the scene bounds' longest side: 1.02 cm on R2D2 (1.02 m),
#: its former fixed 1 cm, and the same cell count on any object size
RESOLUTION_FRACTION = 0.01
_GROUP = 16  # views traversed together
# and at most this many rays in a group (a single view may exceed it): the traversal holds
# every crossed cell of a group's rays at once, so without a cap its memory grew with the
# image size (1.6 GB over 189 MB of captures at 100 views of 512 px; `repbench sweep --scaling`)
_GROUP_RAYS = 1 << 18
_MAX_GRID_CELLS = 1 << 27  # dense lookup grids above this many cells fall back to getLabels
#: OctoMap's keys are 16 bits: cells farther than this from the origin are never in a tree
_OCTOMAP_KEY_HALF = 1 << 15
_FACE_SHADE = np.array([0.75, 0.6, 0.45, 0.6], np.float32)  # x, y, z faces; last: started inside


def _logodds(p: float) -> float:
    return float(np.float32(np.log(p / (1 - p))))


def octomap_keys(points: NDArray[np.float64], resolution: float) -> NDArray[np.float64]:
    """OctoMap's key arithmetic, floor(coord / resolution) as OctoMap computes it (times the
    inverse), as float64 integers: the cell of a world point."""
    return np.floor(points * (1.0 / resolution))


class LogOddsGrid:
    """OctoMap's per-scan log-odds fusion on a dense grid over a box, fed a view at a time.

    Attributes:
        k0: (3,) int64 OctoMap cell index (floor(coord / resolution)) of grid cell (0, 0, 0).
        dims: (3,) int64 cells per axis.
    """

    def __init__(
        self,
        bounds: NDArray[np.float64],
        resolution: float,
        prob_hit: float,
        prob_miss: float,
        clamping_min: float,
        clamping_max: float,
        max_range: float,
    ) -> None:
        lo, hi = np.asarray(bounds, np.float64)
        self.resolution, self.max_range = resolution, max_range
        self.k0 = np.floor(lo / resolution).astype(np.int64)
        self.dims = np.floor(hi / resolution).astype(np.int64) + 1 - self.k0
        self.logit = np.zeros(int(np.prod(self.dims)), np.float32)
        self.known = np.zeros(len(self.logit), bool)
        self._lhit, self._lmiss = np.float32(_logodds(prob_hit)), np.float32(_logodds(prob_miss))
        self._cmin, self._cmax = np.float32(_logodds(clamping_min)), np.float32(_logodds(clamping_max))

    def add_views(self, cloud: DepthPoints, sl: slice, first_view: int, views: int) -> None:
        """Fuse the rows `sl` of `cloud`, views `first_view` .. + `views`, one view after another.

        One lockstep traversal for a group of views amortises NumPy's per-call cost; the
        per-view updates are applied in view order, so the grouping never changes the result.
        """
        if sl.stop == sl.start:
            return
        free, hit = _group_cells(
            cloud, sl, first_view, views, self.resolution, self.k0, self.dims, self.max_range
        )
        for row in range(len(free)):
            occ = np.flatnonzero(hit[row])
            fidx = np.flatnonzero(free[row] & ~hit[row])
            self.logit[fidx] = np.clip(self.logit[fidx] + self._lmiss, self._cmin, self._cmax)
            self.logit[occ] = np.clip(self.logit[occ] + self._lhit, self._cmin, self._cmax)
            self.known[fidx] = True
            self.known[occ] = True

    def add_view(self, points: NDArray[np.float64], origin: NDArray[np.float64]) -> None:
        """Fuse one view: depth endpoints (P, 3) world metres seen from camera centre `origin` (3,)."""
        n = len(points)
        cloud = DepthPoints(
            points, np.zeros((n, 3), np.uint8), np.zeros(n, np.int64), np.broadcast_to(origin, (n, 3))
        )
        self.add_views(cloud, slice(0, n), 0, 1)

    def state(self) -> NDArray[np.int8]:
        """(nx, ny, nz) int8: 1 occupied, 0 free, -1 never observed."""
        state = np.full(len(self.logit), -1, np.int8)
        # OctoMap: occupied iff log-odds >= logit(0.5)
        state[self.known] = (self.logit[self.known] >= 0).astype(np.int8)
        return state.reshape(tuple(self.dims))


def clipped_fusion(
    captures: CaptureSet,
    resolution: float,
    prob_hit: float,
    prob_miss: float,
    clamping_min: float,
    clamping_max: float,
    max_range: float,
) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
    """OctoMap's per-scan log-odds fusion of every view of `captures`, in its order, on a dense
    grid over `captures.bounds` (`LogOddsGrid`, views traversed in groups).

    Returns:
        k0: (3,) int64 OctoMap cell index (floor(coord / resolution)) of grid cell (0, 0, 0).
        state: (nx, ny, nz) int8: 1 occupied, 0 free, -1 never observed.
    """
    grid = LogOddsGrid(
        captures.bounds, resolution, prob_hit, prob_miss, clamping_min, clamping_max, max_range
    )
    cloud = unproject_views(captures)
    rows = cloud.view_slices(captures.num_views)
    for g, n in view_groups([r.stop - r.start for r in rows], _GROUP, _GROUP_RAYS):
        grid.add_views(cloud, slice(rows[g].start, rows[g + n - 1].stop), g, n)
    return grid.k0, grid.state()


def endpoint_cells(points: NDArray[np.float64], resolution: float) -> NDArray[np.float64]:
    """The distinct OctoMap cells of one view's endpoints (P, 3), as cell centres (Q, 3), sorted
    by key: what OctoMap's `discretize` ray-casts instead of the points."""
    keys = octomap_keys(points, resolution)
    lo = keys.min(0)
    span = keys.max(0) - lo + 1
    if float(np.prod(span)) >= 2.0**62:  # too far apart to pack in an int64: sort the rows
        return (np.unique(keys, axis=0) + 0.5) * resolution
    # packed with the last axis fastest, a key's rank is its row's lexicographic rank, so a
    # 1-D np.unique gives np.unique(axis=0)'s rows (and order) at a fraction of its cost
    k = (keys - lo).astype(np.int64)
    s1, s2 = int(span[1]), int(span[2])
    u = np.unique((k[:, 0] * s1 + k[:, 1]) * s2 + k[:, 2])
    uniq = np.stack([u // (s1 * s2), (u // s2) % s1, u % s2], 1) + lo
    return (uniq + 0.5) * resolution


def view_groups(rays: list[int], max_views: int, max_rays: int) -> list[tuple[int, int]]:
    """Consecutive groups of views, as (first view, count): at most `max_views` views and
    `max_rays` rays each, except that a view with more rays than that is a group of its own.

    The per-view updates are applied in view order whatever the grouping, so the groups only
    bound the traversal's memory (rays x cells per ray), never change the result.
    """
    groups: list[tuple[int, int]] = []
    start, total = 0, 0
    for v, r in enumerate(rays):
        if v > start and (v - start >= max_views or total + r > max_rays):
            groups.append((start, v - start))
            start, total = v, 0
        total += r
    if rays:
        groups.append((start, len(rays) - start))
    return groups


def _group_cells(
    cloud: DepthPoints,
    sl: slice,
    first_view: int,
    views: int,
    resolution: float,
    k0: NDArray[np.int64],
    dims: NDArray[np.int64],
    max_range: float,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The cells a group of views crosses (free) and ends in (hit), as (views, cells) bool tables.

    OctoMap updates a cell once per scan, so the per-view sets are rows of a table. Rays
    longer than `max_range` (> 0) are cut there and their endpoint is not a hit.
    """
    o_all = cloud.origins[sl]
    seg = cloud.points[sl] - o_all
    own = cloud.views[sl] - first_view
    hit_ok = np.ones(len(seg), bool)
    if max_range > 0:
        length = np.linalg.norm(seg, axis=1)
        far = length > max_range
        seg[far] *= (max_range / length[far])[:, None]
        hit_ok = ~far
    ncell = int(np.prod(dims))
    box = np.array([k0, k0 + dims], np.float64) * resolution
    free = np.zeros((views, ncell), bool)
    _ray_cells(o_all, seg, own, box[0], box[1], resolution, k0, dims, free.reshape(-1))
    kend = octomap_keys((o_all + seg)[hit_ok], resolution).astype(np.int64) - k0
    inside = ((kend >= 0) & (kend < dims)).all(1)
    hit = np.zeros((views, ncell), bool)
    hit[own[hit_ok][inside], np.ravel_multi_index(kend[inside].T, dims)] = True
    return free, hit


def _ray_cells(
    o: NDArray[np.float64],
    seg: NDArray[np.float64],
    owner: NDArray[np.int64],
    box_lo: NDArray[np.float64],
    box_hi: NDArray[np.float64],
    res: float,
    k0: NDArray[np.int64],
    dims: NDArray[np.int64],
    table: NDArray[np.bool_],
) -> None:
    """Mark the cells crossed by segments o -> o + seg inside the box in `table`.

    Args:
        o, seg: (R, 3) ray starts and segments. owner: (R,) a label per ray (its view).
        table: (views * cells,) bool, row `owner` of a (views, cells) table, set in place.

    Exact traversal (Amanatides-Woo, as OctoMap's computeRayKeys) from the box entry to the
    endpoint; the endpoint's cell is included (the caller removes endpoint cells, as OctoMap
    does).
    """
    tn, tf = ray_box(o, seg, box_lo, box_hi)
    s_in, s_out = np.maximum(tn, 0.0), np.minimum(tf, 1.0)
    ok = s_out > s_in
    if not ok.any():
        return
    o, seg, s_in, s_out, owner = o[ok], seg[ok], s_in[ok], s_out[ok], owner[ok]
    _dda_walk(_dda_start(o, seg, s_in, res, k0), s_out, owner, dims, table)


_Axes = list[NDArray[Any]]


def _dda_start(
    o: NDArray[np.float64],
    seg: NDArray[np.float64],
    s_in: NDArray[np.float64],
    res: float,
    k0: NDArray[np.int64],
) -> tuple[_Axes, _Axes, _Axes, _Axes]:
    """Amanatides-Woo set-up at parameter `s_in` of each segment, per axis (1-D arrays):
    grid cell, step sign, parameter of the next cell boundary, parameter per cell."""
    kstart = np.floor((o + seg * s_in[:, None]) * (1.0 / res)).astype(np.int64) - k0
    c = [kstart[:, a].copy() for a in range(3)]
    st = [np.sign(seg[:, a]).astype(np.int64) for a in range(3)]
    tn, td = [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            inv = 1.0 / seg[:, a]
            nxt = ((c[a] + k0[a] + (st[a] > 0)) * res - o[:, a]) * inv
            tn.append(np.where(st[a] != 0, nxt, np.inf))
            td.append(np.where(st[a] != 0, res * np.abs(inv), np.inf))
    return c, st, tn, td


def _dda_walk(
    start: tuple[_Axes, _Axes, _Axes, _Axes],
    s_out: NDArray[np.float64],
    owner: NDArray[np.int64],
    dims: Any,
    table: NDArray[np.bool_],
) -> None:
    """3D-DDA in lockstep over all rays until each passes `s_out`, marking every crossed cell
    in grid `dims` as row `owner` of the flat (views * cells,) bool `table`.

    One cell per ray per iteration, on 1-D arrays per axis, elementwise ops only (a step is
    `x += step * moved`: no np.where, no masked ufunc, both several times slower). A finished
    ray is frozen on its last cell, whose repeats are harmless (the table is a set);
    finished rays are dropped every few iterations.
    """
    c, st, tn, td = start
    d0, d1, d2 = (int(x) for x in dims)
    # an axis the ray never moves on has tn = inf and is never the nearest boundary of a live
    # ray, so its step can be 0 (inf * 0 would be NaN)
    td = [np.where(st[a] != 0, td[a], 0.0) for a in range(3)]
    base = owner * (d0 * d1 * d2)
    if len(base) and int(base.max()) + d0 * d1 * d2 < 1 << 31:
        # int32 indices halve the memory traffic of the integer half of every step
        c, st, base = [x.astype(np.int32) for x in c], [x.astype(np.int32) for x in st], base.astype(np.int32)
    it = 0
    while len(base):
        # a negative index seen as unsigned is huge: one comparison per axis tests both ends
        u = np.uint32 if c[0].dtype == np.int32 else np.uint64
        ok = np.less(c[0].view(u), d0)
        ok &= np.less(c[1].view(u), d1)
        ok &= np.less(c[2].view(u), d2)
        flat = c[0] * d1
        flat += c[1]
        flat *= d2
        flat += c[2]
        flat += base
        table[flat[ok]] = True
        # the axis of the nearest boundary, ties to x then y; none once past the end
        mx = tn[0] <= tn[1]
        mx &= tn[0] <= tn[2]
        my = tn[1] <= tn[2]
        np.greater(my, mx, out=my)
        mz = mx | my
        np.logical_not(mz, out=mz)
        s_cur = np.minimum(tn[0], tn[1])
        np.minimum(s_cur, tn[2], out=s_cur)
        live = s_cur < s_out
        for a, m in enumerate((mx, my, mz)):
            m &= live
            c[a] += st[a] * m
            tn[a] += td[a] * m
        it += 1
        if it % 4 == 0 or not live.all():
            if not live.any():
                break
            if it % 4 == 0:
                c, st, tn, td = ([x[live] for x in arr] for arr in (c, st, tn, td))
                s_out, base = s_out[live], base[live]


@dataclass(frozen=True)
class OctreeParams(RepParams):
    """Build parameters of `Octree`."""

    resolution: float = param(
        0.0, "Leaf edge length in metres; 0: resolution_fraction of the bounds' longest side.", ge=0.0
    )
    resolution_fraction: float = param(
        RESOLUTION_FRACTION,
        "Leaf edge as a fraction of the scene bounds' longest side (when resolution is 0).",
        gt=0.0,
        le=1.0,
    )
    prob_hit: float = param(0.7, "Occupancy probability of a hit (endpoint) update.", gt=0.5, lt=1.0)
    prob_miss: float = param(0.4, "Occupancy probability of a miss (free-space) update.", gt=0.0, lt=0.5)
    clamping_min: float = param(
        0.1192, "Lower clamping threshold of the occupancy probability.", gt=0.0, lt=0.5
    )
    clamping_max: float = param(
        0.971, "Upper clamping threshold of the occupancy probability.", gt=0.5, lt=1.0
    )
    max_range: float = param(
        0.0, "Longest ray inserted, metres (0: unlimited); longer rays only free space.", ge=0.0
    )
    discretize: bool = param(
        False,
        "Cast one ray per distinct endpoint cell of a view, to its centre (OctoMap's "
        "insertPointCloud(discretize=true)): fewer rays, the cells a ray grazes may differ.",
    )
    free_space: str = param(
        "clipped",
        "clipped: rays from the bounds entry (NumPy fusion); full: insertPointCloud from the camera.",
        choices=("clipped", "full"),
    )


class Octree(Representation[OctreeParams]):
    """An OctoMap OcTree fused from the depth views (see the module docstring)."""

    name: ClassVar[str] = "octree"
    description: ClassVar[str] = (
        "OctoMap ColorOcTree fused from the depth views, coloured leaves (octomap-python, .ot)."
    )
    suffix: ClassVar[str] = ".ot"

    Params = OctreeParams
    #: smoke: leaves of 4 % of the bounds (5 cm on the 1.25 m test fixtures); quick and paper:
    #: the default 1 % (1.02 cm on R2D2, its former fixed 1 cm)
    profiles: ClassVar[Profiles] = {"smoke": {"resolution_fraction": 0.04}}
    #: `repbench sweep --rate-distortion`: the leaf edge as a fraction of the bounds
    rate_distortion = RateDistortion("resolution_fraction", (0.04, 0.02, 0.01))

    def __init__(self, params: OctreeParams | None = None) -> None:
        super().__init__(params)
        import octomap

        p = self.params
        # a placeholder until build or load sets the real leaf size
        self.tree: Any = octomap.ColorOcTree(p.resolution or 1.0)
        self._file = b""
        self._colour_cache: dict[tuple[int, int, int], NDArray[np.float32] | None] = {}
        self._k0 = np.zeros(3, np.int64)
        self._state = np.full((1, 1, 1), -1, np.int8)
        self._dense = True
        self.background = np.ones(3, np.float32)
        self._res = float(self.tree.getResolution())
        self._fusion: LogOddsGrid | None = None
        self._live: Any = None  # the log-odds tree of a "full" stream
        self._colours = KeySums(3)
        self._gate: FrameGate | None = None
        self._stale = False  # frames were integrated since the tree was rebuilt

    def _configure(self, tree: Any) -> None:
        p = self.params
        tree.setProbHit(p.prob_hit)
        tree.setProbMiss(p.prob_miss)
        tree.setClampingThresMin(p.clamping_min)
        tree.setClampingThresMax(p.clamping_max)

    def build(self, captures: CaptureSet) -> None:
        """Fuse every train view's depth points (and the free space before them), in stream order.

        Raises:
            InputError: no train view has a valid depth pixel.
        """
        train = captures.train_set()
        if not (np.isfinite(train.depth) & (train.depth > 0)).any():
            raise InputError("octree: no train view has a valid (finite, positive) depth pixel")
        self.begin(stream_header(captures))
        frames = list(stream_frames(captures))
        if self._fusion is None:  # "full": one insertPointCloud per frame, as online
            for frame in frames:
                self.integrate(frame)
        else:
            # the same per-view updates as `integrate`, several views per traversal
            views = [self._rays_to(unproject_depth(frame.camera, frame.depth)[0]) for frame in frames]
            cloud = DepthPoints(
                np.concatenate([np.zeros((0, 3)), *views]),
                np.zeros((sum(map(len, views)), 3), np.uint8),
                np.concatenate([np.zeros(0, np.int64), *(np.full(len(v), i) for i, v in enumerate(views))]),
                np.concatenate(
                    [
                        np.zeros((0, 3)),
                        *(
                            np.broadcast_to(f.camera.origin, v.shape)
                            for f, v in zip(frames, views, strict=True)
                        ),
                    ]
                ),
            )
            starts = np.cumsum([0, *map(len, views)])
            for g, n in view_groups(list(map(len, views)), _GROUP, _GROUP_RAYS):
                self._fusion.add_views(cloud, slice(int(starts[g]), int(starts[g + n])), g, n)
            for frame in frames:
                self._add_colours(unproject_depth(frame.camera, frame.depth)[0], frame)
                self._gate_accept(frame)
            self._stale = True
        self._sync()

    def begin(self, header: CaptureSet) -> None:
        """Start an empty map (every cell unknown) with leaves sized for `header.bounds`."""
        import octomap

        p = self.params
        res = scene_length(p.resolution, p.resolution_fraction, header.bounds)
        self._res = res
        if p.free_space == "full":
            self._live = octomap.ColorOcTree(res)
            self._configure(self._live)
            self._fusion = None
        else:
            self._fusion = LogOddsGrid(
                header.bounds, res, p.prob_hit, p.prob_miss, p.clamping_min, p.clamping_max, p.max_range
            )
            self._live = None
        box = (self._fusion.k0, self._fusion.dims) if self._fusion is not None else None
        self._colours = KeySums(3, box)
        self._gate = FrameGate(header)
        self.background = header.background.astype(np.float32).copy()
        self._stale = True

    def integrate(self, frame: Frame) -> None:
        """Fuse one frame's depth from its camera centre (free cells along each ray, its endpoint
        occupied, each cell once per frame) and add its endpoint colours.

        Raises:
            InputError: `begin` was not called, or the frame is unusable (names it and the field).
        """
        if self._gate is None:
            raise InputError("octree: integrate() before begin()")
        self._gate.check(frame)
        pts = unproject_depth(frame.camera, frame.depth)[0]
        if len(pts):
            if self._fusion is not None:
                self._fusion.add_view(self._rays_to(pts), frame.camera.origin)
            else:
                mr, disc = self.params.max_range, self.params.discretize
                self._live.insertPointCloud(pts, frame.camera.origin, mr if mr > 0 else -1.0, True, disc)
            self._add_colours(pts, frame)
            self._stale = True
        self._gate_accept(frame)

    def _rays_to(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """The ray endpoints of one view: its depth points, or their distinct cells' centres."""
        return endpoint_cells(pts, self._res) if self.params.discretize and len(pts) else pts

    def _gate_accept(self, frame: Frame) -> None:
        assert self._gate is not None
        self._gate.accept(frame)

    def _add_colours(self, pts: NDArray[np.float64], frame: Frame) -> None:
        """Add the frame's endpoint colours (0..255) to the per-cell sums (cells OctoMap can hold)."""
        valid = np.isfinite(frame.depth) & (frame.depth > 0)
        keys = octomap_keys(pts, self._res)
        near = (np.abs(keys) < _OCTOMAP_KEY_HALF).all(1)
        self._colours.add(keys[near].astype(np.int64), frame.rgb[valid][near].astype(np.float64))

    def _sync(self) -> None:
        """Rebuild the OcTree, its file and the lookup grid when frames came since the last time."""
        if not self._stale:
            return
        import octomap

        self._stale = False
        res = self._res
        if self._fusion is not None:
            tree = octomap.ColorOcTree(res)
            self._configure(tree)
            state = self._fusion.state()
            for value in (0, 1):
                idx = np.argwhere(state == value)
                if len(idx):
                    tree.updateNodes((idx + self._fusion.k0 + 0.5) * res, bool(value), True)
        else:
            tree = _copy_tree(self._live)
        _colour_cells(tree, self._colours, res)
        if tree.size() > 0:  # OctoMap's updateInnerOccupancy dereferences the root: not on no nodes
            tree.updateInnerOccupancy()  # also sets inner nodes' colours to their children's mean
            tree.writeBinary()  # discarded: it converts to max likelihood and prunes in place
        self._file = bytes(tree.write())  # the full .ot stream, colour included
        self.tree = tree
        self._colour_cache = {}
        self._index_leaves()

    def _index_leaves(self) -> None:
        res = self.tree.getResolution()
        lows, sizes, occ = [], [], []
        for leaf in self.tree.begin_leafs():
            cells = round(leaf.getSize() / res)
            lows.append(np.floor(leaf.getCoordinate() / res - cells / 2 + 0.5))
            sizes.append(cells)
            occ.append(self.tree.isNodeOccupied(leaf))
        if not lows:
            self._k0, self._state, self._dense = np.zeros(3, np.int64), np.full((1, 1, 1), -1, np.int8), True
            return
        lo = np.array(lows, np.int64)
        n = np.array(sizes, np.int64)
        state_v = np.array(occ, np.int8)
        k0 = lo.min(0)
        dims = (lo + n[:, None]).max(0) - k0
        if int(np.prod(dims)) > _MAX_GRID_CELLS:
            self._dense = False
            occ_lo, occ_n = lo[state_v == 1], n[state_v == 1]
            if len(occ_lo) == 0:
                self._k0, self._state = np.zeros(3, np.int64), np.full((1, 1, 1), -1, np.int8)
                return
            lo, n, state_v = occ_lo, occ_n, state_v[state_v == 1]
            k0 = lo.min(0)
            dims = (lo + n[:, None]).max(0) - k0
            if int(np.prod(dims)) > _MAX_GRID_CELLS:
                # render and surface_points need the occupied cells as a dense grid: refuse a
                # map (e.g. a crafted file with two occupied leaves far apart) that needs more
                raise InputError(
                    f"octree: the occupied leaves span {dims.tolist()} cells, more than the "
                    f"{_MAX_GRID_CELLS} cells (int8) this plugin indexes"
                )
        else:
            self._dense = True
        grid = np.full(tuple(dims), -1, np.int8)
        rel = lo - k0
        one = n == 1
        grid[rel[one, 0], rel[one, 1], rel[one, 2]] = state_v[one]
        for (i, j, k), s, v in zip(rel[~one], n[~one], state_v[~one], strict=True):
            grid[i : i + s, j : j + s, k : k + s] = v
        self._k0, self._state = k0, grid

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the OctoMap `.ot` stream of the ColorOcTree (`tree.write()`: per node a float
        log-odds, an RGB colour and a child byte; maximum-likelihood occupancy, pruned),
        atomically. Not the 2-bit `.bt` binary, which has no colour."""
        self._sync()
        with atomic_path(path) as tmp:
            tmp.write_bytes(self._file)
        return Path(path)

    def size(self) -> int:
        """Bytes of the `.ot` file `save` writes (the stream is kept in memory since the build)."""
        self._sync()
        return len(self._file)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a ColorOcTree `.ot` (what `save` writes) or a plain OcTree `.bt` (no colour).

        The format is told by the first line, not the extension. Either stream is validated
        first (`_bt.validate_ot`, `_bt.validate_bt`): OctoMap's readers recurse on untrusted
        child flags and a crafted file would crash the process.

        Raises:
            FileNotFoundError: no such file. InputError: not a valid OctoMap file (names it).
        """
        import octomap

        path = Path(path)
        data = path.read_bytes()
        colour = data.startswith(OT_MAGIC)
        res = (validate_ot if colour else validate_bt)(data, path.name).resolution
        rep = cls(cls.Params(resolution=res))
        # OctoMap reads a file by name; use a private copy so the path can have any characters
        with tempfile.TemporaryDirectory(prefix="repbench-octomap-") as tmp:
            copy = Path(tmp) / ("map.ot" if colour else "map.bt")
            copy.write_bytes(data)
            if colour:
                tree = octomap.ColorOcTree.read(str(copy).encode())
            else:
                tree = octomap.OcTree(res)
                if not tree.readBinary(str(copy).encode()):
                    tree = None
        if tree is None:
            raise InputError(f"{path.name}: OctoMap could not read this file")
        rep.tree, rep._file = tree, data
        rep._index_leaves()
        return rep

    # ------------------------------------------------------------------ queries
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """1.0 occupied leaf, 0.0 free leaf, `UNKNOWN` (0.5) where never observed."""
        self._sync()
        pts = check_points(points)
        lut = np.array([0.0, 1.0, UNKNOWN], np.float32)  # state -1 indexes the last entry
        if not self._dense:
            if not hasattr(self.tree, "getLabels"):  # the binding has it for OcTree only
                return self.query_reference(pts)
            return lut[np.asarray(self.tree.getLabels(pts), np.int64)]
        k = octomap_keys(pts, self.tree.getResolution()) - self._k0
        return lut[grid_lookup(self._state, k, -1)]

    def query_reference(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """The same answer from one `tree.search` per point (slow; the fast path's reference)."""
        import octomap

        self._sync()
        pts = check_points(points)
        out = np.full(len(pts), UNKNOWN, np.float32)
        for i, p in enumerate(pts):
            node = self.tree.search(p)
            with contextlib.suppress(octomap.NullPointerException):  # a null node: unknown space
                out[i] = 1.0 if self.tree.isNodeOccupied(node) else 0.0
        return out

    def _occupied(self) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        self._sync()
        res = self.tree.getResolution()
        return self._state == 1, self._k0 * res

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Ray-cast the occupied cells; depth at the entry face.

        Colour: the hit leaf's ColorOcTree colour; a leaf with none (a `.bt` file, or a leaf
        no endpoint coloured) is grey, shaded by the axis of the face hit.
        """
        occ, origin = self._occupied()
        res = self.tree.getResolution()
        coloured = isinstance(self.tree, _color_tree_type())

        def colour(cells: NDArray[np.int64], axes: NDArray[np.int64]) -> NDArray[np.float32]:
            rgb = np.repeat(_FACE_SHADE[axes][:, None], 3, axis=1)
            for i in range(len(cells) if coloured else 0):
                leaf = self._leaf_colour((int(cells[i, 0]), int(cells[i, 1]), int(cells[i, 2])), origin, res)
                if leaf is not None:
                    rgb[i] = leaf
            return rgb

        return render_grid(occ, origin, res, camera, self.background, colour)

    def _leaf_colour(
        self, cell: tuple[int, int, int], origin: NDArray[np.float64], res: float
    ) -> NDArray[np.float32] | None:
        """The colour (3,) in [0, 1] of the leaf holding a grid cell, None when it has none."""
        if cell not in self._colour_cache:
            node = self.tree.search(voxel_centres(np.array(cell), origin, res))
            value = None
            if node is not None and node.isColorSet():
                value = np.array(node.getColor(), np.float32) / 255.0
            self._colour_cache[cell] = value
        return self._colour_cache[cell]

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """`n` centres of occupied cells next to a non-occupied one, sampled with a fixed seed;
        (0, 3) while no leaf is occupied."""
        occ, origin = self._occupied()
        if not occ.any():
            return np.zeros((0, 3), np.float32)
        return sample_surface_voxels(occ, origin, self.tree.getResolution(), n, "octree: no occupied leaf")

    def stats(self) -> dict[str, Any]:
        """Counts for benchmark extra_info."""
        self._sync()
        return {
            "leaves": int(self.tree.getNumLeafNodes()),
            "occupied_cells": int((self._state == 1).sum()),
            "free_cells": int((self._state == 0).sum()),
            "resolution_m": self.tree.getResolution(),
        }

    # ------------------------------------------------------------------ distance
    #: unsigned: OctoMap leaves the inside of a solid unknown, like the unobserved outside, so
    #: the map cannot tell inside from outside
    distance_signed: ClassVar[bool] = False

    def distance(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Unsigned distance to the nearest occupied leaf cell, metres.

        The occupied cells hold the depth endpoints, so the surface runs through them: the
        answer is the distance to the nearest occupied cell centre (at the finest resolution),
        from a Euclidean distance transform over the indexed cells (`_distance.GridDistance`,
        computed once, on the first distance query after a build or load), trilinear between
        centres; beyond that grid, a KD-tree of the occupied surface cells' centres (exact).

        Args:
            points: (N, 3) world points, metres.

        Returns:
            (N,) float32 metres, >= 0; +inf everywhere while no leaf is occupied (no frame with
            depth integrated yet: no obstacle is known).

        Raises:
            InputError: `points` not (N, 3) or not finite.
        """
        pts = check_points(points)
        self._sync()
        if not (self._state == 1).any():
            return np.full(len(pts), np.inf, np.float32)
        res = float(self.tree.getResolution())
        field = cached_field(
            self,
            (self._state, self._k0, res),
            lambda: GridDistance(
                self._state == 1, (self._k0 * res).astype(np.float64), res, signed=False, what="octree"
            ),
        )
        return field(pts)


def _color_tree_type() -> type:
    import octomap

    return octomap.ColorOcTree


def _insert_full(tree: Any, captures: CaptureSet, max_range: float) -> None:
    """The reference fusion: OctoMap's `insertPointCloud` of every view from its camera centre."""
    cloud = unproject_views(captures)
    for view, rows in enumerate(cloud.view_slices(captures.num_views)):
        if rows.stop > rows.start:
            pts = cloud.points[rows]
            tree.insertPointCloud(
                pts, captures.cameras[view].origin, max_range if max_range > 0 else -1.0, True, False
            )


def _copy_tree(tree: Any) -> Any:
    """A copy of a ColorOcTree (log-odds kept) through its `.ot` stream: finishing a map
    (max likelihood, pruning) must leave the live tree of a stream as it was."""
    import octomap

    with tempfile.TemporaryDirectory(prefix="repbench-octomap-") as tmp:
        copy = Path(tmp) / "live.ot"
        copy.write_bytes(bytes(tree.write()))
        return octomap.ColorOcTree.read(str(copy).encode())


def _colour_cells(tree: Any, colours: KeySums, res: float) -> None:
    """Give every occupied leaf the mean colour of the depth endpoints that fell in it.

    Args:
        tree: an `octomap.ColorOcTree` after the occupancy updates, before pruning.
        colours: per OctoMap cell, the endpoint count and colour sums (0..255). res: leaf edge, m.
    """
    if colours.n == 0:
        return
    uniq = colours.keys()
    rgb = np.clip(np.round(colours.sums() / colours.count()[:, None]), 0, 255).astype(int)
    import octomap

    for key, (r, g, b) in zip((uniq + 0.5) * res, rgb, strict=True):
        node = tree.search(key)
        # a null node: an endpoint outside the bounds the clipped fusion covers (noisy depth or poses)
        with contextlib.suppress(octomap.NullPointerException):
            if node is not None and tree.isNodeOccupied(node):
                tree.setNodeColor(key, int(r), int(g), int(b))


@hookimpl
def repbench_register_representations(registry: Any) -> None:
    """Register `Octree`."""
    registry.add(Octree)
