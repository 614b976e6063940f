"""`tiny_nerf`: the paper's NeRF network as a representation, saved as safetensors.

The file holds the network's float32 weights, the packed visual-hull grid (fast mode) and,
in the safetensors metadata (a dict of str), the config, the train cameras' poses and
intrinsics (so a loaded model can compute `surface_points`) and the training history.

Fast-mode defaults, each kept because a measurement on the 2-core AMD EPYC (avx512_bf16,
torch 2.13 CPU) showed it helps (see benchmarks/nerf_training.py and the report):
visual-hull sampling with ray skipping (22 % of train rays meet the hull; the hull interval is
0.37 m of the 1.23 m near..far), 32 samples inside the hull, 512 rays per step run as chunks
of 4096 samples, bf16 autocast where detected (AVX512-BF16 or AMX; 2.4x fewer CPU seconds
than fp32 for the same held-out PSNR, below), one thread (2 threads: 1.7x one thread on an
idle machine, but one wins when other jobs load the cores, and the run's time limit counts
CPU seconds per thread). The queries and renders run on the build's threads and precision.

No `distance` (the optional capability): the network is a density field, not a distance
field. sigma has no metric meaning (it is not Lipschitz, so sphere tracing on it is unsound),
and there is no surface to measure to without choosing a density threshold and extracting
an iso-surface on a grid, which would measure that grid (the voxel map's answer) with an
arbitrary threshold, not the NeRF. A NeRF trained with a distance head (NeuS, VolSDF) would
have one; this paper's network has none.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Self

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import Field

from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.core.resources import Resources
from repbench.core.schema import Document, count, finite
from repbench.plugins import _neural as N
from repbench.plugins._carving import silhouette_problem
from repbench.plugins.tiny_nerf import rays as R
from repbench.plugins.tiny_nerf import train as T
from repbench.plugins.tiny_nerf.model import TinyNeRF

FORMAT = "repbench.tiny_nerf/1"
#: the largest image side of a stored camera (surface_points renders full train images)
MAX_IMAGE_SIDE = 4096
#: samples (rays x samples per ray) rendered per chunk
RENDER_CHUNK_SAMPLES = 4096 * 32
#: points per chunk of `query` (the network's activations stay a few MB per layer)
QUERY_CHUNK = 65536


@dataclass(frozen=True)
class TinyNeRFParams(RepParams):
    """Build parameters of `TinyNeRFMap`."""

    mode: str = param(
        "fast",
        "Trainer: fast (hull sampling, bf16, small batches) or reference (paper).",
        choices=("fast", "reference"),
    )
    num_freqs: int = param(9, "L, positional-encoding frequencies (input 3 + 6 L).", ge=1, le=32)
    lr: float = param(5e-4, "Adam learning rate (peak, after warm-up).", gt=0)
    seed: int = param(0, "Seed of the init, ray batches and sample jitter.", ge=0)
    iterations: int = param(5000, "Training steps.", ge=1)
    rays_per_batch: int = param(
        512, "Rays per step (fast mode; reference uses one whole image).", ge=1, le=1 << 20
    )
    samples_per_ray: int = param(
        32, "Samples per ray (reference: near..far; fast: inside the hull).", ge=1, le=1024
    )
    near: float = param(0.0, "Near distance in metres; 0 takes the capture set's.", ge=0)
    far: float = param(0.0, "Far distance in metres; 0 takes the capture set's.", ge=0)
    device: str = param(
        "auto", "auto (CUDA when present, else CPU), cpu or cuda.", choices=("auto", "cpu", "cuda")
    )
    precision: str = param(
        "auto",
        "auto (bf16 autocast where the hardware has bf16), fp32 or bf16.",
        choices=("auto", "fp32", "bf16"),
    )
    threads: int = param(
        1, "torch CPU threads during build; 0 keeps torch's setting (1 measured fastest).", ge=0
    )
    chunk_points: int = param(
        4096, "Samples per forward/backward chunk (fast mode; gradients accumulate).", ge=1, le=1 << 22
    )
    hull: bool = param(
        True, "Fast mode: sample inside the masks' visual hull where they outline an object (build_info)."
    )
    hull_resolution: int = param(64, "Visual-hull grid cells per axis (fast mode).", ge=4, le=512)
    warmup_steps: int = param(100, "Learning-rate warm-up steps (fast mode).", ge=0)
    lr_final: float = param(0.1, "Learning-rate factor reached at the last step (fast mode).", gt=0, le=1)
    grad_clip: float = param(1.0, "Gradient-norm clip, 0 = off (fast mode).", ge=0)
    log_every: int = param(25, "Steps between history entries.", ge=1)

    def validate(self) -> None:
        if self.near > 0 and self.far > 0 and self.far <= self.near:
            raise ParamError(f"TinyNeRFParams.far: must be > near ({self.near}), got {self.far}")


class TinyNeRFMap(Representation[TinyNeRFParams]):
    """The paper's network (positional encoding, 6x256 + 64 ReLU MLP) fitted to the captures.

    `query` gives occupancy `1 - exp(-sigma * delta)` with delta = (far - near) /
    samples_per_ray metres (the opacity one training sample at that point would have); zero
    outside the bounds and, in fast mode, outside the visual hull. `render` renders full
    images in chunks; `surface_points` unprojects rendered depth of the train cameras.

    No online mode (the `Incremental` capability): see `online_not_applicable`.
    """

    name: ClassVar[str] = "tiny_nerf"
    description: ClassVar[str] = (
        "The paper's NeRF MLP (positional encoding, 8 layers), fast or reference training"
    )
    suffix: ClassVar[str] = ".safetensors"
    resources = Resources(cpus=2, gpu=True, memory_bytes=1 << 30)

    Params = TinyNeRFParams
    #: why there is no online mode (`begin` / `integrate`); the harness's `not_applicable` reason
    online_not_applicable: ClassVar[str] = (
        "its fast mode samples inside the visual hull of all the train masks, known only after "
        "the last frame, and a step of its 8-layer MLP costs about 0.3 CPU s on 2 cores, under "
        "one step per frame of a 10 Hz stream"
    )
    #: smoke: 30 steps of 64 rays x 16 samples on a 24^3 hull (about 1.5 s on a 32x32 capture).
    #: quick: 750 fast steps, sized to a third of the quick run's limit (900 CPU seconds per
    #: thread) on the 2-core AMD EPYC (avx512_bf16, no AMX; benchmarks/neural_cost.py,
    #: 2026-12-21, default capture): 0.30 CPU s a step in bf16, 227 CPU s of build, 27 of
    #: evaluation (1M-point query 5, occupancy centres 1, 11 renders 11, surface points 10),
    #: 23.70 dB held out; its run's row (repbench run, load 2-4): 209.5 CPU s of build, 226.8
    #: in the child in all, 231.6 s wall (the first figures were under load 7-10). The former
    #: 3000 steps cost about 930 CPU s of build here (28.91 dB on the Intel Xeon with AMX,
    #: README), over the limit on this CPU. bf16 against fp32 on the same 300 steps: 20.767
    #: against 20.766 dB held out, 96 against 235 CPU s of build.
    #: paper: 5000 steps of the paper's settings (L = 9, lr 5e-4) in fast mode.
    profiles: ClassVar[Profiles] = {
        "smoke": {
            "iterations": 30,
            "rays_per_batch": 64,
            "samples_per_ray": 16,
            "hull_resolution": 24,
            "warmup_steps": 5,
            "log_every": 10,
        },
        "quick": {"iterations": 750},
        "paper": {"iterations": 5000},
    }
    #: measured total CPU seconds of a run (build and the harness's evaluation, all threads) on
    #: the default capture, on the 2-core EPYC above, rounded up about 20 %: quick from the run's
    #: row (child CPU s), smoke from benchmarks/neural_cost.py's total plus about 10 s of the
    #: run's own (imports, loading, saving, LPIPS)
    expected_cpu_s: ClassVar[Mapping[str, float]] = {"smoke": 30.0, "quick": 275.0}
    #: `repbench sweep --rate-distortion`: the network has no width parameter, so its points
    #: trade training steps for quality at one size
    rate_distortion = RateDistortion("iterations", (500, 1000, 2000, 4000))

    def __init__(self, params: TinyNeRFParams | None = None) -> None:
        super().__init__(params)
        self.model: TinyNeRF | None = None
        self.scene: T.Scene | None = None
        self.cameras: list[Camera] = []
        self.history = T.History()
        self.bf16 = False
        self.masks_used = False
        self.sampling = "not built"

    # ------------------------------------------------------------------ build

    def build(
        self, captures: CaptureSet, callback: T.Callback | None = None, max_seconds: float | None = None
    ) -> None:
        """Train on `captures.train_set()`.

        Args:
            captures: the capture set; only its train split is used.
            callback: called at each logged step as `callback(step, train_seconds, model)`;
                return True to stop. Its own time is not counted as training time.
            max_seconds: stop after this much training time.
        """
        p = self.params
        train = captures.train_set()
        # bf16 is "auto" only in fast mode: the reference mode is the paper's fp32 recipe
        st = N.setup(p.device, p.precision, p.near, p.far, train, bf16_auto=p.mode == "fast")
        dev, self.bf16, near, far = st.device, st.bf16, st.near, st.far
        with N.torch_threads(p.threads):
            torch.manual_seed(p.seed)
            lo, hi = train.bounds
            grid, self.masks_used, self.sampling = self._hull(train, dev)
            self.scene = _scene(lo, hi, near, far, train.background, grid, dev)
            self.model = TinyNeRF(p.num_freqs, 1.0 / self.scene.half).to(dev)
            self.cameras = list(train.cameras)
            self.history = T.train(self.model, train, self.scene, self._train_config(max_seconds), callback)
            self._check_health(train)

    def _hull(self, train: CaptureSet, dev: torch.device) -> tuple[torch.Tensor | None, bool, str]:
        """The fast mode's visual hull (R, R, R) bool, or None; whether the masks were used; and
        where the samples go, in words (recorded in `build_info`).

        The hull needs masks that outline an object seen from outside; where they cannot
        (`_carving.silhouette_problem`: cameras inside the scene, masks over the whole frame)
        the masks are not used and every pixel is sampled in the near..far band, as `hull=False`.
        """
        p = self.params
        if p.mode != "fast":
            return None, False, "near..far band of whole images (reference mode; no masks)"
        if not p.hull:
            return None, False, "near..far band of every pixel (hull=False; no masks)"
        problem = silhouette_problem(train)
        if problem is not None:
            return None, False, f"near..far band of every pixel; the masks were not used: {problem}"
        grid = torch.from_numpy(R.carve_visual_hull(train, p.hull_resolution)).to(dev)
        return grid, True, f"inside the visual hull of the train masks ({p.hull_resolution}^3 grid)"

    def _train_config(self, max_seconds: float | None) -> T.TrainConfig:
        """The trainer's settings from the params; the fast-mode levers are off in reference mode."""
        p = self.params
        fast = p.mode == "fast"
        return T.TrainConfig(
            mode=p.mode,
            lr=p.lr,
            seed=p.seed,
            iterations=p.iterations,
            rays_per_batch=p.rays_per_batch,
            samples_per_ray=p.samples_per_ray,
            bf16=self.bf16,
            log_every=p.log_every,
            max_seconds=max_seconds,
            warmup_steps=p.warmup_steps if fast else 0,
            lr_final=p.lr_final if fast else 1.0,
            grad_clip=p.grad_clip if fast else 0.0,
            chunk_points=p.chunk_points if fast else 1 << 62,
        )

    def _check_health(self, train: CaptureSet) -> None:
        """Classify the run on up to two train views (build never sees the test split)."""
        N.judge_train_views(self.history, self.render, train)

    def build_info(self) -> dict[str, Any]:
        """The training run's health for the harness and sweeps: final loss, status ("ok",
        "collapsed", "diverged"), train-view PSNR and its constant baselines, steps and seconds;
        "masks_used" (bool: whether the train masks' visual hull placed the samples) and
        "sampling" (where the samples went, and why the masks were not used when they were not).
        """
        return {**N.build_info(self.history), "masks_used": self.masks_used, "sampling": self.sampling}

    # ------------------------------------------------------------------ queries
    def _ready(self) -> tuple[TinyNeRF, T.Scene]:
        if self.model is None or self.scene is None:
            raise RuntimeError("tiny_nerf: build() or load() first")
        return self.model, self.scene

    @property
    def query_delta(self) -> float:
        """The delta of `query`, metres: (far - near) / samples_per_ray."""
        _, scene = self._ready()
        return (scene.far - scene.near) / self.params.samples_per_ray

    @torch.inference_mode()
    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        """Occupancy (N,) float32 in [0, 1] at world points (N, 3) in metres (see the class doc).

        Only points inside the bounds and the hull reach the network, QUERY_CHUNK at a time,
        under the build's precision (bf16 autocast where the build used it: half the CPU
        seconds of fp32 on the AVX512-BF16 EPYC, 1M points in about 5 CPU s).
        """
        pts = check_points(points)
        model, scene = self._ready()
        out = np.zeros(len(pts), np.float32)
        model.eval()
        with N.torch_threads(self.params.threads):  # the build's threads (its CPU-time limit counts them)
            self._query_into(out, pts, model, scene)
        return out

    def _query_into(
        self, out: NDArray[np.float32], pts: NDArray[np.float64], model: TinyNeRF, scene: T.Scene
    ) -> None:
        """`query`'s chunks, written into `out` (N,)."""
        dev = scene.centre.device
        delta = self.query_delta
        for s in range(0, len(pts), QUERY_CHUNK):
            x = torch.from_numpy(pts[s : s + QUERY_CHUNK].astype(np.float32)).to(dev)
            inside = ((x >= scene.lo) & (x <= scene.hi)).all(-1) & scene.in_grid(x)
            if not bool(inside.any()):
                continue
            idx = torch.nonzero(inside).squeeze(1)
            with T.autocast(dev, self.bf16):
                _, sigma = model((x[idx] - scene.centre) / scene.half)
            occ = torch.zeros(len(x), device=dev)
            occ[idx] = 1.0 - torch.exp(-sigma.float() * delta)
            out[s : s + len(x)] = occ.clamp(0, 1).cpu().numpy()

    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Full image, rendered in chunks of RENDER_CHUNK_SAMPLES samples (bin midpoints, deterministic).

        Returns:
            rgb (H, W, 3) float32 in [0, 1]; depth (H, W) float32 metres, NaN where the
            opacity is below 0.5.
        """
        model, scene = self._ready()
        # a fixed sample budget per chunk (4096 rays at 32 samples): memory does not grow
        # with samples_per_ray
        chunk = max(1, RENDER_CHUNK_SAMPLES // self.params.samples_per_ray)
        with N.torch_threads(self.params.threads):
            return T.render_camera(model, scene, camera, self.params.samples_per_ray, self.bf16, chunk)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """(n, 3) points unprojected from rendered depth of the train cameras.

        Renders at most 8 train views (spread over the list), pools the points and draws
        `n` of them with a fixed seed. If no pixel reaches opacity 0.5 (an untrained
        model), falls back to the `n` highest-occupancy centres of a 32^3 grid of the bounds.
        """
        _, scene = self._ready()
        lo, hi = scene.lo.cpu().numpy(), scene.hi.cpu().numpy()
        return N.rendered_surface_points(n, self.cameras, self.render, self.query, lo, hi)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        from safetensors.torch import save_file

        model, scene = self._ready()
        tensors = {k: v.detach().float().cpu().contiguous() for k, v in model.state_dict().items()}
        if scene.grid is not None:
            tensors["hull_grid_bits"] = torch.from_numpy(np.packbits(scene.grid.cpu().numpy().reshape(-1)))
        sc = SceneDoc(
            lo=scene.lo.tolist(),
            hi=scene.hi.tolist(),
            near=scene.near,
            far=scene.far,
            background=scene.background.tolist(),
            grid_shape=list(scene.grid.shape) if scene.grid is not None else None,
        )
        meta = N.safetensors_meta(
            FORMAT, self.params.to_dict(), sc.model_dump(), self.bf16, self.cameras, self.history, None
        )
        meta["num_freqs"] = str(model.num_freqs)
        meta["density_scale"] = repr(model.density_scale)
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata=meta)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a file written by `save`, checking every size it declares before allocating.

        The metadata's params must pass `Params`' bounds (so `num_freqs`, `samples_per_ray`
        and `hull_resolution` are capped), the tensors must have exactly the shapes the
        config's network has (checked from the header, before any tensor is read), the hull
        grid must fit `hull_resolution` and its bit tensor, and the cameras' images at most
        MAX_IMAGE_SIDE pixels a side.

        Raises:
            FileNotFoundError: no such file. InputError: anything malformed (names the file).
        """
        return N.load_named(Path(path), "tiny_nerf", cls._read)

    @classmethod
    def _read(cls, path: Path) -> Self:
        def expected(meta: dict[str, str], params: TinyNeRFParams) -> dict[str, N.TensorSpec]:
            if meta.get("num_freqs") != str(params.num_freqs):
                raise InputError(f"metadata num_freqs {meta.get('num_freqs')!r} != params {params.num_freqs}")
            shape = _grid_shape(N.meta_entry(meta, "scene", SceneDoc), params.hull_resolution)
            with torch.device("meta"):  # shapes only: nothing is allocated
                model = TinyNeRF(params.num_freqs)
            want = {k: (tuple(v.shape), "F32") for k, v in model.state_dict().items()}
            if shape is not None:
                want["hull_grid_bits"] = (((int(np.prod(shape)) + 7) // 8,), "U8")
            return want

        meta, params, tensors = N.read_checked(path, FORMAT, "tiny_nerf", cls.Params, expected)
        sc: SceneDoc = N.meta_entry(meta, "scene", SceneDoc)
        density_scale = _density_scale(meta.get("density_scale"))
        model = TinyNeRF(params.num_freqs, density_scale)  # small: num_freqs <= 32
        shape = _grid_shape(sc, params.hull_resolution)
        rep = cls(params)
        dev = N.resolve_device(params.device)
        grid = None
        if shape is not None:
            bits = np.unpackbits(tensors.pop("hull_grid_bits").numpy().astype(np.uint8))[
                : int(np.prod(shape))
            ]
            grid = torch.from_numpy(bits.astype(bool).reshape(shape)).to(dev)
        lo, hi = np.asarray(sc.lo, np.float64), np.asarray(sc.hi, np.float64)
        if not ((lo < hi).all() and sc.near < sc.far):
            raise InputError(
                f"metadata scene: bounds {sc.lo}..{sc.hi} or near/far {sc.near}, {sc.far} are empty"
            )
        rep.scene = _scene(lo, hi, sc.near, sc.far, np.array(sc.background, np.float32), grid, dev)
        model.load_state_dict(tensors, strict=True)
        rep.model = model.to(dev)
        rep.bf16 = N.read_bf16(meta)
        rep.cameras = N.meta_cameras(meta, MAX_IMAGE_SIDE)
        rep.history = T.History.from_dict(N.meta_history(meta))
        return rep


class SceneDoc(Document):
    """The "scene" metadata entry: bounds, near and far in metres, the background colour, and
    the hull grid's shape (cells per axis; null without a hull)."""

    lo: N.Vec3
    hi: N.Vec3
    near: Annotated[float, finite(ge=0.0, le=N.MAX_EXTENT_M)]
    far: Annotated[float, finite(gt=0.0, le=N.MAX_EXTENT_M)]
    background: N.Colour
    grid_shape: Annotated[list[Annotated[int, count(1)]], Field(min_length=3, max_length=3)] | None = None


def _density_scale(value: str | None) -> float:
    """The metadata's "density_scale" (a float's repr): finite and > 0."""
    try:
        scale = float(value) if value is not None and len(value) <= 64 else math.nan
    except ValueError:
        scale = math.nan
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"metadata density_scale {value!r} must be a finite number > 0")
    return scale


def _grid_shape(sc: SceneDoc, cap: int) -> tuple[int, int, int] | None:
    """The hull grid's shape: None, or 3 ints in [1, cap] (hull_resolution)."""
    value = sc.grid_shape
    if value is None:
        return None
    if not all(1 <= v <= cap for v in value):
        raise InputError(
            f"metadata scene: grid_shape {value} must lie in [1, hull_resolution={cap}] per axis"
        )
    return (value[0], value[1], value[2])


def _scene(
    lo: Any, hi: Any, near: float, far: float, background: Any, grid: torch.Tensor | None, dev: torch.device
) -> T.Scene:
    lo_t = torch.tensor(np.asarray(lo, np.float32), device=dev)
    hi_t = torch.tensor(np.asarray(hi, np.float32), device=dev)
    centre = (lo_t + hi_t) / 2
    half = float(((hi_t - lo_t) / 2).max())
    bg = torch.tensor(np.asarray(background, np.float32), device=dev)
    return T.Scene(centre, half, lo_t, hi_t, float(near), float(far), bg, grid)
