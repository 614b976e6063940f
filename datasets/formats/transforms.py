"""repbench's own layout: nerfstudio's `transforms.json`, written so nerfstudio can train on it
directly (its `nerfstudio_dataparser.py` and `data_utils.get_depth_image_from_path` are the
reference), and read back (also as other nerfstudio tools write it)::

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
Format 1 of the layout (the object mask in `mask_path`, .npy depth in `depth_file_path`) is
read too.
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_dir
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.core.poses import interval_split
from repbench.core.schema import validate
from repbench.datasets import capture_schema as schema
from repbench.datasets.formats._common import (
    MAX_DEPTH_M,
    MAX_IMAGE_SIDE,
    MAX_TOTAL_PIXELS,
    MIN_BOUNDS_EXTENT_M,
    number_field,
    pose_matrix,
    read_image,
    read_object,
    resolve_inside,
)
from repbench.datasets.formats._sequence import TEST_FRACTION as SEQUENCE_TEST_FRACTION
from repbench.datasets.formats.folders import check_output_folder, remove_stale_temps
from repbench.datasets.formats.ground_truth_files import load_ground_truth, save_ground_truth
from repbench.datasets.safe_read import read_npy

TRANSFORMS = "transforms.json"
# 2: depth_file_path is 16-bit millimetres, object masks and float depth under frames[].repbench,
# val_filenames, ground_truth.visible_points
FORMAT_VERSION = 2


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


def _cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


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
        stems = [f"frame_{i:05d}" for i in range(captures.num_views)]
        # Pillow encodes a PNG into a file without the GIL: the views are written by one
        # thread per CPU (the same bytes; the first error is raised)
        with ThreadPoolExecutor(_cpus()) as pool:
            list(pool.map(lambda i: _write_view(captures, i, tmp, stems[i]), range(captures.num_views)))
        frames = [_frame_doc(captures, i, stem) for i, stem in enumerate(stems)]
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
            doc["repbench"]["ground_truth"] = save_ground_truth(captures.ground_truth, tmp / "ground_truth")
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
    m = read_image(resolve_inside(folder, rel, f"{where}.{key}"), f"{where}.{key}", hw, (1, 3, 4))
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
    mm = read_image(path, where, hw, (1,))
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
    doc = read_object(tpath)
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
        c2w = pose_matrix(fr.get("transform_matrix"), where)
        img = read_image(resolve_inside(folder, fr.get("file_path"), f"{where}.file_path"), where, (h, w))
        rgbs.append(img[..., :3])
        masks.append(_frame_mask(folder, fr, where, (h, w)))
        depths.append(_frame_depth(folder, fr, where, (h, w)))
        cams.append(Camera(fx, fy, cx, cy, w, h, c2w))
    n = len(frames)
    depth = np.stack(depths)
    near, far = _near_far(extra, cams, depth, tpath)
    bounds = _bounds(extra, cams, depth, near, far, tpath)
    gt = load_ground_truth(folder, extra.get("ground_truth"), tpath) if "ground_truth" in extra else None
    if train.size + test.size == 0:
        train = np.setdiff1d(np.arange(n), extrapolation)
    if "repbench" not in doc:  # another tool's file (nerfstudio's ns-process-data, COLMAP)
        train, test, bounds, metadata = _foreign(doc, cams, depth, train, test, bounds)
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


#: the lens distortion fields of nerfstudio's OPENCV and OPENCV_FISHEYE camera models
DISTORTION_FIELDS = ("k1", "k2", "k3", "k4", "p1", "p2")


def _foreign(
    doc: dict[str, Any],
    cams: list[Camera],
    depth: NDArray[np.float32],
    train: NDArray[np.int64],
    test: NDArray[np.int64],
    bounds: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], dict[str, Any]]:
    """(train, test, bounds, metadata) of a transforms.json that repbench did not write.

    - the split: nerfstudio's `*_filenames` lists when the file has them, else every k-th
      view held out (as the sequence layouts and the camera paths), not every view trained on;
    - the bounds without depth: the cube about the camera centres' mean that holds them all,
      padded by 5% (an inward-facing capture surrounds what it sees; a ring of cameras at one
      height gives a flat box of centres, hence a cube), not a box about the origin;
    - metadata: `has_masks` (whether any frame has a `mask_path`), the split rule, and the
      lens distortion that is not undone (`distortion_ignored`), if any.
    """
    frames = doc["frames"]
    meta: dict[str, Any] = {"format": "nerfstudio", "has_masks": any("mask_path" in fr for fr in frames)}
    if "train_filenames" in doc:
        meta["split"] = {"rule": "the file's train/test_filenames"}
    elif len(frames) >= 2:
        train, test = interval_split(len(frames), SEQUENCE_TEST_FRACTION)
        meta["split"] = {"rule": "every k-th frame held out", "test_fraction": SEQUENCE_TEST_FRACTION}
    distortion = {k: doc[k] for k in DISTORTION_FIELDS if isinstance(doc.get(k), int | float) and doc[k] != 0}
    if distortion:
        meta["distortion_ignored"] = distortion
    if not np.isfinite(depth).any():
        centres = np.array([c.origin for c in cams])
        mid = centres.mean(0)
        half = 1.05 * max(float(np.linalg.norm(centres - mid, axis=1).max()), 1e-3)
        bounds = np.stack([mid - half, mid + half])
        meta["bounds"] = "the cube about the camera centres that holds them all (no depth)"
    return train, test, bounds, meta


def _background(extra: dict[str, Any], where: Path) -> NDArray[np.float32]:
    # 3 numbers in [0, 1] (the schema); white when absent or null
    value = extra.get("background")
    return np.asarray([1.0, 1.0, 1.0] if value is None else value, np.float32)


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
        near = number_field(extra, "near", f"{where}: repbench")
        far = number_field(extra, "far", f"{where}: repbench")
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
