"""Capture sets on disk.

Written: nerfstudio's `transforms.json` layout, so nerfstudio can train on it directly (its
`nerfstudio_dataparser.py` and `data_utils.get_depth_image_from_path` are the reference)::

    transforms.json         fl_x fl_y cx cy w h, frames[] (file_path, transform_matrix,
                            depth_file_path, "repbench": {mask_path, depth_path}),
                            train/val/test_filenames, extrapolation_filenames (views
                            off the camera path, when there are any), "repbench" block
                            (with timestamps in seconds when the views are a path)
    images/frame_00000.png  RGB, 8 bit
    depth/frame_00000.png   16-bit depth in millimetres, 0 = unknown (off the object, or
                            beyond 65.535 m): what nerfstudio reads with its default
                            depth_unit_scale_factor of 1e-3
    depth/frame_00000.npy   float32 metres along the optical axis, NaN off the object: the
                            exact copy repbench reads (frames[i].repbench.depth_path)
    masks/frame_00000.png   8 bit, 255 on the object (frames[i].repbench.mask_path)
    ground_truth/           mesh.ply, surface_points.npy, visible_points.npy, occupancy.npz

No `mask_path` is written: nerfstudio reads it as "pixels to train on" (0 = ignore in the
loss), so the object mask there would train it on the object only. `val_filenames` repeats
the test views (nerfstudio evaluates on "val"); both are disjoint from the train views.

Read: that layout (and format 1 of it, with the object mask in `mask_path` and .npy depth in
`depth_file_path`), the Blender NeRF-synthetic layout (`transforms_{train,val,test}.json`,
RGBA PNGs, `camera_angle_x`), and `tiny_nerf_data.npz` (images, poses, focal).

Every path read from a file must stay inside the capture folder; every error names the file
and field; declared sizes are checked before anything is allocated (`safe_read`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_dir, file_in_the_way
from repbench.core.camera import Camera, pose_problem
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import CaptureError, InputError
from repbench.core.schema import validate
from repbench.datasets import capture_schema as schema
from repbench.datasets.safe_read import ply_element_counts, read_json, read_npy, read_npz

TRANSFORMS = "transforms.json"
# 2: depth_file_path is 16-bit millimetres, object masks and float depth under frames[].repbench,
# val_filenames, ground_truth.visible_points
FORMAT_VERSION = 2
STALE_TEMP_AGE_S = 600.0  # a save's temp folder without a live owner this old is abandoned
# what a capture may declare before anything is read (repbench capture has the same caps)
MAX_IMAGE_SIDE = schema.MAX_IMAGE_SIDE
MAX_VIEWS = schema.MAX_VIEWS
#: metres: the smallest extent of the bounds along any axis (a micron)
MIN_BOUNDS_EXTENT_M = 1e-6
#: metres: depth beyond this is not a measurement (the schema's farthest extent)
MAX_DEPTH_M = schema.MAX_EXTENT_M
MAX_TOTAL_PIXELS = 2**27  # about 1.1 GB of rgb, depth and masks in memory
MAX_GT_GRID = 512  # the ground-truth occupancy grid's largest side (the generator's own cap)


# ----------------------------------------------------------------------------- writing
def depth_to_mm(depth: NDArray[np.floating]) -> NDArray[np.uint16]:
    """(H, W) metres (NaN = unknown) to uint16 millimetres, 0 = unknown, as nerfstudio reads.

    Depth beyond 65.535 m, which 16 bits cannot hold, is written as 0 (unknown) rather than
    clipped to a wrong value; the float32 copy keeps it.
    """
    mm = np.round(np.asarray(depth, np.float64) * 1000.0)
    ok = np.isfinite(mm) & (mm >= 1) & (mm <= np.iinfo(np.uint16).max)
    return np.where(ok, mm, 0).astype(np.uint16)


def _frame_doc(captures: CaptureSet, i: int, stem: str) -> dict[str, Any]:
    cam, cam0 = captures.cameras[i], captures.cameras[0]
    frame: dict[str, Any] = {
        "file_path": f"images/{stem}.png",
        "depth_file_path": f"depth/{stem}.png",
        "transform_matrix": cam.c2w.tolist(),
        "repbench": {"mask_path": f"masks/{stem}.png", "depth_path": f"depth/{stem}.npy"},
    }
    intr = ("fx", "fy", "cx", "cy", "width", "height")
    if any(getattr(cam, k) != getattr(cam0, k) for k in intr):
        frame.update(fl_x=cam.fx, fl_y=cam.fy, cx=cam.cx, cy=cam.cy, w=cam.width, h=cam.height)
    return frame


def _write_view(captures: CaptureSet, i: int, tmp: Path, stem: str) -> None:
    from PIL import Image

    Image.fromarray(captures.rgb[i]).save(tmp / "images" / f"{stem}.png", optimize=False)
    Image.fromarray(captures.mask[i].astype(np.uint8) * 255).save(tmp / "masks" / f"{stem}.png")
    Image.fromarray(depth_to_mm(captures.depth[i])).save(tmp / "depth" / f"{stem}.png")
    np.save(tmp / "depth" / f"{stem}.npy", captures.depth[i].astype(np.float32), allow_pickle=False)


def save_captures(captures: CaptureSet, folder: str | os.PathLike[str]) -> Path:
    """Write `captures` to `folder` in the transforms.json layout, atomically.

    The folder appears complete or not at all; the files are byte-identical for equal input
    (PNG written without timestamps, JSON with fixed key order). Temporary folders that an
    earlier, killed save left beside `folder` are removed first (`remove_stale_temps`).
    """
    folder = Path(folder)
    cam0 = captures.cameras[0]
    check_output_folder(folder)
    remove_stale_temps(folder)
    with atomic_dir(folder) as tmp:
        for sub in ("images", "masks", "depth"):
            (tmp / sub).mkdir()
        frames = []
        for i in range(captures.num_views):
            stem = f"frame_{i:05d}"
            _write_view(captures, i, tmp, stem)
            frames.append(_frame_doc(captures, i, stem))
        test_names = [frames[i]["file_path"] for i in captures.test]
        doc: dict[str, Any] = {
            "camera_model": "OPENCV",
            "fl_x": cam0.fx,
            "fl_y": cam0.fy,
            "cx": cam0.cx,
            "cy": cam0.cy,
            "w": cam0.width,
            "h": cam0.height,
            "frames": frames,
            "train_filenames": [frames[i]["file_path"] for i in captures.train],
            "val_filenames": test_names,
            "test_filenames": test_names,
            **_extrapolation_names(captures, frames),
            "repbench": {
                "format_version": FORMAT_VERSION,
                "near": captures.near,
                "far": captures.far,
                "bounds": captures.bounds.tolist(),
                "background": captures.background.tolist(),
                "train": captures.train.tolist(),
                "test": captures.test.tolist(),
                "metadata": captures.metadata,
            },
        }
        _path_fields(doc, captures, frames)
        if captures.ground_truth is not None:
            doc["repbench"]["ground_truth"] = _save_ground_truth(captures.ground_truth, tmp / "ground_truth")
        (tmp / TRANSFORMS).write_text(json.dumps(doc, indent=2) + "\n")
    return folder


def _extrapolation_names(captures: CaptureSet, frames: list[dict[str, Any]]) -> dict[str, Any]:
    """`extrapolation_filenames` beside the split lists, when there are extrapolation views:
    they are in no nerfstudio split, so nerfstudio never trains on them."""
    if not captures.extrapolation.size:
        return {}
    return {"extrapolation_filenames": [frames[i]["file_path"] for i in captures.extrapolation]}


def _path_fields(doc: dict[str, Any], captures: CaptureSet, frames: list[dict[str, Any]]) -> None:
    """The camera path's fields under "repbench", only where the capture has them (a
    hemisphere capture's file stays as it was): the extrapolation view indices and the (N,)
    timestamps in seconds, in frame order (the frames are in path order). nerfstudio's
    transforms.json parser has no time field (only its D-NeRF parser reads a normalised `time`
    from the Blender layout), so the seconds stay under repbench's key."""
    if captures.extrapolation.size:
        doc["repbench"]["extrapolation"] = captures.extrapolation.tolist()
    if captures.timestamps is not None:
        doc["repbench"]["timestamps"] = captures.timestamps.tolist()


