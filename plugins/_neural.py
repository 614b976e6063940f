"""What the three trained plugins (tiny_nerf, hash_nerf, gaussian_splats) share.

A plugin may not import another plugin, so their common pieces live here, a plugin-only
kernel on `repbench.core` alone: device and bf16 resolution, the CPU-thread setting of a
build, the safetensors reader (every size checked before a tensor is read) and load wrapper
(a malformed file is an InputError naming it), the metadata checks of cameras and
3-vectors, JSON-safe floats, the training history's dict form, the health verdict,
`build_info`'s common fields and the training-loop scaffolding (timing, divergence,
progress, logging, callback, time limit).
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Generic, Self, TypeVar

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import Field

from repbench.core import progress
from repbench.core import schema as S
from repbench.core.atomic import finite_or_none
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.metrics import constant_baselines, is_collapsed, psnr
from repbench.core.schema import Document, Number, Text, count, parse_json, read_document, validate

#: seconds of training between progress reports (see `repbench.core.progress`)
PROGRESS_SECONDS = 1.0

T = TypeVar("T")

#: non-finite floats to None in nested dicts and lists: JSON has no NaN, and the metadata must
#: stay readable by other languages (the core's own rule, one copy)
finite = finite_or_none


# ------------------------------------------------------------------ device
def bf16_supported(device: torch.device) -> bool:
    """Whether bf16 matmuls are fast here: CUDA with bf16, or a CPU with AVX512-BF16 / AMX.

    Detected, not assumed: without these instructions bf16 autocast is many times slower.
    """
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        fn = getattr(torch.cpu, probe, None)
        if fn is not None:
            with contextlib.suppress(Exception):
                if fn():
                    return True
    return False


def resolve_device(name: str) -> torch.device:
    """ "auto" takes CUDA when present, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@dataclass(frozen=True)
class Setup:
    """What a NeRF's build (or online `begin`) resolves from its params before training.

    Attributes:
        device: where the field lives. bf16: whether the MLPs run under bf16 autocast.
        near, far: the depth range in metres (the params', else the capture's).
    """

    device: torch.device
    bf16: bool
    near: float
    far: float


def setup(
    device: str, precision: str, near: float, far: float, captures: CaptureSet, bf16_auto: bool = True
) -> Setup:
    """The NeRFs' common build preamble: the device ("auto": CUDA when present), bf16 when
    asked ("bf16") or when `precision` is "auto", `bf16_auto` and the hardware has fast bf16
    (`bf16_supported`), and near / far from the params where they are > 0, else from
    `captures`."""
    dev = resolve_device(device)
    bf16 = precision == "bf16" or (precision == "auto" and bf16_auto and bf16_supported(dev))
    return Setup(dev, bf16, near or float(captures.near), far or float(captures.far))


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch's CPU threads set to `threads` for the block (0 keeps torch's), restored after."""
    old = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(old)


# ------------------------------------------------------------------ files
def load_named(path: Path, kind: str, read: Callable[[Path], T]) -> T:
    """`read(path)`, with every failure of a malformed file an InputError naming it.

    Args:
        path: the file. kind: the plugin's name, for the messages. read: the parser.

    Raises:
        FileNotFoundError: no such file. InputError: anything else that fails, its message
            prefixed with the file's name (once).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{kind}: no such file {path}")
    try:
        return read(path)
    except InputError as exc:
        msg = str(exc)
        raise InputError(msg if msg.startswith(path.name) else f"{path.name}: {msg}") from None
    except Exception as exc:  # safetensors, json and torch raise their own error types
        raise InputError(f"{path.name}: cannot read {kind} file: {exc}") from None


#: a tensor's header entry: (shape, safetensors dtype name such as "F32")
TensorSpec = tuple[tuple[int, ...], str]
P = TypeVar("P")


