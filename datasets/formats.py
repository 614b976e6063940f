"""Capture sets on disk.

Written: nerfstudio's `transforms.json` layout, so nerfstudio can train on it directly::

    transforms.json         fl_x fl_y cx cy w h, frames[] (file_path, transform_matrix,
                            mask_path, depth_file_path), train/test_filenames, "repbench" block
    images/frame_00000.png  RGB, 8 bit
    masks/frame_00000.png   8 bit, 255 on the object
    depth/frame_00000.npy   float32 metres along the optical axis, NaN off the object
    ground_truth/           mesh.ply, surface_points.npy, occupancy.npz (no pickles)

Read: that layout, the Blender NeRF-synthetic layout (`transforms_{train,val,test}.json`,
RGBA PNGs, `camera_angle_x`), and `tiny_nerf_data.npz` (images, poses, focal).

Every path read from a file must stay inside the capture folder; every error names the file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_dir
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet, GroundTruth
from repbench.core.errors import CaptureError

TRANSFORMS = "transforms.json"
FORMAT_VERSION = 1


# ----------------------------------------------------------------------------- writing
def save_captures(captures: CaptureSet, folder: str | os.PathLike[str]) -> Path:
    """Write `captures` to `folder` in the transforms.json layout, atomically.

    The folder appears complete or not at all; the files are byte-identical for equal input
    (PNG written without timestamps, JSON with fixed key order).
    """
    from PIL import Image

    folder = Path(folder)
    cam0 = captures.cameras[0]
    with atomic_dir(folder) as tmp:
        for sub in ("images", "masks", "depth"):
            (tmp / sub).mkdir()
        frames = []
        for i, cam in enumerate(captures.cameras):
            stem = f"frame_{i:05d}"
            Image.fromarray(captures.rgb[i]).save(tmp / "images" / f"{stem}.png", optimize=False)
            Image.fromarray(captures.mask[i].astype(np.uint8) * 255).save(tmp / "masks" / f"{stem}.png")
            np.save(tmp / "depth" / f"{stem}.npy", captures.depth[i].astype(np.float32), allow_pickle=False)
            frame: dict[str, Any] = {
                "file_path": f"images/{stem}.png",
                "mask_path": f"masks/{stem}.png",
                "depth_file_path": f"depth/{stem}.npy",
                "transform_matrix": cam.c2w.tolist(),
            }
            if (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) != (
                cam0.fx,
                cam0.fy,
                cam0.cx,
                cam0.cy,
                cam0.width,
                cam0.height,
            ):
                frame.update(fl_x=cam.fx, fl_y=cam.fy, cx=cam.cx, cy=cam.cy, w=cam.width, h=cam.height)
            frames.append(frame)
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
            "test_filenames": [frames[i]["file_path"] for i in captures.test],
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
        if captures.ground_truth is not None:
            doc["repbench"]["ground_truth"] = _save_ground_truth(captures.ground_truth, tmp / "ground_truth")
        (tmp / TRANSFORMS).write_text(json.dumps(doc, indent=2) + "\n")
    return folder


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
    return {
        "mesh": "ground_truth/mesh.ply",
        "surface_points": "ground_truth/surface_points.npy",
        "occupancy": "ground_truth/occupancy.npz",
    }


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
    root_real = root.resolve()
    full = (root / rel).resolve()
    if full != root_real and root_real not in full.parents:
        raise CaptureError(f"{where}: path {rel!r} escapes the capture folder {root}")
    return full


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CaptureError(f"{path}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc.strerror})") from None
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
    try:
        m = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: transform_matrix is not numeric") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise CaptureError(f"{where}: transform_matrix must be a finite 4x4 matrix, got shape {m.shape}")
    return m


def _read_image(path: Path, where: str) -> NDArray[np.uint8]:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise CaptureError(f"{where}: image file {path} does not exist")
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise CaptureError(f"{where}: cannot read image {path} ({exc})") from None
    if arr.dtype != np.uint8:
        raise CaptureError(f"{where}: {path} is not an 8-bit image (dtype {arr.dtype})")
    return arr


def load_transforms(folder: Path) -> CaptureSet:
    """Read the transforms.json layout written by `save_captures` (or by nerfstudio tools)."""
    tpath = folder / TRANSFORMS
    doc = _read_json(tpath)
    frames = doc.get("frames")
    if not isinstance(frames, list) or not frames:
        raise CaptureError(f"{tpath}: field 'frames' must be a non-empty list")
    rgbs, masks, depths, cams = [], [], [], []
    for i, fr in enumerate(frames):
        where = f"{tpath}: frames[{i}]"
        if not isinstance(fr, dict):
            raise CaptureError(f"{where}: expected an object")
        intr = {k: fr.get(k, doc.get(k)) for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
        for k, v in intr.items():
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise CaptureError(f"{where}: camera field {k!r} missing or invalid ({v!r})")
        w, h = int(intr["w"] or 0), int(intr["h"] or 0)
        c2w = _matrix(fr.get("transform_matrix"), where)
        img = _read_image(resolve_inside(folder, fr.get("file_path"), f"{where}.file_path"), where)
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[..., :3]
        if img.ndim != 3 or img.shape[:2] != (h, w):
            raise CaptureError(f"{where}: image {fr['file_path']} is {img.shape[:2]}, expected {(h, w)}")
        if "mask_path" in fr:
            m = _read_image(resolve_inside(folder, fr["mask_path"], f"{where}.mask_path"), where)
            m = m[..., 0] if m.ndim == 3 else m
            if m.shape != (h, w):
                raise CaptureError(f"{where}: mask {fr['mask_path']} is {m.shape}, expected {(h, w)}")
            mask = m > 127
        else:
            mask = np.ones((h, w), bool)
        if "depth_file_path" in fr:
            dpath = resolve_inside(folder, fr["depth_file_path"], f"{where}.depth_file_path")
            depth = _read_depth(dpath, where, (h, w))
        else:
            depth = np.full((h, w), np.nan, np.float32)
        rgbs.append(img)
        masks.append(mask)
        depths.append(depth)
        fx, fy, cx, cy = (float(intr[k] or 0) for k in ("fl_x", "fl_y", "cx", "cy"))  # checked above
        cams.append(Camera(fx, fy, cx, cy, w, h, c2w))
    sizes = {r.shape for r in rgbs}
    if len(sizes) > 1:
        raise CaptureError(f"{tpath}: images have different sizes {sorted(sizes)}; repbench needs one size")
    extra = doc.get("repbench", {})
    if not isinstance(extra, dict):
        raise CaptureError(f"{tpath}: field 'repbench' must be an object")
    n = len(frames)
    train, test = _split_from(doc, extra, frames, tpath)
    rgb = np.stack(rgbs)
    depth = np.stack(depths)
    mask = np.stack(masks)
    near, far = _near_far(extra, cams, depth, tpath)
    bounds = _bounds(extra, cams, depth, near, far, tpath)
    gt = _load_ground_truth(folder, extra.get("ground_truth"), tpath) if "ground_truth" in extra else None
    bg = np.asarray(extra.get("background", [1.0, 1.0, 1.0]), np.float32)
    if bg.shape != (3,):
        raise CaptureError(f"{tpath}: repbench.background must be 3 numbers")
    if train.size + test.size == 0:
        train = np.arange(n)
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=mask,
        cameras=cams,
        near=near,
        far=far,
        bounds=bounds,
        background=bg,
        train=train,
        test=test,
        ground_truth=gt,
        metadata=dict(extra.get("metadata", {}), source=str(folder)),
    )


def _read_depth(path: Path, where: str, shape: tuple[int, int]) -> NDArray[np.float32]:
    if not path.is_file():
        raise CaptureError(f"{where}: depth file {path} does not exist")
    if path.suffix != ".npy":
        raise CaptureError(f"{where}: depth file {path} must be a float32 .npy in metres")
    try:
        d = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise CaptureError(f"{where}: cannot read depth {path} ({exc})") from None
    if d.shape != shape:
        raise CaptureError(f"{where}: depth {path.name} is {d.shape}, expected {shape}")
    return d.astype(np.float32)


def _split_from(
    doc: dict[str, Any], extra: dict[str, Any], frames: list[Any], where: Path
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    n = len(frames)
    if "train" in extra or "test" in extra:
        try:
            train = np.asarray(extra.get("train", []), np.int64)
            test = np.asarray(extra.get("test", []), np.int64)
        except (TypeError, ValueError):
            raise CaptureError(f"{where}: repbench.train/test must be lists of view indices") from None
        for name, arr in (("train", train), ("test", test)):
            if arr.size and (arr.min() < 0 or arr.max() >= n):
                raise CaptureError(f"{where}: repbench.{name} has an index outside 0..{n - 1}")
        return train, test
    if "train_filenames" in doc:
        index = {fr.get("file_path"): i for i, fr in enumerate(frames)}
        out = []
        for key in ("train_filenames", "test_filenames"):
            names = doc.get(key, [])
            missing = [x for x in names if x not in index]
            if missing:
                raise CaptureError(f"{where}: {key} names unknown frame {missing[0]!r}")
            out.append(np.asarray([index[x] for x in names], np.int64))
        return out[0], out[1]
    return np.arange(n, dtype=np.int64), np.zeros(0, np.int64)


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
        b = np.asarray(extra["bounds"], np.float64)
        if b.shape != (2, 3) or not np.isfinite(b).all() or (b[1] <= b[0]).any():
            raise CaptureError(f"{where}: repbench.bounds must be [[xmin,ymin,zmin],[xmax,ymax,zmax]]")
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


def _load_ground_truth(folder: Path, spec: Any, where: Path) -> GroundTruth:
    import trimesh

    if not isinstance(spec, dict):
        raise CaptureError(f"{where}: repbench.ground_truth must be an object")
    mesh_path = resolve_inside(folder, spec.get("mesh"), f"{where}: repbench.ground_truth.mesh")
    pts_path = resolve_inside(
        folder, spec.get("surface_points"), f"{where}: repbench.ground_truth.surface_points"
    )
    occ_path = resolve_inside(folder, spec.get("occupancy"), f"{where}: repbench.ground_truth.occupancy")
    for p in (mesh_path, pts_path, occ_path):
        if not p.is_file():
            raise CaptureError(f"{where}: ground-truth file {p} does not exist")
    try:
        mesh: Any = trimesh.load(mesh_path, force="mesh", process=False)
        pts = np.load(pts_path, allow_pickle=False)
        with np.load(occ_path, allow_pickle=False) as z:
            occ, origin, voxel = z["occupancy"].astype(bool), z["origin"], float(z["voxel"])
    except Exception as exc:
        raise CaptureError(f"{where}: cannot read ground truth ({type(exc).__name__}: {exc})") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CaptureError(f"{pts_path}: surface points must be (M, 3), got {pts.shape}")
    if occ.ndim != 3:
        raise CaptureError(f"{occ_path}: occupancy must be a 3-D array, got {occ.shape}")
    return GroundTruth(
        vertices=np.asarray(mesh.vertices, np.float64),
        faces=np.asarray(mesh.faces, np.int64),
        surface_points=pts.astype(np.float32),
        occupancy=occ,
        occupancy_origin=np.asarray(origin, np.float64),
        occupancy_voxel=voxel,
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
        angle = _field(doc, "camera_angle_x", str(jpath))
        if not 0 < angle < math.pi:
            raise CaptureError(f"{jpath}: camera_angle_x must be in (0, pi) radians, got {angle}")
        frames = doc.get("frames")
        if not isinstance(frames, list) or not frames:
            raise CaptureError(f"{jpath}: field 'frames' must be a non-empty list")
        for i, fr in enumerate(frames):
            where = f"{jpath}: frames[{i}]"
            if not isinstance(fr, dict):
                raise CaptureError(f"{where}: expected an object")
            rel = fr.get("file_path")
            if isinstance(rel, str) and not rel.endswith(".png"):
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
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("images", "poses", "focal") if k not in z.files]
            if missing:
                raise CaptureError(f"{path}: missing array {missing[0]!r} (has {', '.join(z.files)})")
            images, poses, focal = z["images"], z["poses"], float(z["focal"])
    except CaptureError:
        raise
    except Exception as exc:
        raise CaptureError(f"{path}: not a readable .npz ({type(exc).__name__}: {exc})") from None
    if images.ndim != 4 or images.shape[-1] != 3:
        raise CaptureError(f"{path}: images must be (N, H, W, 3), got {images.shape}")
    if poses.shape != (images.shape[0], 4, 4):
        raise CaptureError(f"{path}: poses must be ({images.shape[0]}, 4, 4), got {poses.shape}")
    if not focal > 0:
        raise CaptureError(f"{path}: focal must be > 0, got {focal}")
    n, h, w = images.shape[:3]
    rgb = images if images.dtype == np.uint8 else np.round(np.clip(images, 0, 1) * 255).astype(np.uint8)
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