def check_output_folder(folder: Path) -> None:
    """Refuse an output folder that cannot be made: it, or a folder above it, is a file.

    Raises:
        InputError: naming the file in the way.
    """
    p = file_in_the_way(folder)
    if p is not None:
        what = "is a file" if p == folder else f"is under {p}, which is a file"
        raise InputError(f"{folder}: cannot write a capture folder there: it {what}")


@contextlib.contextmanager
def output_lock(folder: Path) -> Iterator[None]:
    """Hold the lock of writing the capture folder `folder` for the whole capture, so a second
    `repbench capture` into the same folder stops at once instead of silently replacing the
    first one's folder when both finish. The lock is an exclusive `flock` on a hidden file
    beside the folder (`.{name}.lock`, holding the writer's pid), released by the kernel when
    the process ends, however it ends.

    Raises:
        InputError: another live process holds it (naming its pid).
    """
    import fcntl

    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot write a capture folder there ({exc.strerror or exc})") from None
    lock = folder.with_name(f".{folder.name}.lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:  # a read-only or full filesystem: say so before any rendering
        raise InputError(f"{folder}: cannot write a capture folder there ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            raise InputError(
                f"{folder}: another repbench capture (pid {other}) is writing this folder; "
                "wait for it to finish or choose another OUT"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                lock.unlink()  # before the unlock: a waiter never locks a file that is gone
    finally:
        os.close(fd)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def remove_stale_temps(folder: Path, max_age_s: float = STALE_TEMP_AGE_S) -> list[Path]:
    """Remove the hidden temporary folders of saves into `folder` that can no longer finish.

    `atomic_dir` names its temporary folder `.{name}.{pid}.{random}`: one whose process is
    dead is stale at once; one without a pid (an older repbench) or whose pid may have been
    reused once it is older than `max_age_s` seconds. Returns the removed paths.
    """
    removed: list[Path] = []
    now = time.time()
    if not folder.parent.is_dir():
        return removed
    for cand in folder.parent.iterdir():
        if not cand.name.startswith(f".{folder.name}.") or not cand.is_dir() or cand.is_symlink():
            continue
        rest = cand.name[len(folder.name) + 2 :]
        pid_part = rest.split(".", 1)[0]
        try:
            age = now - cand.stat().st_mtime
        except OSError:
            continue
        dead = pid_part.isdigit() and not _pid_alive(int(pid_part))
        if dead or age > max_age_s:
            shutil.rmtree(cand, ignore_errors=True)
            removed.append(cand)
    return removed


def _save_ground_truth(gt: GroundTruth, folder: Path) -> dict[str, Any]:
    import trimesh

    folder.mkdir()
    mesh = trimesh.Trimesh(gt.vertices, gt.faces, process=False)
    (folder / "mesh.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    np.save(folder / "surface_points.npy", gt.surface_points.astype(np.float32), allow_pickle=False)
    np.savez_compressed(
        folder / "occupancy.npz",
        occupancy=gt.occupancy,
        origin=gt.occupancy_origin,
        voxel=np.float64(gt.occupancy_voxel),
    )
    spec = {
        "mesh": "ground_truth/mesh.ply",
        "surface_points": "ground_truth/surface_points.npy",
        "occupancy": "ground_truth/occupancy.npz",
    }
    if gt.visible_points is not None:
        np.save(folder / "visible_points.npy", gt.visible_points.astype(np.float32), allow_pickle=False)
        spec["visible_points"] = "ground_truth/visible_points.npy"
    return spec


# ----------------------------------------------------------------------------- reading
def load_captures(path: str | os.PathLike[str]) -> CaptureSet:
    """Read a capture set from a folder (transforms.json or Blender layout) or an .npz file.

    Raises:
        CaptureError: missing or malformed input; the message names the file and field.
    """
    path = Path(path)
    if path.is_file() and path.suffix == ".npz":
        return load_tiny_nerf_npz(path)
    if not path.exists():
        raise CaptureError(f"{path}: no such capture folder or file")
    if not path.is_dir():
        raise CaptureError(f"{path}: not a capture folder (nor a tiny_nerf .npz file)")
    if (path / TRANSFORMS).is_file():
        return load_transforms(path)
    if (path / "transforms_train.json").is_file():
        return load_blender(path)
    npz = path / "tiny_nerf_data.npz"
    if npz.is_file():
        return load_tiny_nerf_npz(npz)
    raise CaptureError(f"{path}: found neither {TRANSFORMS}, transforms_train.json nor tiny_nerf_data.npz")


def resolve_inside(root: Path, rel: Any, where: str) -> Path:
    """`root / rel`, refusing anything that is not a relative path staying inside `root`.

    Raises:
        CaptureError: `rel` is not a string, is absolute, or escapes `root` (also via symlinks).
    """
    if not isinstance(rel, str) or not rel:
        raise CaptureError(f"{where}: expected a relative path string, got {rel!r}")
    if os.path.isabs(rel):
        raise CaptureError(f"{where}: absolute path {rel!r} is not allowed; paths stay inside {root}")
    try:
        root_real = root.resolve()
        full = (root / rel).resolve()
    except (RuntimeError, OSError, ValueError) as exc:  # a symlink loop, a NUL byte, ENAMETOOLONG
        raise CaptureError(f"{where}: path {rel!r} cannot be resolved ({exc})") from None
    if full != root_real and root_real not in full.parents:
        raise CaptureError(f"{where}: path {rel!r} escapes the capture folder {root}")
    return full


def _read_json(path: Path) -> dict[str, Any]:
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise CaptureError(f"{path}: expected a JSON object at the top level")
    return doc


def _field(doc: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...] = (int, float)) -> Any:
    if key not in doc:
        raise CaptureError(f"{where}: missing field {key!r}")
    value = doc[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise CaptureError(f"{where}: field {key!r} has invalid value {value!r}")
    return value


def _matrix(value: Any, where: str) -> NDArray[np.float64]:
    """A checked camera-to-world pose from a 3x4 or 4x4 nested list."""
    try:
        m = np.asarray(value, np.float64)
    except (TypeError, ValueError, OverflowError):
        raise CaptureError(f"{where}: transform_matrix is not numeric") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise CaptureError(f"{where}: transform_matrix must be a finite 4x4 matrix, got shape {m.shape}")
    problem = pose_problem(m)
    if problem:
        raise CaptureError(f"{where}: transform_matrix {problem}")
    return m


_CHANNELS = {"1": 1, "L": 1, "P": 1, "I;16": 1, "I": 1, "LA": 2, "RGB": 3, "RGBA": 4}


def _read_image(
    path: Path, where: str, size: tuple[int, int] | None = None, channels: tuple[int, ...] = (3, 4)
) -> NDArray[Any]:
    """The pixels of the image `path`, after its size and channels have been checked.

    Args:
        size: required (H, W), checked on the header before any pixel is decoded (so a
            small file that declares a huge image is refused without allocating it).
        channels: allowed channel counts (1 for grey or 16-bit, 3 RGB, 4 RGBA).
    """
    from PIL import Image

    if not path.is_file():
        raise CaptureError(f"{where}: image file {path} does not exist")
    try:
        with Image.open(path) as im:
            w, h = im.size
            if max(h, w) > MAX_IMAGE_SIDE:
                raise CaptureError(
                    f"{where}: image {path.name} is {h}x{w} pixels, over the {MAX_IMAGE_SIDE} limit"
                )
            if size is not None and (h, w) != size:
                raise CaptureError(
                    f"{where}: image {path.name} is {h}x{w} pixels (HxW), expected {size[0]}x{size[1]}"
                )
            n = _CHANNELS.get(im.mode)
            if n not in channels:
                want = " or ".join(str(c) for c in channels)
                raise CaptureError(
                    f"{where}: image {path.name} has {n if n else 'unknown'} channel(s) (mode {im.mode}), "
                    f"expected {want}"
                )
            im.load()
            arr = np.asarray(im.convert("L") if im.mode == "P" else im)
    except CaptureError:
        raise
    except Exception as exc:  # PIL raises OSError, SyntaxError, DecompressionBombError, ...
        raise CaptureError(f"{where}: cannot read image {path} ({type(exc).__name__}: {exc})") from None
    return arr


def _intrinsics(
    fr: dict[str, Any], doc: dict[str, Any], where: str
) -> tuple[float, float, float, float, int, int]:
    """(fx, fy, cx, cy, w, h) of a frame: its own fields, else the file's shared ones."""
    intr: dict[str, Any] = {k: fr.get(k, doc.get(k)) for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
    for k, v in intr.items():
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise CaptureError(f"{where}: camera field {k!r} missing or invalid ({v!r})")
    for k in ("w", "h"):
        v = intr[k]
        if not float(v).is_integer():
            raise CaptureError(f"{where}: camera field {k!r} must be a whole number of pixels, got {v!r}")
        if v > MAX_IMAGE_SIDE:
            raise CaptureError(f"{where}: camera field {k!r} = {v} is over the {MAX_IMAGE_SIDE} pixel limit")
    fx, fy, cx, cy = (float(intr[k]) for k in ("fl_x", "fl_y", "cx", "cy"))
    return fx, fy, cx, cy, int(intr["w"]), int(intr["h"])


def _own(fr: dict[str, Any], where: str) -> dict[str, Any]:
    own: dict[str, Any] = fr.get("repbench", {})  # an object: checked by the schema
    return own


def _frame_mask(folder: Path, fr: dict[str, Any], where: str, hw: tuple[int, int]) -> NDArray[np.bool_]:
    """The object mask: repbench's own (format 2), else `mask_path` (format 1; for other
    nerfstudio data the pixels to train on, the closest thing to an object mask), else all."""
    own = _own(fr, where)
    key, rel = (
        ("repbench.mask_path", own["mask_path"]) if "mask_path" in own else ("mask_path", fr.get("mask_path"))
    )
    if rel is None:
        return np.ones(hw, bool)
    m = _read_image(resolve_inside(folder, rel, f"{where}.{key}"), f"{where}.{key}", hw, (1, 3, 4))
    m = m[..., 0] if m.ndim == 3 else m
    return np.asarray(m > 127)


def _frame_depth(folder: Path, fr: dict[str, Any], where: str, hw: tuple[int, int]) -> NDArray[np.float32]:
    """Depth in metres, NaN unknown: repbench's float32 copy if present, else depth_file_path."""
    own = _own(fr, where)
    if "depth_path" in own:
        path = resolve_inside(folder, own["depth_path"], f"{where}.repbench.depth_path")
        return _read_depth_npy(path, f"{where}.repbench.depth_path", hw)
    if "depth_file_path" not in fr:
        return np.full(hw, np.nan, np.float32)
    where = f"{where}.depth_file_path"
    path = resolve_inside(folder, fr["depth_file_path"], where)
    if path.suffix == ".npy":  # format 1: float metres
        return _read_depth_npy(path, where, hw)
    mm = _read_image(path, where, hw, (1,))
    if mm.dtype.kind not in "ui":
        raise CaptureError(f"{where}: depth image {path.name} must hold integer millimetres, got {mm.dtype}")
    depth = mm.astype(np.float32) / np.float32(1000.0)  # nerfstudio's depth_unit_scale_factor
    return np.where(mm > 0, depth, np.nan).astype(np.float32)


def _read_depth_npy(path: Path, where: str, hw: tuple[int, int]) -> NDArray[np.float32]:
    if not path.is_file():
        raise CaptureError(f"{where}: depth file {path} does not exist")
    if path.suffix != ".npy":
        raise CaptureError(f"{where}: depth file {path} must be a float32 .npy in metres")
    try:
        d = read_npy(path, kinds="f", ndim=2, expect=hw)
    except CaptureError as exc:
        raise CaptureError(f"{where}: {exc}") from None
    d = d.astype(np.float32)
    seen = d[~np.isnan(d)]
    if seen.size and not (np.isfinite(seen).all() and seen.min() > 0 and seen.max() <= MAX_DEPTH_M):
        raise CaptureError(
            f"{where}: depth {path.name} must be NaN (nothing seen) or in (0, {MAX_DEPTH_M:g}] metres, "
            f"got values in [{seen.min():g}, {seen.max():g}]"
        )
    return d


def load_transforms(folder: Path) -> CaptureSet:
    """Read the transforms.json layout written by `save_captures` (or by nerfstudio tools)."""
    tpath = folder / TRANSFORMS
    doc = _read_json(tpath)
    # types, ranges, list lengths and path strings of every field, before any file is opened
    validate(schema.Transforms, doc, tpath, error=CaptureError)
    frames: list[dict[str, Any]] = doc["frames"]  # 1 to MAX_VIEWS objects (the schema)
    intrinsics = [_intrinsics(fr, doc, f"{tpath}: frames[{i}]") for i, fr in enumerate(frames)]
    sizes = {(it[5], it[4]) for it in intrinsics}
    if len(sizes) > 1:
        raise CaptureError(f"{tpath}: images have different sizes {sorted(sizes)}; repbench needs one size")
    (h, w) = sizes.pop()
    if len(frames) * h * w > MAX_TOTAL_PIXELS:
        raise CaptureError(
            f"{tpath}: {len(frames)} frames of {h}x{w} is over the {MAX_TOTAL_PIXELS} total pixel limit"
        )
    extra = doc.get("repbench", {})  # an object, and its metadata one too (the schema)
    metadata = extra.get("metadata", {})
    train, test, extrapolation = _split_from(doc, extra, frames, tpath)
    timestamps = _timestamps(extra, len(frames), tpath)
    bg = _background(extra, tpath)
    rgbs, masks, depths, cams = [], [], [], []
    for i, fr in enumerate(frames):
        where = f"{tpath}: frames[{i}]"
        fx, fy, cx, cy, _, _ = intrinsics[i]
        c2w = _matrix(fr.get("transform_matrix"), where)
        img = _read_image(resolve_inside(folder, fr.get("file_path"), f"{where}.file_path"), where, (h, w))
        rgbs.append(img[..., :3])
        masks.append(_frame_mask(folder, fr, where, (h, w)))
        depths.append(_frame_depth(folder, fr, where, (h, w)))
        cams.append(Camera(fx, fy, cx, cy, w, h, c2w))
    n = len(frames)
    depth = np.stack(depths)
    near, far = _near_far(extra, cams, depth, tpath)
    bounds = _bounds(extra, cams, depth, near, far, tpath)
    gt = _load_ground_truth(folder, extra.get("ground_truth"), tpath) if "ground_truth" in extra else None
    if train.size + test.size == 0:
        train = np.setdiff1d(np.arange(n), extrapolation)
    if train.size == 0:
        raise CaptureError(f"{tpath}: the train split is empty; a map needs at least one train view")
    return CaptureSet(
        rgb=np.stack(rgbs),
        depth=depth,
        mask=np.stack(masks),
        cameras=cams,
        near=near,
        far=far,
        bounds=bounds,
        background=bg,
        train=train,
        test=test,
        ground_truth=gt,
        metadata=dict(metadata, source=str(folder)),
        timestamps=timestamps,
        extrapolation=extrapolation,
    )


def _background(extra: dict[str, Any], where: Path) -> NDArray[np.float32]:
    # 3 numbers in [0, 1] (the schema); white when absent
    return np.asarray(extra.get("background", [1.0, 1.0, 1.0]), np.float32)


def _index_list(value: Any, n: int, where: str) -> NDArray[np.int64]:
    if not isinstance(value, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in value):
        raise CaptureError(f"{where} must be a list of view indices")
    arr = np.asarray(value, np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= n):
        raise CaptureError(f"{where} has an index outside 0..{n - 1}")
    if np.unique(arr).size != arr.size:
        raise CaptureError(f"{where} lists a view more than once")
    return arr


def _names_list(doc: dict[str, Any], key: str, index: dict[Any, int], where: Path) -> NDArray[np.int64]:
    names = doc.get(key, [])
    if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
        raise CaptureError(f"{where}: {key} must be a list of file names")
    missing = [x for x in names if x not in index]
    if missing:
        raise CaptureError(f"{where}: {key} names unknown frame {missing[0]!r}")
    return np.asarray([index[x] for x in names], np.int64)


def _disjoint(splits: dict[str, NDArray[np.int64]], where: Path) -> None:
    # val and test may name the same views (nerfstudio evaluates on val); train must not, and
    # the extrapolation views are in no other split
    pairs = [("train", "val"), ("train", "test"), *((k, "extrapolation") for k in ("train", "val", "test"))]
    for a, b in pairs:
        if a in splits and b in splits:
            both = np.intersect1d(splits[a], splits[b])
            if both.size:
                raise CaptureError(f"{where}: {a} and {b} splits share view(s) {both[:5].tolist()}")


def _split_from(
    doc: dict[str, Any], extra: dict[str, Any], frames: list[Any], where: Path
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(train, test, extrapolation) view indices: repbench's own lists, else nerfstudio's
    `*_filenames` (and `extrapolation_filenames`), else every view trains."""
    n = len(frames)
    none = np.zeros(0, np.int64)
    if "train" in extra or "test" in extra:
        keys = ("train", "test", "extrapolation")
        splits = {k: _index_list(extra.get(k, []), n, f"{where}: repbench.{k}") for k in keys}
        _disjoint(splits, where)
        return splits["train"], splits["test"], splits["extrapolation"]
    if "train_filenames" in doc:
        index = {fr.get("file_path"): i for i, fr in enumerate(frames)}
        splits = {
            k: _names_list(doc, f"{k}_filenames", index, where)
            for k in ("train", "val", "test", "extrapolation")
            if k == "train" or f"{k}_filenames" in doc
        }
        _disjoint(splits, where)
        return splits["train"], splits.get("test", none), splits.get("extrapolation", none)
    return np.arange(n, dtype=np.int64), none, none


def _timestamps(extra: dict[str, Any], n: int, where: Path) -> NDArray[np.float64] | None:
    """repbench.timestamps: (n,) finite seconds, one per frame; None when absent."""
    if "timestamps" not in extra:
        return None
    value = extra["timestamps"]
    ok = (
        isinstance(value, list)
        and len(value) == n
        and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value)
    )
    if not ok:
        raise CaptureError(
            f"{where}: repbench.timestamps must be {n} finite numbers of seconds, one per frame"
        )
    return np.asarray(value, np.float64)


def _near_far(
    extra: dict[str, Any], cams: list[Camera], depth: NDArray[np.float32], where: Path
) -> tuple[float, float]:
    if "near" in extra or "far" in extra:
        near = _field(extra, "near", f"{where}: repbench")
        far = _field(extra, "far", f"{where}: repbench")
        if not 0 < near < far:
            raise CaptureError(f"{where}: repbench.near/far must satisfy 0 < near < far, got {near}, {far}")
        return float(near), float(far)
    finite = depth[np.isfinite(depth)]
    if finite.size:
        return float(finite.min() * 0.9), float(finite.max() * 1.1)
    return 2.0, 6.0  # the NeRF synthetic convention


def _bounds(
    extra: dict[str, Any],
    cams: list[Camera],
    depth: NDArray[np.float32],
    near: float,
    far: float,
    where: Path,
) -> NDArray[np.float64]:
    if "bounds" in extra:
        try:
            b = np.asarray(extra["bounds"], np.float64)
        except (TypeError, ValueError):  # e.g. "" or a ragged list: refused below by shape
            b = np.zeros(0)
        if b.shape != (2, 3) or not np.isfinite(b).all() or (b[1] - b[0] < MIN_BOUNDS_EXTENT_M).any():
            raise CaptureError(
                f"{where}: repbench.bounds must be [[xmin,ymin,zmin],[xmax,ymax,zmax]] with each max "
                f"at least {MIN_BOUNDS_EXTENT_M:g} m above its min, got {extra['bounds']!r}"
            )
        return b
    pts = [cam.unproject(depth[i])[0] for i, cam in enumerate(cams)]
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(allp):
        lo, hi = allp.min(0), allp.max(0)
        pad = 0.05 * (hi - lo).max()
        return np.stack([lo - pad, hi + pad])
    # no depth: the region every camera sees between near and far, as a cube about the origin
    r = float(max(np.linalg.norm(c.origin) for c in cams)) - near
    r = max(r, 1e-3)
    return np.array([[-r] * 3, [r] * 3], np.float64) * 0.5


def _gt_path(folder: Path, spec: dict[str, Any], key: str, where: Path) -> Path:
    path = resolve_inside(folder, spec.get(key), f"{where}: repbench.ground_truth.{key}")
    if not path.is_file():
        raise CaptureError(f"{where}: ground-truth file {path} does not exist")
    return path


def _gt_points(path: Path) -> NDArray[np.float32]:
    pts = read_npy(path, kinds="f", ndim=2, expect=(None, 3))
    if not len(pts):
        raise CaptureError(f"{path}: no surface points (shape {pts.shape})")
    if not np.isfinite(pts).all():
        raise CaptureError(f"{path}: surface points must be finite")
    return pts.astype(np.float32)


def _gt_mesh(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    import trimesh

    ply_element_counts(path)  # bounds what trimesh allocates by the file's size
    try:
        mesh: Any = trimesh.load(path, force="mesh", process=False)
        vertices = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(mesh.faces, np.int64)
    except Exception as exc:  # trimesh raises many kinds on a corrupt PLY
        raise CaptureError(f"{path}: cannot read the mesh ({type(exc).__name__}: {exc})") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not len(vertices):
        raise CaptureError(f"{path}: mesh has no vertices")
    if not np.isfinite(vertices).all():
        raise CaptureError(f"{path}: mesh vertices must be finite")
    if faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
        raise CaptureError(f"{path}: mesh has no triangles (faces of shape {faces.shape})")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise CaptureError(f"{path}: face indices must be in 0..{len(vertices) - 1}")
    return vertices, faces


def _gt_occupancy(path: Path) -> tuple[NDArray[np.bool_], NDArray[np.float64], float]:
    z = read_npz(
        path,
        {
            # the generator writes at most MAX_GT_GRID^3 (512^3): refused before inflating
            "occupancy": {"kinds": "bui", "ndim": 3, "expect": None, "max_elements": MAX_GT_GRID**3},
            "origin": {"kinds": "f", "ndim": 1, "expect": (3,)},
            "voxel": {"kinds": "f", "ndim": 0, "expect": ()},
        },
    )
    occ, origin, voxel = z["occupancy"].astype(bool), z["origin"].astype(np.float64), float(z["voxel"])
    if min(occ.shape) < 2:
        raise CaptureError(f"{path}: occupancy grid {occ.shape} needs at least 2 voxels per axis")
    if not np.isfinite(origin).all():
        raise CaptureError(f"{path}: occupancy origin must be finite")
    if not (math.isfinite(voxel) and voxel > 0):
        raise CaptureError(f"{path}: occupancy voxel must be a finite length > 0, got {voxel}")
    return occ, origin, voxel


def _load_ground_truth(folder: Path, spec: Any, where: Path) -> GroundTruth:
    vertices, faces = _gt_mesh(_gt_path(folder, spec, "mesh", where))
    pts = _gt_points(_gt_path(folder, spec, "surface_points", where))
    occ, origin, voxel = _gt_occupancy(_gt_path(folder, spec, "occupancy", where))
    visible = (
        _gt_points(_gt_path(folder, spec, "visible_points", where)) if "visible_points" in spec else None
    )
    return GroundTruth(
        vertices=vertices,
        faces=faces,
        surface_points=pts,
        occupancy=occ,
        occupancy_origin=origin,
        occupancy_voxel=voxel,
        visible_points=visible,
    )


def _split_rgba(
    img: NDArray[np.uint8], background: NDArray[np.float32]
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """RGBA -> (RGB composited on `background`, mask alpha > 0.5)."""
    if img.ndim == 3 and img.shape[2] == 4:
        a = img[..., 3:].astype(np.float32) / 255.0
        rgb = img[..., :3].astype(np.float32) / 255.0 * a + background * (1 - a)
        return np.round(rgb * 255).astype(np.uint8), a[..., 0] > 0.5
    if img.ndim == 3 and img.shape[2] == 3:
        return img, np.ones(img.shape[:2], bool)
    raise ValueError(f"expected RGB or RGBA, got shape {img.shape}")


def load_blender(folder: Path) -> CaptureSet:
    """Read the Blender NeRF-synthetic layout (lego, chair, ...): `transforms_{split}.json`.

    `file_path` has no extension in those files (".png" is added). Images are RGBA; alpha
    becomes the mask and the colour is composited on white, as the NeRF paper does. Test
    views come from `transforms_test.json` (`transforms_val.json` is ignored). There is no
    depth, so near/far default to the dataset's 2 and 6.
    """
    background = np.ones(3, np.float32)
    rgbs, masks, cams, split = [], [], [], []
    for split_name in ("train", "test"):
        jpath = folder / f"transforms_{split_name}.json"
        if not jpath.is_file():
            if split_name == "train":
                raise CaptureError(f"{jpath}: missing")
            continue
        doc = _read_json(jpath)
        # camera_angle_x in (0, pi), 1 to MAX_VIEWS frames of a path and a pose (the schema)
        validate(schema.Blender, doc, jpath, error=CaptureError)
        angle = float(doc["camera_angle_x"])
        for i, fr in enumerate(doc["frames"]):
            where = f"{jpath}: frames[{i}]"
            rel = fr["file_path"]
            if not rel.endswith(".png"):
                rel = rel + ".png"
            img = _read_image(resolve_inside(folder, rel, f"{where}.file_path"), where)
            try:
                rgb, mask = _split_rgba(img, background)
            except ValueError as exc:
                raise CaptureError(f"{where}: {exc}") from None
            h, w = rgb.shape[:2]
            focal = 0.5 * w / math.tan(0.5 * angle)
            cams.append(Camera(focal, focal, w / 2, h / 2, w, h, _matrix(fr.get("transform_matrix"), where)))
            rgbs.append(rgb)
            masks.append(mask)
            split.append(split_name)
    sizes = {r.shape for r in rgbs}
    if len(sizes) > 1:
        raise CaptureError(f"{folder}: images have different sizes {sorted(sizes)}; repbench needs one size")
    rgb_arr = np.stack(rgbs)
    n, h, w = rgb_arr.shape[:3]
    depth = np.full((n, h, w), np.nan, np.float32)
    split_arr = np.asarray(split)
    return CaptureSet(
        rgb=rgb_arr,
        depth=depth,
        mask=np.stack(masks),
        cameras=cams,
        near=2.0,
        far=6.0,
        bounds=np.array([[-1.5] * 3, [1.5] * 3]),
        background=background,
        train=np.flatnonzero(split_arr == "train"),
        test=np.flatnonzero(split_arr == "test"),
        metadata={"source": str(folder), "format": "blender"},
    )


def load_tiny_nerf_npz(path: Path, test_views: int = 5) -> CaptureSet:
    """Read the original tiny_nerf notebook's `tiny_nerf_data.npz` (images, poses, focal).

    `images` are (N, H, W, 3) float32 in [0, 1] on a black background; poses camera-to-world
    OpenGL. The notebook holds out view 101 for testing; here the last `test_views` views are
    the test split. No masks or depth: every pixel counts, near/far are its 2 and 6.
    """
    z = read_npz(
        path,
        {
            # the capture's pixel cap, three channels: refused from the header, before inflating
            "images": {"kinds": "fu", "ndim": 4, "expect": None, "max_elements": 3 * MAX_TOTAL_PIXELS},
            "poses": {"kinds": "f", "ndim": 3, "expect": None},
            "focal": {"kinds": "fiu", "ndim": 0, "expect": ()},
        },
    )
    images, poses, focal = z["images"], z["poses"], float(z["focal"])
    if images.ndim != 4 or images.shape[-1] != 3:
        raise CaptureError(f"{path}: images must be (N, H, W, 3), got {images.shape}")
    if poses.shape != (images.shape[0], 4, 4):
        raise CaptureError(f"{path}: poses must be ({images.shape[0]}, 4, 4), got {poses.shape}")
    if not (math.isfinite(focal) and focal > 0):
        raise CaptureError(f"{path}: focal must be a finite number > 0, got {focal}")
    n, h, w = images.shape[:3]
    if n < 2 or min(h, w) < 1:
        raise CaptureError(f"{path}: images {images.shape} hold {n} view(s); train and test need at least 2")
    if images.dtype == np.uint8:
        rgb = images
    else:  # view by view: a whole-array clip and scale would hold two more float copies
        rgb = np.empty(images.shape, np.uint8)
        for i in range(n):
            rgb[i] = np.round(np.clip(images[i], 0, 1) * 255)
        del images
    for i in range(n):
        problem = pose_problem(poses[i])
        if problem:
            raise CaptureError(f"{path}: poses[{i}] {problem}")
    cams = [Camera(focal, focal, w / 2, h / 2, w, h, poses[i].astype(np.float64)) for i in range(n)]
    k = min(test_views, n - 1)
    return CaptureSet(
        rgb=rgb,
        depth=np.full((n, h, w), np.nan, np.float32),
        mask=np.ones((n, h, w), bool),
        cameras=cams,
        near=2.0,
        far=6.0,
        bounds=np.array([[-1.5] * 3, [1.5] * 3]),
        background=np.zeros(3, np.float32),
        train=np.arange(n - k),
        test=np.arange(n - k, n),
        metadata={"source": str(path), "format": "tiny_nerf_npz"},
    )