def read_checked(
    path: Path,
    fmt: str,
    kind: str,
    make_params: Callable[..., P],
    expected: Callable[[dict[str, str], P], dict[str, TensorSpec]],
) -> tuple[dict[str, str], P, dict[str, torch.Tensor]]:
    """Open a safetensors file of format `fmt` and read its tensors only once their header
    shapes and dtypes are exactly what its params call for.

    Args:
        path: the file. fmt: the metadata's "format". kind: the plugin's name, for messages.
        make_params: the params class (its bounds are checked on the metadata's "params").
        expected: (metadata, params) -> {tensor name: (shape, dtype)}; may raise InputError.

    Returns:
        (metadata, params, tensors on the CPU).

    Raises:
        InputError: a wrong format or tensors that do not match (call via `load_named`, which
            adds the file's name and turns the parsers' own errors into InputError).
    """
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != fmt:
            raise InputError(f"not a {kind} file (format {meta.get('format')!r})")
        params = make_params(**meta_params(meta))  # bounds checked here (ParamError)
        want = expected(meta, params)
        names = list(f.keys())
        got = {k: (tuple(f.get_slice(k).get_shape()), f.get_slice(k).get_dtype()) for k in names}
        if got != want:
            bad = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
            raise InputError(f"tensors {bad} do not match the params (got {got}, want {want})")
        # only now is any tensor read: every size was checked against the params' bounds
        tensors = {k: f.get_tensor(k) for k in names}
    return meta, params, tensors


def bf16_meta(value: bool) -> str:
    """The metadata's "bf16" value: JSON (`true` / `false`), like its sibling entries."""
    return json.dumps(bool(value))


def read_bf16(meta: dict[str, str]) -> bool:
    """The metadata's "bf16": JSON `true` / `false`; also Python's "True" / "False", which
    earlier files hold; absent reads as False.

    Raises:
        InputError: any other value.
    """
    value = meta.get("bf16", "false")
    if value in ("true", "True"):
        return True
    if value in ("false", "False"):
        return False
    raise InputError(f"metadata bf16 {value!r} must be true or false")


