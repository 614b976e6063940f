"""`gaussian_splats`: 3D Gaussian splatting (Kerbl et al. 2023) as a representation.

Built from the train views' depth points (every pixel with a finite depth inside the scene
bounds, unprojected and sub-sampled; the object masks are not used), trained
with L1 + 0.2 D-SSIM, densified and pruned on the 3DGS schedule scaled to `iterations`
(`train`). Rasterized by gsplat's CUDA kernels on a GPU with gsplat installed
(`pip install 'repbench[gsplat]'`), else by this package's PyTorch rasterizer (`raster`),
which follows the same compositing rule and is tested against a plain per-pixel loop.
Saved as the standard 3DGS PLY (`ply`), which the Inria viewers and gsplat read.

- `query`: occupancy `min(1, sum_i o_i exp(-1/2 d_i^T Sigma_i^-1 d_i))`, the opacity-weighted
  Gaussians' density at the point (each cut at 3 sigma); the harness counts a point occupied
  at >= 0.5, i.e. where the density reaches 0.5 (one Gaussian of opacity 1 at 1.18 sigma).
- `render`: the rasterizer's colour on the capture's background; depth is the expected depth
  of the composited Gaussians, NaN where their accumulated opacity is below 0.5.
- `surface_points`: depth rendering, as 2DGS and 3DGS evaluations do: the expected depth
  (`render`'s, where the accumulated opacity reaches 0.5) of `SURFACE_CAMERAS` train
  cameras spread over the train list, unprojected, and drawn with a fixed seed. The cameras
  are stored in the file; a file without them (a foreign 3DGS PLY) falls back to the centres
  of the Gaussians that are not near-transparent (opacity >= 0.01).

The photometric targets are `CaptureSet.target_rgb` (the harness's image targets); nothing
else of the build reads the masks, and `build_info()["masks"]` says so ("none").
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.incremental import Frame, FrameGate
from repbench.core.params import RepParams, param
from repbench.core.representation import Profiles, RateDistortion, Representation, check_points
from repbench.core.resources import Resources
from repbench.plugins import _neural as N
from repbench.plugins.gaussian_splats import gaussians as G
from repbench.plugins.gaussian_splats import ply, raster
from repbench.plugins.gaussian_splats import train as T
from repbench.plugins.gaussian_splats.online import OnlineConfig, OnlineTrainer

#: Gaussians below this opacity are left out of the centres fallback of `surface_points`
#: (3DGS prunes below 0.005)
SURFACE_MIN_OPACITY = 0.01
#: train cameras whose rendered depth `surface_points` unprojects (kept in the file)
SURFACE_CAMERAS = 8


@dataclass(frozen=True)
class GaussianSplatsParams(RepParams):
    iterations: int = param(3000, "Training steps (one train view each).", ge=1)
    sh_degree: int = param(
        3, "Spherical-harmonics degree of the colour (bands added during training).", ge=0, le=3
    )
    init_points: int = param(
        10000,
        "Gaussians drawn from the train depth points at the start (at most max_gaussians).",
        ge=1,
        le=1 << 24,
    )
    max_gaussians: int = param(
        30000, "Gaussian budget: densification never grows past it (the size lever).", ge=1, le=1 << 24
    )
    init_opacity: float = param(0.1, "Opacity of the initial Gaussians.", gt=0, lt=1)
    lr_means: float = param(1.6e-4, "Position learning rate x scene scale (start).", gt=0)
    lr_means_final: float = param(1.6e-6, "Position learning rate x scene scale (end, exponential).", gt=0)
    lr_scales: float = param(5e-3, "Log-scale learning rate.", gt=0)
    lr_quats: float = param(1e-3, "Rotation learning rate.", gt=0)
    lr_opacity: float = param(5e-2, "Opacity-logit learning rate.", gt=0)
    lr_sh: float = param(2.5e-3, "Colour (f_dc) learning rate; the higher bands take 1/20 of it.", gt=0)
    ssim_lambda: float = param(0.2, "Loss weight of D-SSIM against L1 (3DGS: 0.2).", ge=0, le=1)
    densify: bool = param(True, "Clone, split and prune on the scaled 3DGS schedule.")
    opacity_reset: bool = param(
        True, "Reset opacities every 1/10 of the run (3DGS: 3000 of 30000), at least 200 steps apart."
    )
    grow_grad2d: float = param(2e-4, "Mean view-space gradient (NDC) above which a Gaussian grows.", gt=0)
    grow_scale3d: float = param(
        0.01, "Largest scale (x scene scale) up to which growth clones, above splits.", gt=0
    )
    prune_opacity: float = param(0.005, "Gaussians below this opacity are pruned.", ge=0, lt=0.5)
    prune_scale3d: float = param(0.1, "Gaussians larger than this x scene scale are pruned.", gt=0)
    time_budget: float = param(
        0.0,
        "Stop training after this many seconds (0: none, as in every profile); the schedule "
        "stays step-based. With a budget the steps reached, and so the map, depend on the "
        "machine's speed and load (build_info records steps and time_limited).",
        ge=0,
    )
    seed: int = param(0, "Seed of the initial draw, view order and splits.", ge=0)
    device: str = param(
        "auto", "auto (CUDA when present, else CPU), cpu or cuda.", choices=("auto", "cpu", "cuda")
    )
    backend: str = param(
        "auto",
        "Rasterizer: auto (gsplat on CUDA when installed, else torch), torch or gsplat (CUDA).",
        choices=("auto", "torch", "gsplat"),
    )
    threads: int = param(
        1, "torch CPU threads during build; 0 keeps torch's (1 measured fastest on the shared CPU).", ge=0
    )
    log_every: int = param(50, "Steps between history entries.", ge=1)
    online_steps_per_frame: int = param(
        4, "Online (integrate): Adam steps (one buffered view each) per integrated frame.", ge=1, le=100_000
    )
    online_recent_fraction: float = param(
        0.5, "Online: probability that a step trains on the latest frame (else a keyframe).", ge=0, le=1
    )
    online_keyframe_every: int = param(
        1,
        "Online: every k-th integrated frame is a keyframe (k doubles when the buffer is full).",
        ge=1,
        le=10_000,
    )
    online_keyframes: int = param(
        64,
        "Online: keyframes kept at most (plus the latest frame); bounds the buffer's memory.",
        ge=1,
        le=10_000,
    )
    online_seed_points: int = param(
        2000,
        "Online: new Gaussians seeded per frame at most, where the map does not cover it.",
        ge=0,
        le=1 << 24,
    )

    def validate(self) -> None:
        if self.lr_means_final > self.lr_means:
            raise ParamError(
                f"GaussianSplatsParams.lr_means_final: must be <= lr_means ({self.lr_means}), "
                f"got {self.lr_means_final}"
            )


class GaussianSplatsMap(Representation[GaussianSplatsParams]):
    """3D Gaussians fitted to the train views (see the module doc for query, render, surface).

    Online (`Incremental`): `begin` starts with no Gaussians over the header's bounds and
    `integrate` seeds Gaussians where a frame sees the map empty and trains on a bounded
    keyframe buffer (`repbench.plugins.gaussian_splats.online`); between frames every query
    answers on the Gaussians so far, and with none the map is empty (occupancy 0, the
    background, no surface points). `incremental_tolerance` is None: the online map is a
    different map by design (seeded per frame, a fixed number of steps per frame, no
    clone/split), so it is not compared with `build`'s.
    """

    name: ClassVar[str] = "gaussian_splats"
    description: ClassVar[str] = (
        "3D Gaussian splatting (3DGS recipe; gsplat on CUDA, PyTorch rasterizer on CPU)"
    )
    suffix: ClassVar[str] = ".ply"
    resources = Resources(cpus=2, gpu=True, memory_bytes=2 << 30)
    #: the rate-distortion sweep's size lever: the Gaussian budget
    rate_distortion = RateDistortion("max_gaussians", (1000, 3000, 10000, 30000))
    #: Every profile is a number of steps, never seconds, so the same command gives the same
    #: map on a busy machine as on an idle one (`time_budget` stays an explicit option, and
    #: build_info then records the steps reached).
    #: smoke: 20 steps from 200 Gaussians (degree 1), about a second on the 32x32 fixture.
    #: quick: 400 steps on their own scaled 3DGS schedule (one thread: on the shared 2-core
    #: machine a second thread made each step slower, not faster). On the 2-core AMD EPYC
    #: (benchmarks/neural_cost.py, 2026-12-21, default capture): 162 CPU s of build, 15 of
    #: evaluation (1M-point query 10, 11 renders 2, surface points 2), 27.65 dB held out (its
    #: run's row, load 2-4: 148.8 CPU s of build, 167.0 in the child in all); the
    #: former 120 s budget (1000-step schedule) stopped where the load let it, 26.1 to 27.3 dB.
    #: With the analytic compositing backward (2026-12-21, load 5): 123.6 CPU s of build
    #: against 177.4 with the former rasterizer in the same session, 27.652 dB both.
    #: paper: 3DGS's own 30 000 steps.
    profiles: ClassVar[Profiles] = {
        "smoke": {"iterations": 20, "sh_degree": 1, "init_points": 200, "max_gaussians": 600, "log_every": 5},
        "quick": {"iterations": 400},
        "paper": {"iterations": 30000, "max_gaussians": 300000},
    }
    #: measured total CPU seconds of a run (build and the harness's evaluation, all threads) on
    #: the default capture, on the 2-core EPYC, rounded up about 20 %: quick from the run's row
    #: (child CPU s), smoke from benchmarks/neural_cost.py's total plus about 10 s of the run's
    #: own (imports, loading, saving, LPIPS)
    expected_cpu_s: ClassVar[Mapping[str, float]] = {"smoke": 28.0, "quick": 200.0}

    incremental_tolerance: ClassVar[float | None] = None

    Params = GaussianSplatsParams

    def __init__(self, params: GaussianSplatsParams | None = None) -> None:
        super().__init__(params)
        self.gaussians: G.Gaussians | None = None
        self.background = np.ones(3, np.float32)
        self.history = T.History()
        self._grid: G.DensityGrid | None = None
        #: the train cameras `surface_points` renders (`SURFACE_CAMERAS`, spread over the list)
        self.cameras: list[Camera] = []
        #: whether the last build stopped at a seconds limit before `iterations` steps
        self.time_limited = False
        #: frames integrated by the online mapper (`begin` / `integrate`); None for a batch build
        self.frames: int | None = None
        self._online: OnlineTrainer | None = None
        self._gate: FrameGate | None = None

    # ------------------------------------------------------------------ build
    def _device_backend(self) -> tuple[torch.device, str]:
        p = self.params
        dev = N.resolve_device(p.device)
        backend = p.backend
        if backend == "auto":
            backend = "gsplat" if dev.type == "cuda" and raster.gsplat_available() else "torch"
        if backend == "gsplat" and dev.type != "cuda":
            raise ParamError("GaussianSplatsParams.backend: gsplat needs device cuda (none is in use)")
        return dev, backend

    def build(
        self, captures: CaptureSet, callback: T.Callback | None = None, max_seconds: float | None = None
    ) -> None:
        """Train on `captures.train_set()`.

        Args:
            captures: the capture set; only its train split is used.
            callback: called at each logged step as `callback(step, train_seconds, gaussians)`;
                return True to stop. Its time is not counted as training time.
            max_seconds: stop after this much training time.
        """
        p = self.params
        train = captures.train_set()
        dev, backend = self._device_backend()
        with N.torch_threads(p.threads):
            torch.manual_seed(p.seed)
            self.background = train.background.astype(np.float32)
            # the budget caps the initial draw too, so max_gaussians alone sets the size
            n0 = min(p.init_points, p.max_gaussians)
            init = G.init_from_depth(train, n0, p.sh_degree, p.init_opacity, p.seed)
            init = G.Gaussians(**{k: v.to(dev) for k, v in init.tensors().items()})
            bg = torch.from_numpy(self.background).to(dev)
            limits = [t for t in (max_seconds, p.time_budget or None) if t is not None]
            limit = min(limits) if limits else None
            cfg = self._config(backend, limit)
            g, self.history = T.train(init, train, bg, cfg, callback)
            h = self.history
            # the loop stops at the first step whose training time reaches the limit
            self.time_limited = bool(
                limit is not None and h.step and h.step[-1] < p.iterations and h.seconds[-1] >= limit
            )
            self.gaussians = G.Gaussians(**{k: v.cpu() for k, v in g.tensors().items()})
            self._grid = None
            self.cameras = spread_cameras(train.cameras, SURFACE_CAMERAS)
            self._check_health(train)

    # ------------------------------------------------------------------ online
    def begin(self, header: CaptureSet) -> None:
        """Start an empty map (no Gaussians) over `header`'s bounds (the `Incremental` capability)."""
        p = self.params
        dev, backend = self._device_backend()
        self._gate = FrameGate(header)
        self.frames = 0
        self.time_limited = False
        self.background = header.background.astype(np.float32)
        self._grid = None
        self.cameras = []
        online = OnlineConfig(
            steps_per_frame=p.online_steps_per_frame,
            recent_fraction=p.online_recent_fraction,
            keyframe_every=p.online_keyframe_every,
            keyframes=p.online_keyframes,
            seed_points=p.online_seed_points,
        )
        with N.torch_threads(p.threads):
            torch.manual_seed(p.seed)
            bg = torch.from_numpy(self.background).to(dev)
            self._online = OnlineTrainer(
                self._config(backend, None), online, (header.bounds[0], header.bounds[1]), bg, dev
            )
            self._sync()

    def integrate(self, frame: Frame) -> None:
        """Seed, buffer and train on `frame` (see `repbench.plugins.gaussian_splats.online`).

        Raises:
            InputError: the frame is refused (`FrameGate`); the map is unchanged.
            RuntimeError: `begin` was not called.
        """
        if self._gate is None or self._online is None or self.frames is None:
            raise RuntimeError("gaussian_splats: begin() before integrate()")
        self._gate.check(frame)
        with N.torch_threads(self.params.threads):
            self._online.add(frame)
        self.frames += 1
        self._gate.accept(frame)
        self._sync()

    def refine(self, steps: int) -> None:
        """Run `steps` more steps on the keyframe buffer without a new frame."""
        if self._online is None:
            return
        with N.torch_threads(self.params.threads):
            self._online.run(steps)
        self._sync()

    def _sync(self) -> None:
        """The map's Gaussians, history and cameras from the online trainer's state."""
        assert self._online is not None
        self.gaussians = self._online.gaussians()
        self.history = self._online.history
        self.cameras = spread_cameras(self._online.cameras(), SURFACE_CAMERAS)
        self._grid = None

    @property
    def buffer_frames(self) -> int:
        """Frames in the online keyframe buffer (0 for a batch build)."""
        return len(self._online.buffer) if self._online is not None else 0

    def _config(self, backend: str, max_seconds: float | None) -> T.TrainConfig:
        p = self.params
        return T.TrainConfig(
            iterations=p.iterations,
            seed=p.seed,
            sh_degree=p.sh_degree,
            lr_means=p.lr_means,
            lr_means_final=p.lr_means_final,
            lr_scales=p.lr_scales,
            lr_quats=p.lr_quats,
            lr_opacity=p.lr_opacity,
            lr_sh=p.lr_sh,
            ssim_lambda=p.ssim_lambda,
            densify=p.densify,
            opacity_reset=p.opacity_reset,
            max_gaussians=p.max_gaussians,
            grow_grad2d=p.grow_grad2d,
            grow_scale3d=p.grow_scale3d,
            prune_opacity=p.prune_opacity,
            prune_scale3d=p.prune_scale3d,
            backend=backend,
            log_every=p.log_every,
            max_seconds=max_seconds,
        )

    def _check_health(self, train: CaptureSet) -> None:
        """Classify the run on up to two train views (build never sees the test split):
        "diverged" on a non-finite loss, PSNR or parameter, "collapsed" when no better than a
        constant image (`repbench.core.metrics.is_collapsed`), else "ok"."""
        h = self.history
        if h.status == "diverged":
            return
        g = self._ready()
        if not all(bool(torch.isfinite(t).all()) for t in g.tensors().values()):
            h.status = "diverged"
            return
        N.judge_train_views(h, self.render, train)

    def build_info(self) -> dict[str, Any]:
        """Run health for the harness and sweeps: status ("ok", "collapsed", "diverged"), final
        loss, train-view PSNR and its constant baselines, steps reached and training seconds,
        the steps asked for ("iterations"), "time_limited" (True when a seconds limit, the
        `time_budget` option or build's `max_seconds`, stopped the run before them: the map
        then depends on the machine's speed and load), Gaussians, and the masks the build
        used ("none": the depth points are not masked)."""
        h = self.history
        return {
            **N.build_info(h),
            "iterations": self.params.iterations,
            "time_limited": self.time_limited,
            "gaussians": len(self.gaussians) if self.gaussians is not None else 0,
            "masks": "none",
        }

    # ------------------------------------------------------------------ queries
    def _ready(self) -> G.Gaussians:
        if self.gaussians is None:
            raise RuntimeError("gaussian_splats: build() or load() first")
        return self.gaussians

    def query(self, points: NDArray[np.floating]) -> NDArray[np.float32]:
        pts = check_points(points)
        g = self._ready()
        if self._grid is None:
            self._grid = G.build_density_grid(g)
        return np.clip(G.density(self._grid, pts), 0.0, 1.0).astype(np.float32)

    @torch.no_grad()
    def render(self, camera: Camera) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """One view: rgb (H, W, 3) float32 in [0, 1] on the background; depth (H, W) float32
        metres (expected depth), NaN where the accumulated opacity is below 0.5; with no
        Gaussians (an online map before its first frame), the background and NaN."""
        g = self._ready()
        if len(g) == 0:
            rgb = np.broadcast_to(self.background, (camera.height, camera.width, 3)).copy()
            return rgb.astype(np.float32), np.full((camera.height, camera.width), np.nan, np.float32)
        dev, backend = self._device_backend()
        if dev.type != "cpu":
            g = G.Gaussians(**{k: v.to(dev) for k, v in g.tensors().items()})
        bg = torch.from_numpy(self.background).to(dev)
        old_threads = torch.get_num_threads()
        if self.params.threads > 0:  # renders run on as many threads as training did
            torch.set_num_threads(self.params.threads)
        try:
            out = T.render_view(g, raster.View.of(camera, dev), g.degree, bg, backend)
        finally:
            torch.set_num_threads(old_threads)
        rgb = out.rgb.clamp(0, 1).cpu().numpy().astype(np.float32)
        return rgb, out.depth.cpu().numpy().astype(np.float32)

    def surface_points(self, n: int) -> NDArray[np.float32]:
        """(n, 3) float32 points on the rendered surface, drawn with a fixed seed.

        Depth rendering: each stored camera's expected depth (NaN where the opacity is below
        0.5) unprojected. Measured on the default capture by benchmarks/splat_surface.py (one
        quick-profile build, both point sets of the same map, against the seen surface):
        F-score 0.625 (precision 0.540, recall 0.741, Chamfer-L1 13.0 mm) from the rendered
        depth against 0.293 (0.308, 0.279, 17.3 mm) from the Gaussians' centres, which lie
        within about a Gaussian's extent of the surface (0.175 in another quick build of
        the same capture). Expected, not median, depth: the same on both rasterizers (gsplat's
        3DGS kernels render expected depth, not a median). With no camera,
        or no pixel reaching opacity 0.5, the centres of the Gaussians that are not
        near-transparent (opacity >= `SURFACE_MIN_OPACITY`; all of them if none).
        """
        if len(self._ready()) == 0:  # an online map with no Gaussians yet: nothing to sample
            return N.empty_surface()
        pts = [cam.unproject(self.render(cam)[1])[0] for cam in self.cameras]
        pool: NDArray[np.floating] = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(pool) == 0:
            pool = self._visible_centres()
        rng = np.random.default_rng(0)
        return pool[rng.integers(0, len(pool), n)].astype(np.float32)

    def _visible_centres(self) -> NDArray[np.float32]:
        """(M, 3) centres of the Gaussians with opacity >= SURFACE_MIN_OPACITY (all, if none)."""
        g = self._ready()
        means = g.means.numpy()
        seen = torch.sigmoid(g.opacity_logits).numpy() >= SURFACE_MIN_OPACITY
        pool = means[seen] if seen.any() else means
        if len(pool) == 0:
            raise RuntimeError("gaussian_splats: the map holds no Gaussians")
        return pool

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        return ply.write(path, self._ready(), self.background, self.params.to_dict(), self.cameras)

    def size(self) -> int:
        return ply.size(self._ready(), self.background, self.params.to_dict(), self.cameras)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a 3DGS PLY (ours, or any other: default parameters at its SH degree).

        Raises:
            FileNotFoundError: no such file. InputError: a malformed file, or parameters
            that fail `Params`' bounds or disagree with the file's SH degree (names the file).
        """
        g, background, params, cameras = ply.read(path)
        name = Path(path).name
        try:
            p = cls.Params(**params) if params is not None else cls.Params(sh_degree=g.degree)
        except (TypeError, ParamError) as exc:
            raise InputError(f"{name}: bad params comment: {exc}") from None
        if p.sh_degree != g.degree:
            raise InputError(f"{name}: params say sh_degree {p.sh_degree}, the file holds degree {g.degree}")
        rep = cls(p)
        rep.gaussians = g
        rep.background = background
        rep.cameras = cameras
        return rep


def spread_cameras(cameras: list[Camera], k: int) -> list[Camera]:
    """At most `k` of `cameras`, evenly spread over the list (first and last included)."""
    if not cameras:
        return []
    idx = np.linspace(0, len(cameras) - 1, min(k, len(cameras))).round().astype(int)
    return [cameras[int(i)] for i in idx]
