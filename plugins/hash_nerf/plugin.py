"""`hash_nerf`: a multiresolution hash-grid radiance field (Instant-NGP's design, PyTorch only).

File (safetensors): `encoding.table` (all levels' hash tables, float16 when `fp16_tables`,
else float32), the MLPs' float32 weights, `occupancy_bits` (the occupancy grid, packed
bits); metadata (a dict of str): the format, the params, the scene (bounds, near/far,
background, marching step, density scale), the train cameras (for `surface_points`) and the
training history. `load` checks every declared size against the params' bounds and the
tensors' header shapes before reading any tensor.

When `fp16_tables` is set, the trained tables are rounded to float16 at the end of the build,
so the built map and the saved one render identically.

How it works: the field (`field.HashField`) maps a point of the bounds to a density and a
colour through the hash encoding (`encoding`) and two small MLPs; rays march through an
occupancy grid that skips empty cells (`render`); the batch trainer fits random ray batches
of all train views with Adam (`train`), the online trainer a bounded keyframe buffer frame by
frame (`online`). The finest resolution follows the train views' pixel footprint
(`auto_finest_resolution`). Why the defaults are what they are (threads, precision, levels,
learning rate and its decay, the render step, no masks) is measured in
docs/neural-training.md ("hash_nerf's defaults").
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Self

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.incremental import Frame, FrameGate
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.core.resources import Resources
from repbench.core.schema import Document, finite
from repbench.plugins import _neural as N
from repbench.plugins.hash_nerf import train as T
from repbench.plugins.hash_nerf.encoding import GridSpec
from repbench.plugins.hash_nerf.field import HashField, OccupancyGrid
from repbench.plugins.hash_nerf.hull import mask_hull
from repbench.plugins.hash_nerf.online import OnlineConfig, OnlineTrainer
from repbench.plugins.hash_nerf.render import Scene, render_camera

FORMAT = "repbench.hash_nerf/1"
#: the largest image side of a stored camera (surface_points renders full train images)
MAX_IMAGE_SIDE = 4096
#: stored cameras at most (each is a few hundred bytes of JSON)
MAX_CAMERAS = N.MAX_CAMERAS
#: a fresh field's density over the occupancy threshold (a faint fog just under it)
INIT_DENSITY_OVER_THRESHOLD = 0.5
#: rays per render chunk
RENDER_CHUNK = 4096
#: points per chunk of `query`
QUERY_CHUNK = 65536
#: the automatic finest resolution's cells per pixel footprint, and its cap (Instant-NGP's
#: default finest resolution)
CELLS_PER_PIXEL = 2.0
AUTO_FINEST_MAX = 2048


def auto_finest_resolution(train: CaptureSet, base_resolution: int) -> int:
    """Cells per axis of the bounds' longest side that make a finest cell 1 / CELLS_PER_PIXEL
    of a pixel's footprint: the bounds' longest side over the median, over the train views, of
    (distance from the camera to the bounds' centre, at least a quarter of that side) / fy.

    Why tie it to the pixels: cells much finer than a pixel's footprint add entries no single
    ray pins down (the train views overfit more: 34.1 against 33.6 dB at 3.6 and 2 cells per
    footprint, the held-out views within 0.12 dB; docs/neural-training.md), and a fixed count
    would be too coarse for larger images. Clamped to [base_resolution, AUTO_FINEST_MAX].
    """
    lo, hi = train.bounds
    return finest_for(lo, hi, train.cameras, base_resolution)


def finest_for(
    lo: NDArray[np.floating], hi: NDArray[np.floating], cameras: list[Camera], base_resolution: int
) -> int:
    """`auto_finest_resolution` of the bounds [lo, hi] (metres) seen by `cameras`."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    side = float((hi - lo).max())
    centre = (lo + hi) / 2
    foot = [max(float(np.linalg.norm(c.origin - centre)), side / 4) / c.fy for c in cameras]
    cells = CELLS_PER_PIXEL * side / float(np.median(foot)) if foot else AUTO_FINEST_MAX
    return int(min(max(round(cells), base_resolution), AUTO_FINEST_MAX))


@dataclass(frozen=True)
class HashNeRFParams(RepParams):
    levels: int = param(8, "L, resolution levels of the hash encoding.", ge=1, le=32)
    features: int = param(4, "F, features per level.", choices=(1, 2, 4, 8))
    log2_table: int = param(17, "T: at most 2^T table entries per level (the size lever).", ge=8, le=22)
    base_resolution: int = param(16, "Coarsest level's cells per axis of the bounds.", ge=2, le=1 << 12)
    finest_resolution: int = param(
        0,
        "Finest level's cells per axis of the bounds; 0: CELLS_PER_PIXEL (2) cells per pixel "
        "footprint of the train views (`auto_finest_resolution`), at most AUTO_FINEST_MAX.",
        ge=0,
        le=1 << 16,
    )
    lr: float = param(4e-2, "Adam learning rate (peak, after warm-up).", gt=0, le=1)
    lr_final: float = param(0.03, "Learning-rate factor reached at the last step.", gt=0, le=1)
    warmup_steps: int = param(50, "Learning-rate warm-up steps.", ge=0)
    weight_decay: float = param(1e-6, "Adam weight decay of the MLPs (not the tables).", ge=0)
    seed: int = param(0, "Seed of the init, ray batches, jitter and grid updates.", ge=0)
    iterations: int = param(2000, "Training steps.", ge=1)
    rays_per_batch: int = param(1024, "Rays per step.", ge=1, le=1 << 20)
    march_steps: int = param(
        96, "Marching steps along the bounds' diagonal (step = diagonal / march_steps).", ge=4, le=4096
    )
    render_oversample: int = param(
        2,
        "Render (and surface_points) marching in steps this many times shorter than training's "
        "(1: the training step).",
        ge=1,
        le=16,
    )
    occ_resolution: int = param(48, "Occupancy-grid cells per axis of the bounds.", ge=4, le=256)
    occ_every: int = param(8, "Steps between occupancy-grid updates.", ge=1)
    occ_warmup: int = param(64, "Steps during which an update visits every cell (later: a quarter).", ge=0)
    early_stop: float = param(
        1e-3, "Drop samples whose transmittance is below this (0: keep all).", ge=0, lt=1
    )
    hull: bool = param(False, "Also restrict the occupancy grid to the masks' visual hull.")
    fp16_tables: bool = param(True, "Store the hash tables as float16 (half the file size).")
    near: float = param(0.0, "Near distance in metres; 0 takes the capture set's.", ge=0)
    far: float = param(0.0, "Far distance in metres; 0 takes the capture set's.", ge=0)
    device: str = param(
        "auto", "auto (CUDA when present, else CPU), cpu or cuda.", choices=("auto", "cpu", "cuda")
    )
    precision: str = param(
        "fp32",
        "MLPs: fp32, bf16 autocast, or auto (bf16 where the hardware has it; measured 2x slower "
        "than fp32 for these 64-wide MLPs on the AMX CPU, so not the default).",
        choices=("auto", "fp32", "bf16"),
    )
    threads: int = param(
        1,
        "torch CPU threads during build; 0 keeps torch's setting (1: fastest on the shared 2 cores).",
        ge=0,
        le=1024,
    )
    log_every: int = param(25, "Steps between history entries.", ge=1)
    online_steps_per_frame: int = param(
        4, "Online (integrate): Adam steps run on the keyframe buffer per integrated frame.", ge=1, le=100_000
    )
    online_rays_per_batch: int = param(512, "Online: rays per step.", ge=1, le=1 << 20)
    online_recent_fraction: float = param(
        0.25,
        "Online: share of a step's rays drawn from the latest frame (the rest from the buffer).",
        ge=0,
        le=1,
    )
    online_keyframe_every: int = param(
        1,
        "Online: every k-th integrated frame is a keyframe (k doubles when the buffer is full).",
        ge=1,
        le=10_000,
    )
    online_keyframes: int = param(
        128,
        "Online: keyframes kept at most (plus the latest frame); bounds the buffer's memory.",
        ge=1,
        le=10_000,
    )

    def validate(self) -> None:
        if 0 < self.finest_resolution < self.base_resolution:
            raise ParamError(
                f"HashNeRFParams.finest_resolution: must be >= base_resolution "
                f"({self.base_resolution}), got {self.finest_resolution}"
            )
        if self.near > 0 and self.far > 0 and self.far <= self.near:
            raise ParamError(f"HashNeRFParams.far: must be > near ({self.near}), got {self.far}")

    def spec(self) -> GridSpec:
        """The hash grid these params describe (a built map's params have a finest resolution)."""
        if self.finest_resolution == 0:
            raise ParamError("HashNeRFParams.finest_resolution: 0 (auto) is resolved by build(), not here")
        return GridSpec(
            self.levels, self.features, self.log2_table, self.base_resolution, self.finest_resolution
        )


class HashNeRFMap(Representation[HashNeRFParams]):
    """A hash-grid radiance field trained on the captures, sampled through its occupancy grid.

    `query` gives occupancy `1 - exp(-sigma * delta)` with delta the marching step (metres:
    the opacity one training sample at that point would have); zero outside the bounds and
    in empty occupancy cells (render skips those too). `render` marches full images;
    `surface_points` unprojects the rendered depth of up to 8 train cameras.

    Online (`Incremental`): `begin` sets up an empty field over the header's bounds and
    `integrate` trains it frame by frame from a bounded keyframe buffer
    (`repbench.plugins.hash_nerf.online`); between frames every query answers on the field so
    far, and with no frame the map is empty (occupancy 0, the background, no surface points).
    `incremental_tolerance` is None: the online map is a different map by design, a fixed
    number of steps per frame on the frames seen so far, not `iterations` steps on all views,
    so it is not compared with `build`'s.
    """

    name: ClassVar[str] = "hash_nerf"
    description: ClassVar[str] = (
        "Hash-grid radiance field (Instant-NGP: multiresolution hash encoding, occupancy grid)"
    )
    suffix: ClassVar[str] = ".safetensors"
    resources = Resources(cpus=2, gpu=True, memory_bytes=2 << 30)
    #: `repbench sweep --rate-distortion`: the hash tables' size, log2 entries per level
    rate_distortion = RateDistortion("log2_table", (13, 15, 17, 19))
    #: smoke: a 4-level, 2^12 grid, 20 steps of 128 rays (seconds on a 32x32 capture).
    #: quick: 400 steps of the defaults: 26 dB held out at about 190 steps, 27.9 dB at 400,
    #: 29 CPU seconds in all (benchmarks/hash_nerf_steps.py at load 2; 2-5x that in wall time
    #: on the shared 2-core machine at load 8-15).
    #: On the 2-core AMD EPYC (avx512_bf16, no AMX; benchmarks/neural_cost.py, 2026-12-21) the
    #: quick run costs 37-46 CPU s of build (two runs) and 6 of evaluation (1M-point query 0.7,
    #: 11 renders 2.9, surface points 2.0; 28 when the evaluation ran on torch's 2 threads
    #: instead of the build's one, under load), 27.91 dB held out; its run's row (repbench run,
    #: load 2-4): 35.1 CPU s of build, 46.4 in the child in all.
    #: paper: the defaults, 2000 steps.
    profiles: ClassVar[Profiles] = {
        "smoke": {
            "levels": 4,
            "features": 2,
            "log2_table": 12,
            "base_resolution": 4,
            "finest_resolution": 32,
            "iterations": 20,
            "rays_per_batch": 128,
            "march_steps": 32,
            "occ_resolution": 16,
            "occ_every": 4,
            "occ_warmup": 8,
            "warmup_steps": 5,
            "lr": 2e-2,
            "lr_final": 0.1,  # tens of steps: a shallower decay (the default's 0.03 is for thousands)
            "log_every": 10,
        },
        "quick": {"iterations": 400},
    }
    #: measured total CPU seconds of a run (build and the harness's evaluation, all threads) on
    #: the default capture, on the 2-core EPYC, rounded up about 20 %: quick from the run's row
    #: (child CPU s), smoke from benchmarks/neural_cost.py's total plus about 10 s of the run's
    #: own (imports, loading, saving, LPIPS)
    expected_cpu_s: ClassVar[Mapping[str, float]] = {"smoke": 20.0, "quick": 56.0}

    incremental_tolerance: ClassVar[float | None] = None

    Params = HashNeRFParams

    def __init__(self, params: HashNeRFParams | None = None) -> None:
        super().__init__(params)
        self.field: HashField | None = None
        self.scene: Scene | None = None
        self.cameras: list[Camera] = []
        self.history = T.History()
        self.bf16 = False
        #: frames integrated by the online mapper (`begin` / `integrate`); None for a batch build
        self.frames: int | None = None
        self._online: OnlineTrainer | None = None
        self._gate: FrameGate | None = None
        self._background = np.ones(3, np.float32)
        #: the stream's header, and whether the finest resolution waits for the first frame
        self._header: CaptureSet | None = None
        self._auto = False

    # ------------------------------------------------------------------ build
    def build(
        self, captures: CaptureSet, callback: T.Callback | None = None, max_seconds: float | None = None
    ) -> None:
        """Train on `captures.train_set()`.

        Args:
            captures: the capture set; only its train split is used.
            callback: called at each logged step as `callback(step, train_seconds, field)`;
                return True to stop. Its own time is not counted as training time.
            max_seconds: stop after this much training time.
        """
        train = captures.train_set()
        if self.params.finest_resolution == 0:  # the file stores the resolved value
            self.params = self.params.replace(
                finest_resolution=auto_finest_resolution(train, self.params.base_resolution)
            )
        p = self.params
        self.frames, self._online, self._gate = None, None, None
        with N.torch_threads(p.threads):
            self._setup(train)
            field, scene = self._ready()
            if p.hull:
                scene.grid.restrict(
                    torch.from_numpy(mask_hull(train, train.bounds[0], train.bounds[1], p.occ_resolution))
                )
            self.cameras = list(train.cameras)
            self.history = T.train(field, train, scene, self._config(max_seconds), callback)
            self._round_tables()
            self._check_health(train)

    def _setup(self, captures: CaptureSet) -> None:
        """A fresh field and scene over `captures`' bounds (the params' finest resolution resolved)."""
        p = self.params
        st = N.setup(p.device, p.precision, p.near, p.far, captures)
        dev, self.bf16, near, far = st.device, st.bf16, st.near, st.far
        torch.manual_seed(p.seed)
        lo, hi = captures.bounds
        step = float(np.linalg.norm(hi - lo)) / p.march_steps
        grid = OccupancyGrid(_t(lo, dev), _t(hi, dev), p.occ_resolution)
        self._background = captures.background.astype(np.float32)
        self.scene = _scene(lo, hi, near, far, captures.background, step, p.march_steps, grid, dev)
        self.field = HashField(p.spec(), INIT_DENSITY_OVER_THRESHOLD * grid.threshold_sigma).to(dev)

    def _config(self, max_seconds: float | None) -> T.TrainConfig:
        p = self.params
        return T.TrainConfig(
            lr=p.lr,
            seed=p.seed,
            iterations=p.iterations,
            rays_per_batch=p.rays_per_batch,
            bf16=self.bf16,
            warmup_steps=p.warmup_steps,
            lr_final=p.lr_final,
            weight_decay=p.weight_decay,
            occ_every=p.occ_every,
            occ_warmup=p.occ_warmup,
            early_stop=p.early_stop,
            log_every=p.log_every,
            max_seconds=max_seconds,
        )

    def _round_tables(self) -> None:
        """Round the tables to float16 when `fp16_tables`: what the file holds is what the map renders."""
        if self.params.fp16_tables and self.field is not None:
            with torch.no_grad():
                table = self.field.encoding.table
                table.copy_(table.half().float())

    # ------------------------------------------------------------------ online
    def begin(self, header: CaptureSet) -> None:
        """Start an empty map over `header`'s bounds (the `Incremental` capability).

        With the automatic finest resolution (0), the field is made again at the first
        frame, whose camera gives the pixel footprint (`auto_finest_resolution`); until then
        the map is empty: occupancy 0, the background rendered, no surface points.
        """
        self._gate = FrameGate(header)
        self.frames = 0
        self.history = T.History()
        self.cameras = []
        self._header = header
        p = self.params
        self._auto = p.finest_resolution == 0
        if self._auto:  # resolved at the first frame; a placeholder till then
            self.params = p.replace(finest_resolution=p.base_resolution)
        with N.torch_threads(p.threads):
            self._setup(header)
            # the trainer is made now, before the stream starts (its optimizer's first use
            # costs seconds of imports); an automatic resolution remakes it at the first frame
            self._online = self._trainer()
            self._ready()[1].grid.bits.zero_()  # nothing seen: empty everywhere

    def integrate(self, frame: Frame) -> None:
        """Buffer `frame` and run `online_steps_per_frame` steps on the buffer (see
        `repbench.plugins.hash_nerf.online`).

        Raises:
            InputError: the frame is refused (`FrameGate`); the map is unchanged.
            RuntimeError: `begin` was not called.
        """
        if self._gate is None or self.frames is None:
            raise RuntimeError("hash_nerf: begin() before integrate()")
        self._gate.check(frame)
        with N.torch_threads(self.params.threads):
            if self.frames == 0:
                self._first_frame(frame)
            trainer = self._online
            assert trainer is not None
            trainer.add(frame, self._background)
            self.history = trainer.history
            self.cameras = trainer.cameras()
        self.frames += 1
        self._gate.accept(frame)

    def _first_frame(self, frame: Frame) -> None:
        """At the first frame: the field remade when its resolution is automatic (this
        frame's camera gives the pixel footprint), and every cell occupied until seen."""
        p = self.params
        if self._auto and self._header is not None:
            lo, hi = self._header.bounds
            self.params = p.replace(finest_resolution=finest_for(lo, hi, [frame.camera], p.base_resolution))
            self._setup(self._header)
            self._online = self._trainer()
        self._ready()[1].grid.bits.fill_(True)

    def _trainer(self) -> OnlineTrainer:
        field, scene = self._ready()
        p = self.params
        online = OnlineConfig(
            steps_per_frame=p.online_steps_per_frame,
            rays_per_batch=p.online_rays_per_batch,
            recent_fraction=p.online_recent_fraction,
            keyframe_every=p.online_keyframe_every,
            keyframes=p.online_keyframes,
        )
        return OnlineTrainer(field, scene, self._config(None), online)

    def refine(self, steps: int) -> None:
        """Run `steps` more steps on the keyframe buffer without a new frame (a mapper with
        time to spare: after the last frame, or while waiting for the next)."""
        if self._online is None:
            return
        with N.torch_threads(self.params.threads):
            self._online.run(steps)

    @property
    def buffer_frames(self) -> int:
        """Frames in the online keyframe buffer (0 for a batch build)."""
        return len(self._online.buffer) if self._online is not None else 0

    def _empty(self) -> bool:
        """Whether the map has integrated no frame yet (an online map after `begin`)."""
        return self.frames == 0

    def _check_health(self, train: CaptureSet) -> None:
        """Classify the run on up to two train views (build never sees the test split)."""
        N.judge_train_views(self.history, self.render, train)

    def build_info(self) -> dict[str, Any]:
        """The run's health for the harness and sweeps: final loss, status ("ok", "collapsed",
        "diverged"), train-view PSNR and its constant baselines, steps, seconds, the field
        samples of the last logged step (how much the occupancy grid skips), and the masks
        the build used: "none" (the grid comes from the field's own density) or "hull" (the
        `hull` lever restricted the grid to the masks' visual hull), and the finest resolution
        used (the automatic one where the params asked for 0)."""
        h = self.history
        return {
            **N.build_info(h),
            "samples_last_step": h.samples[-1] if h.samples else 0,
            "occupied_fraction": self.occupied_fraction(),
            "bf16": self.bf16,
            "masks": "hull" if self.params.hull else "none",
            "finest_resolution": self.params.finest_resolution,  # resolved when auto (0)
        }

    def occupied_fraction(self) -> float:
        """Fraction of occupancy cells marked occupied (0 before a build)."""
        return float(self.scene.grid.bits.float().mean()) if self.scene is not None else 0.0

    # ------------------------------------------------------------------ queries
    def _ready(self) -> tuple[HashField, Scene]:
        if self.field is None or self.scene is None:
            raise RuntimeError("hash_nerf: build() or load() first")
        return self.field, self.scene

    @property
    def query_delta(self) -> float:
        """The delta of `query`, metres: the marching step."""
        return self._ready()[1].step

    @torch.inference_mode()
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        pts = check_points(points)
        field, scene = self._ready()
        out = np.zeros(len(pts), np.float32)
        field.eval()
        with N.torch_threads(self.params.threads):  # the build's threads (its CPU-time limit counts them)
            self._query_into(out, pts, field, scene)
        return out

    def _query_into(
        self, out: NDArray[np.float32], pts: NDArray[np.float64], field: HashField, scene: Scene
    ) -> None:
        """`query`'s chunks of QUERY_CHUNK points, written into `out` (N,)."""
        dev = scene.lo.device
        for s in range(0, len(pts), QUERY_CHUNK):
            x = torch.from_numpy(pts[s : s + QUERY_CHUNK].astype(np.float32)).to(dev)
            inside = scene.grid.lookup(x)  # False outside the bounds and in empty cells
            if not bool(inside.any()):
                continue
            idx = torch.nonzero(inside).squeeze(1)
            sigma = field.density(scene.normalise(x[idx]), self.bf16)
            occ = torch.zeros(len(x), device=dev)
            occ[idx] = 1.0 - torch.exp(-sigma * scene.step)
            out[s : s + len(x)] = occ.clamp(0, 1).cpu().numpy()

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Full image: rgb (H, W, 3) float32 in [0, 1]; depth (H, W) float32 metres, NaN where
        the opacity is below 0.5. Deterministic (step midpoints)."""
        field, scene = self._ready()
        with N.torch_threads(self.params.threads):  # the build's threads, as in `query`
            return render_camera(field, scene, camera, self.bf16, RENDER_CHUNK, self.params.render_oversample)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """(n, 3) points unprojected from the rendered depth of up to 8 train cameras (spread
        over the list; an online map's: its buffered frames'), drawn with a fixed seed. If no
        pixel reaches opacity 0.5 (an untrained field), the `n` highest-occupancy centres of a
        32^3 grid of the bounds; (0, 3) for an online map that has integrated no frame."""
        _, scene = self._ready()
        if self._empty():
            return N.empty_surface()
        lo, hi = scene.lo.cpu().numpy(), scene.hi.cpu().numpy()
        return N.rendered_surface_points(n, self.cameras, self.render, self.query, lo, hi)

    # ------------------------------------------------------------------ files
    def _tensors(self) -> dict[str, torch.Tensor]:
        field, scene = self._ready()
        tensors = {k: v.detach().float().cpu().contiguous() for k, v in field.state_dict().items()}
        if self.params.fp16_tables:
            tensors["encoding.table"] = tensors["encoding.table"].half()
        bits = scene.grid.bits.cpu().numpy().reshape(-1)
        tensors["occupancy_bits"] = torch.from_numpy(np.packbits(bits))
        return tensors

    def save(self, path: str | os.PathLike[str]) -> Path:
        from safetensors.torch import save_file

        field, scene = self._ready()
        sc = SceneDoc(
            lo=scene.lo.tolist(),
            hi=scene.hi.tolist(),
            near=scene.near,
            far=scene.far,
            background=scene.background.tolist(),
            step=scene.step,
            density_scale=field.density_scale,
        )
        meta = N.safetensors_meta(
            FORMAT, self.params.to_dict(), sc.model_dump(), self.bf16, self.cameras, self.history, self.frames
        )
        with atomic_path(path) as tmp:
            save_file(self._tensors(), str(tmp), metadata=meta)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a file written by `save`, checking every size it declares before allocating.

        The params must pass `Params`' bounds; the tensors' header shapes and dtypes must be
        exactly those of the params' network and grid (checked before any tensor is read);
        the scene numbers must be finite; at most MAX_CAMERAS cameras of at most
        MAX_IMAGE_SIDE pixels a side.

        Raises:
            FileNotFoundError: no such file. InputError: anything malformed (names the file).
        """
        return N.load_named(Path(path), "hash_nerf", cls._read)

    @classmethod
    def _read(cls, path: Path) -> Self:
        meta, params, tensors = N.read_checked(
            path, FORMAT, "hash_nerf", cls.Params, lambda _, p: _expected_shapes(p)
        )
        sc: SceneDoc = N.meta_entry(meta, "scene", SceneDoc)
        lo, hi = np.asarray(sc.lo, np.float64), np.asarray(sc.hi, np.float64)
        if not (lo < hi).all() or not sc.near < sc.far:
            raise InputError(
                f"metadata scene: bounds {sc.lo}..{sc.hi} or near/far {sc.near}, {sc.far} are empty"
            )
        cameras = N.meta_cameras(meta, MAX_IMAGE_SIDE)
        dev = N.resolve_device(params.device)
        rep = cls(params)
        r = params.occ_resolution
        bits = np.unpackbits(tensors.pop("occupancy_bits").numpy().astype(np.uint8))[: r**3].astype(bool)
        grid = OccupancyGrid(_t(lo, dev), _t(hi, dev), r)
        grid.set_bits(torch.from_numpy(bits))
        bg = np.asarray(sc.background, np.float32)
        rep.scene = _scene(lo, hi, sc.near, sc.far, bg, sc.step, params.march_steps, grid, dev)
        rep._background = bg
        field = HashField(params.spec(), sc.density_scale)
        tensors["encoding.table"] = tensors["encoding.table"].float()
        field.load_state_dict(tensors, strict=True)
        rep.field = field.to(dev)
        rep.bf16 = N.read_bf16(meta)
        rep.cameras = cameras
        rep.history = T.History.from_dict(N.meta_history(meta))
        rep.frames = N.meta_frames(meta)
        return rep


class SceneDoc(Document):
    """The "scene" metadata entry: bounds, near and far in metres, the background colour,
    the marching step (metres) and the field's density scale (1/metre)."""

    lo: N.Vec3
    hi: N.Vec3
    near: Annotated[float, finite(ge=0.0, le=N.MAX_EXTENT_M)]
    far: Annotated[float, finite(gt=0.0, le=N.MAX_EXTENT_M)]
    background: N.Colour
    step: Annotated[float, finite(gt=0.0, le=N.MAX_EXTENT_M)]
    density_scale: Annotated[float, finite(gt=0.0, le=1e30)]


def _expected_shapes(params: HashNeRFParams) -> dict[str, N.TensorSpec]:
    """Header (shape, dtype) of every tensor a file of these params holds; the network made
    here is small (the table is the only large tensor, and it is made on the meta device)."""
    with torch.device("meta"):
        field = HashField(params.spec())
    want = {k: (tuple(v.shape), "F32") for k, v in field.state_dict().items()}
    if params.fp16_tables:
        want["encoding.table"] = (want["encoding.table"][0], "F16")
    want["occupancy_bits"] = (((params.occ_resolution**3 + 7) // 8,), "U8")
    return want


def _t(x: Any, dev: torch.device) -> torch.Tensor:
    return torch.tensor(np.asarray(x, np.float32), device=dev)


def _scene(
    lo: Any,
    hi: Any,
    near: float,
    far: float,
    background: Any,
    step: float,
    march_steps: int,
    grid: OccupancyGrid,
    dev: torch.device,
) -> Scene:
    # a ray crosses the box in at most diagonal / step = march_steps steps (+1 for the jitter)
    return Scene(
        _t(lo, dev), _t(hi, dev), float(near), float(far), _t(background, dev), step, march_steps + 1, grid
    )