def vec3(value: Any, field: str) -> NDArray[np.float64]:
    """(3,) float64 from metadata `field`; InputError unless 3 finite numbers."""
    arr = np.asarray(value, np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise InputError(f"{field} {value!r} must be 3 finite numbers")
    return arr


# ------------------------------------------------------------------ metadata schema
#: metres: no bound, near or far of a map lies farther from the origin (the captures' own cap)
MAX_EXTENT_M = 1e6
#: cameras a map file may store (each is a few hundred bytes of JSON)
MAX_CAMERAS = 10_000
#: entries of one training-history series (a logged step each)
MAX_HISTORY = 1_000_000

Metres = Annotated[float, S.finite(ge=-MAX_EXTENT_M, le=MAX_EXTENT_M)]
Vec3 = Annotated[list[Metres], Field(min_length=3, max_length=3)]
Colour = Annotated[list[Annotated[float, S.finite(ge=0.0, le=1.0)]], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[Metres], Field(min_length=4, max_length=4)]


class CameraDoc(Document):
    """A stored train camera (`Camera.to_dict`): pixels for the intrinsics, metres for c2w."""

    fx: Annotated[float, S.finite(gt=0.0, le=1e8)]
    fy: Annotated[float, S.finite(gt=0.0, le=1e8)]
    cx: Annotated[float, S.finite(ge=-1e6, le=1e6)]
    cy: Annotated[float, S.finite(ge=-1e6, le=1e6)]
    width: Annotated[int, count(1)]
    height: Annotated[int, count(1)]
    c2w: Annotated[list[Row4], Field(min_length=4, max_length=4)]


#: the "cameras" metadata entry
CameraList = Annotated[list[CameraDoc], Field(max_length=MAX_CAMERAS)]


class CamerasDoc(Document):
    """Wrapper that lets a bare JSON array be validated as a model (`cameras`)."""

    cameras: CameraList


Series = Annotated[list[Number | None], Field(max_length=MAX_HISTORY)]


class HistoryDoc(Document):
    """The "history" metadata entry (`TrainHistory.to_dict`): per-step series (numbers, or
    null where a value was not finite), the verdict; a plugin's own series are further lists."""

    step: Annotated[list[Annotated[int, count(0)]], Field(max_length=MAX_HISTORY)] = Field(
        default_factory=list
    )
    seconds: Series = Field(default_factory=list)
    loss: Series = Field(default_factory=list)
    status: Annotated[str, Field(max_length=32)] = "ok"
    train_psnr: Number | None = None
    baselines: Annotated[dict[Text, Number | None], Field(max_length=64)] = Field(default_factory=dict)


class StreamDoc(Document):
    """The "stream" metadata entry of an online map: the frames it has integrated."""

    frames: Annotated[int, count(0)]


def meta_entry(meta: dict[str, str], key: str, model: type[Document]) -> Any:
    """The metadata entry `key` parsed (`repbench.core.schema.parse_json`: bounded nesting and
    integer size) and validated against `model`.

    Raises:
        InputError: the entry is absent, not JSON, or breaks the schema; the message names
            "metadata <key>", the field's JSON path and the value (`load_named` adds the file).
    """
    if key not in meta:
        raise InputError(f"metadata has no {key!r} entry")
    return read_document(meta[key], model, f"metadata {key}")


def meta_cameras(meta: dict[str, str], max_side: int) -> list[Camera]:
    """The "cameras" entry: at most MAX_CAMERAS, each checked (`camera_from_dict`)."""
    if "cameras" not in meta:
        raise InputError("metadata has no 'cameras' entry")
    cams = parse_json(meta["cameras"], "metadata cameras")
    doc = validate(CamerasDoc, {"cameras": cams}, "metadata")  # the path reads "cameras[3].fx"
    return [camera_from_dict(c.model_dump(), max_side) for c in doc.cameras]


def meta_history(meta: dict[str, str]) -> dict[str, Any]:
    """The "history" entry as a dict (`TrainHistory.from_dict` takes it), schema-checked."""
    doc: HistoryDoc = meta_entry(meta, "history", HistoryDoc)
    out = doc.model_dump()
    for k, v in (doc.model_extra or {}).items():  # a plugin's own series: lists of numbers
        if not (isinstance(v, list) and len(v) <= MAX_HISTORY and all(_number(x) for x in v)):
            raise InputError(f"metadata history: {k}: must be a list of numbers")
        out[k] = v
    return out


def _number(x: Any) -> bool:
    return x is None or (isinstance(x, int | float) and not isinstance(x, bool))


def meta_params(meta: dict[str, str]) -> dict[str, Any]:
    """The "params" entry as a dict (its values' bounds are the params class's to check)."""
    if "params" not in meta:
        raise InputError("metadata has no 'params' entry")
    doc = parse_json(meta["params"], "metadata params")
    if not isinstance(doc, dict):
        raise InputError("metadata params: must be a JSON object")
    return doc


def camera_from_dict(d: dict[str, Any], max_side: int) -> Camera:
    """A train camera from file metadata (`CameraDoc`): image sides in 1..max_side pixels
    (surface_points renders them), a finite 4x4 c2w, finite intrinsics with fx, fy > 0."""
    w, h = d["width"], d["height"]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (w, h)):
        raise InputError(f"camera image size {w!r}x{h!r} must be integers")
    if not (1 <= w <= max_side and 1 <= h <= max_side):
        raise InputError(f"camera image {w}x{h} must be 1..{max_side} pixels a side")
    c2w = np.asarray(d["c2w"], np.float64)
    if c2w.shape != (4, 4) or not np.isfinite(c2w).all():
        raise InputError("camera c2w must be a finite 4x4 matrix")
    vals = [float(d[k]) for k in ("fx", "fy", "cx", "cy")]
    if not all(math.isfinite(v) for v in vals) or vals[0] <= 0 or vals[1] <= 0:
        raise InputError(f"camera intrinsics {vals} must be finite with fx, fy > 0")
    return Camera(vals[0], vals[1], vals[2], vals[3], w, h, c2w)


def safetensors_meta(
    fmt: str,
    params: dict[str, Any],
    scene: dict[str, Any],
    bf16: bool,
    cameras: list[Camera],
    history: TrainHistory,
    frames: int | None,
) -> dict[str, str]:
    """The metadata (a dict of str, JSON values) both NeRF plugins write: format, params,
    scene, bf16, the train cameras, the history and, for an online map, "stream"."""
    meta = {
        "format": fmt,
        "params": json.dumps(params),
        "scene": json.dumps(scene),
        "bf16": bf16_meta(bf16),
        "cameras": json.dumps([c.to_dict() for c in cameras]),
        "history": json.dumps(finite(history.to_dict())),
    }
    if frames is not None:
        meta["stream"] = json.dumps({"frames": frames})
    return meta


def meta_frames(meta: dict[str, str]) -> int | None:
    """An online map's integrated frames ("stream"); None for a batch build's file."""
    if "stream" not in meta:
        return None
    doc: StreamDoc = meta_entry(meta, "stream", StreamDoc)
    return doc.frames


# ------------------------------------------------------------------ history and health
#: the verdict's fields, last in a history's dict (after every per-step series)
_VERDICT = ("status", "train_psnr", "baselines")


@dataclass
class TrainHistory:
    """Training log, one entry per logged step, and the run's health verdict.

    Attributes:
        step: logged steps (1-based). seconds: training seconds at each. loss: its loss.
        status: "ok", "collapsed" or "diverged". train_psnr: dB on train views (NaN until
        judged). baselines: the constant predictions' PSNR in dB (`constant_baselines`).

    A plugin's subclass adds its own per-step series (dataclass fields) and a `log`.
    """

    step: list[int] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    status: str = "ok"
    train_psnr: float = math.nan
    baselines: dict[str, float] = field(default_factory=dict)

    def log_loss(self, step: int, seconds: float, loss: float) -> None:
        """Append one entry to the common series (the subclass appends its own)."""
        self.step.append(step)
        self.seconds.append(seconds)
        self.loss.append(loss)

    def to_dict(self) -> dict[str, Any]:
        """The series in declaration order (common ones first), then the verdict."""
        keys = [k for k in self.__dataclass_fields__ if k not in _VERDICT] + list(_VERDICT)
        return {k: getattr(self, k) for k in keys}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """The history from `to_dict`'s dict; missing keys take their defaults, unknown ones are dropped."""
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


@dataclass
class PsnrHistory(TrainHistory):
    """A NeRF's history: each entry's PSNR too (that of its MSE loss; NaN when not finite)."""

    psnr: list[float] = field(default_factory=list)

    def log_loss(self, step: int, seconds: float, loss: float) -> None:
        super().log_loss(step, seconds, loss)
        self.psnr.append(loss_psnr(loss) if math.isfinite(loss) else math.nan)


def loss_psnr(loss: float) -> float:
    """PSNR in dB of a photometric MSE loss (data range 1), floored at 1e-12."""
    return -10 * math.log10(max(loss, 1e-12))


def classify_run(test_psnr: float, baselines: dict[str, float], losses: Iterable[float]) -> str:
    """The run's health: "diverged", "collapsed" or "ok".

    Args:
        test_psnr: PSNR in dB of the run's renders (`psnr`); NaN counts as diverged.
        baselines: PSNR in dB of the constant predictions on the same images
            (`constant_baselines`).
        losses: the training losses; any non-finite one means the run diverged.

    Returns:
        "diverged" if a loss is not finite or `test_psnr` is NaN; else "collapsed" if
        `is_collapsed(test_psnr, baselines)`; else "ok".
    """
    if any(not math.isfinite(float(x)) for x in losses) or math.isnan(test_psnr):
        return "diverged"
    return "collapsed" if is_collapsed(test_psnr, baselines) else "ok"


def health(
    preds: np.ndarray, targets: np.ndarray, background: np.ndarray, losses: Iterable[float]
) -> tuple[str, float, dict[str, float]]:
    """(status, PSNR dB, constant baselines) of renders `preds` against `targets` (V, H, W, 3)."""
    value = psnr(preds, targets)
    base = constant_baselines(targets, background)
    return classify_run(value, base, losses), value, base


def judge(hist: TrainHistory, preds: np.ndarray, targets: np.ndarray, background: np.ndarray) -> None:
    """Set `hist`'s status, train_psnr and baselines from renders of train views (V, H, W, 3)."""
    hist.status, hist.train_psnr, hist.baselines = health(preds, targets, background, hist.loss)


#: train views a build judges its run on (build never sees the test split)
JUDGE_VIEWS = 2


def judge_train_views(
    hist: TrainHistory, render: Callable[[Camera], tuple[Any, Any]], train: CaptureSet
) -> None:
    """Judge the run (`judge`) on `render` of the first JUDGE_VIEWS train views; a run
    already "diverged" stays so and renders nothing."""
    if hist.status == "diverged":
        return
    views = range(min(JUDGE_VIEWS, train.num_views))
    targets = np.stack([train.target_rgb(i) for i in views])
    preds = np.stack([render(train.cameras[i])[0] for i in views])
    judge(hist, preds, targets, train.background)


def build_info(hist: TrainHistory) -> dict[str, Any]:
    """The fields every trained plugin's `build_info` starts with: status ("ok", "collapsed",
    "diverged"), final loss, train-view PSNR, its constant baselines, steps, training seconds."""
    return {
        "status": hist.status,
        "final_loss": hist.loss[-1] if hist.loss else None,
        "train_psnr": hist.train_psnr,
        "baselines": dict(hist.baselines),
        "steps": hist.step[-1] if hist.step else 0,
        "train_seconds": hist.seconds[-1] if hist.seconds else 0.0,
    }


# ------------------------------------------------------------------ training loop
def lr_factor(step: int, iterations: int, warmup_steps: int, lr_final: float) -> float:
    """Learning-rate factor of `step` (1-based): a linear warm-up from 10 % over
    `warmup_steps`, times an exponential decay reaching `lr_final` at `iterations`."""
    warm = min(1.0, 0.1 + 0.9 * step / warmup_steps) if warmup_steps > 0 else 1.0
    return warm * lr_final ** (step / max(1, iterations))


def train_loop(
    hist: TrainHistory,
    iterations: int,
    step: Callable[[int], float],
    log: Callable[[int, float, float], None],
    *,
    log_every: int,
    max_seconds: float | None,
    report: Callable[[int, float], dict[str, Any]],
    callback: Callable[[int, float], bool] | None = None,
    bar: str | None = None,
    postfix: Callable[[float], dict[str, Any]] | None = None,
    train_s: float = 0.0,
) -> None:
    """Run `step(1..iterations)` (each returns its loss) with the shared scaffolding.

    Only `step`'s time counts as training time (`train_s` seconds are already spent). A
    non-finite loss is logged, sets `hist.status = "diverged"` and stops. Every
    PROGRESS_SECONDS and at the last step, `progress.report(step, iterations, **report(step,
    loss))`. Every `log_every` steps and at the last, `log(step, train_s, loss)`, then
    `callback(step, train_s)`: True stops. Past `max_seconds`, the step is logged (once) and
    the run stops. `bar`: a tqdm description, shown on a terminal, with `postfix(loss)`.
    """
    from tqdm import tqdm  # imported late: no work at import time

    pbar = tqdm(total=iterations, desc=bar, disable=bar is None or not sys.stderr.isatty())
    last_report = -math.inf  # train_s of the last progress report
    try:
        for i in range(1, iterations + 1):
            t_start = time.perf_counter()
            lv = step(i)
            train_s += time.perf_counter() - t_start
            if not math.isfinite(lv):
                log(i, train_s, lv)
                hist.status = "diverged"
                break
            pbar.update(1)
            if train_s - last_report >= PROGRESS_SECONDS or i == iterations:
                # the harness forwards this to the parent's progress line (a no-op otherwise)
                progress.report(i, iterations, **report(i, lv))
                last_report = train_s
            if i % log_every == 0 or i == iterations:
                log(i, train_s, lv)
                if postfix is not None:
                    pbar.set_postfix(**postfix(lv))
                if callback is not None and callback(i, train_s):
                    break
            if max_seconds is not None and train_s >= max_seconds:
                if not hist.step or hist.step[-1] != i:  # the history ends at the last step
                    log(i, train_s, lv)
                break
    finally:
        pbar.close()


# ------------------------------------------------------------------ online mapping
class KeyframeBuffer(Generic[T]):
    """The frames an online mapper trains on: every `every`-th integrated frame (a keyframe)
    plus the latest one, at most `capacity` keyframes.

    Policy: integrated frame k (0-based, counting only frames the mapper accepted) becomes a
    keyframe when k is a multiple of the current spacing. When the keyframes exceed `capacity`,
    every second one is dropped and the spacing doubles, so the buffer stays spread evenly over
    the whole path (a loop's first frames are not forgotten, as a sliding window would forget
    them) and holds at most `capacity + 1` frames. The latest frame is always in the buffer
    (iSDF's rule: the newest view is what the map knows least).

    Args:
        every: the initial spacing (>= 1). capacity: the most keyframes kept (>= 1).
    """

    def __init__(self, every: int, capacity: int) -> None:
        if every < 1 or capacity < 1:
            raise ValueError(f"KeyframeBuffer: every {every} and capacity {capacity} must be >= 1")
        self.every = int(every)
        self.capacity = int(capacity)
        self.count = 0
        self.keyframes: list[T] = []
        #: the integrated-frame number (0-based) of each keyframe
        self.numbers: list[int] = []
        self.latest: T | None = None

    def add(self, item: T) -> None:
        """Record one integrated frame (see the class doc for which frames stay)."""
        k = self.count
        self.count += 1
        self.latest = item
        if k % self.every:
            return
        self.keyframes.append(item)
        self.numbers.append(k)
        if len(self.keyframes) > self.capacity:
            self.every *= 2
            keep = [i for i, n in enumerate(self.numbers) if n % self.every == 0]
            self.keyframes = [self.keyframes[i] for i in keep]
            self.numbers = [self.numbers[i] for i in keep]

    @property
    def latest_is_key(self) -> bool:
        """Whether the latest frame is also the newest keyframe."""
        return bool(self.numbers) and self.numbers[-1] == self.count - 1

    def items(self) -> list[T]:
        """The keyframes, oldest first, then the latest frame when it is not one of them."""
        if self.latest is None:
            return []
        return self.keyframes + ([] if self.latest_is_key else [self.latest])

    def __len__(self) -> int:
        return len(self.items())


def empty_surface() -> NDArray[np.float32]:
    """The (0, 3) surface points of a map that has integrated no frame yet."""
    return np.zeros((0, 3), np.float32)


def rendered_surface_points(
    n: int,
    cameras: list[Camera],
    render: Callable[[Camera], tuple[Any, NDArray[np.float32]]],
    query: Callable[[NDArray[np.float64]], NDArray[np.float32]],
    lo: NDArray[np.floating],
    hi: NDArray[np.floating],
) -> NDArray[np.float32]:
    """(n, 3) float32 points unprojected from `render`'s depth (NaN where nothing is hit)
    of up to 8 of `cameras` (spread over the list), drawn with a fixed seed.

    The NeRFs' rule: if no pixel reaches the depth threshold (an untrained field), the `n`
    highest-`query` centres of a 32^3 grid of the bounds [lo, hi] (metres) instead.
    """
    rng = np.random.default_rng(0)
    pts: list[NDArray[np.float64]] = []
    if cameras:
        for i in np.linspace(0, len(cameras) - 1, min(8, len(cameras))).round().astype(int):
            cam = cameras[int(i)]
            pts.append(cam.unproject(render(cam)[1])[0])
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(allp) == 0:
        axes = [np.linspace(lo[k], hi[k], 32) for k in range(3)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        allp = g[np.argsort(-query(g), kind="stable")[: max(n, 1)]]
    return allp[rng.integers(0, len(allp), n)].astype(np.float32)


def frame_target(
    rgb: NDArray[np.uint8], mask: NDArray[np.bool_] | None, background: NDArray[np.floating]
) -> NDArray[np.float32]:
    """(H, W, 3) float32 photometric target of one frame: the colour in [0, 1], off-object
    pixels set to the background where the frame has a mask (`CaptureSet.target_rgb`'s rule)."""
    img = rgb.astype(np.float32) / 255.0
    if mask is None:
        return img
    return np.where(mask[..., None], img, np.asarray(background, np.float32)).astype(np.float32)
