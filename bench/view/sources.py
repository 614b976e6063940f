"""What `repbench view` shows: a run folder's maps, one map file, or a capture folder.

Every map is loaded by its plugin's own loader, found in the registry by the map's plugin
name (a run's row name, or `--plugin` for a single file); the bench knows no plugin. The
loader is the gate for bad input: a file of the wrong kind or a corrupt one is refused with
the file and the plugin's words (`InputError`, exit 2). The capture set (cameras, images,
bounds, ground truth) comes from the run's run.json ("captures" -> "path") or `--captures`.

Nothing here writes anything.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.bench.results import ResultRow, RunFolder, is_failure
from repbench.bench.view.layers import Layer, map_layer
from repbench.core import registry as core_registry
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.metrics import nearest_distances
from repbench.datasets.formats import load_captures

#: the result columns each map's panel shows, with their labels and units
PANEL_COLUMNS = (
    ("size_bytes", "size", "MB"),
    ("psnr", "PSNR", "dB"),
    ("fscore", "F-score", ""),
    ("chamfer_l1", "Chamfer-L1", "mm"),
    ("distance_mae", "distance MAE", "mm"),
    ("build_s", "build", "s"),
)
#: the F-score threshold as a fraction of the ground truth's diagonal when a row has none
FSCORE_FRACTION = 0.01


@dataclass
class MapView:
    """One map as shown: its name, file, display geometry, result row and geometry error.

    Attributes:
        name: the plugin name (the layer's name).
        path: the saved map file (read only).
        layer: its display geometry (`layers.map_layer`).
        row: the run's result row for it, or None (a single map file).
        error: (N,) float32 metres from each shown point, vertex, box centre or splat centre
            to the nearest ground-truth surface sample (the F-score's precision distances),
            or None without ground truth.
        rep: the loaded map (its `query`, and `distance` where it has one, for the slice).
    """

    name: str
    path: Path
    layer: Layer
    row: ResultRow | None = None
    error: NDArray[np.float32] | None = None
    rep: Any = None


@dataclass
class ViewSource:
    """Everything one view shows.

    Attributes:
        title: what was opened (a run folder, a map file, a capture folder).
        maps: the maps, in the run's plugin order.
        captures: the capture set, or None when it could not be found.
        threshold: the F-score threshold in metres (the error colours' scale), or None.
        notes: what is not shown and why (failed rows, a capture folder that moved).
    """

    title: str
    maps: list[MapView] = field(default_factory=list)
    captures: CaptureSet | None = None
    threshold: float | None = None
    notes: list[str] = field(default_factory=list)


def load_map(
    path: Path, plugin: str, registry: Any, bounds: NDArray[np.float64] | None, *, free_space: bool = False
) -> tuple[Any, Layer]:
    """Load a saved map with its plugin's loader, then read its display geometry.

    Raises:
        InputError: unknown plugin, no such file, or a file the plugin's loader (or its
            format's reader) refuses; the message names the file and the plugin.
    """
    cls = registry.get(plugin)
    if not path.is_file():
        raise InputError(f"{path}: no such map file")
    try:
        rep = cls.load(path)
    except InputError as exc:
        raise InputError(f"{path}: the {plugin} plugin cannot load it: {exc}") from None
    except Exception as exc:  # a loader's own error on a file of the wrong kind
        raise InputError(
            f"{path}: the {plugin} plugin cannot load it ({type(exc).__name__}: {exc}); is it a "
            f"{plugin} map ({cls.suffix})?"
        ) from None
    return rep, map_layer(path, rep, bounds, free_space=free_space)


def _reference(captures: CaptureSet | None) -> NDArray[np.float32] | None:
    gt = captures.ground_truth if captures is not None else None
    if gt is None:
        return None
    # the headline geometry metrics compare with the surface the cameras saw when the capture says
    return gt.visible_points if gt.visible_points is not None else gt.surface_points


def _with_error(view: MapView, reference: NDArray[np.float32] | None) -> MapView:
    if reference is not None and len(view.layer.positions) and len(reference):
        view.error = nearest_distances(view.layer.positions, reference).astype(np.float32)
    return view


def _load_captures(path: Path, notes: list[str], why: str) -> CaptureSet | None:
    try:
        return load_captures(path)
    except InputError as exc:
        notes.append(f"no cameras or ground truth: {why} {path} cannot be read ({exc})")
        return None


def _finish(source: ViewSource, rows: list[ResultRow]) -> ViewSource:
    thresholds = [r.get("fscore_threshold") for r in rows]
    known = [float(t) for t in thresholds if isinstance(t, int | float) and math.isfinite(t) and t > 0]
    gt = source.captures.ground_truth if source.captures is not None else None
    if known:
        source.threshold = known[0]
    elif gt is not None:
        source.threshold = FSCORE_FRACTION * gt.diagonal
    reference = _reference(source.captures)
    source.maps = [_with_error(m, reference) for m in source.maps]
    return source


def open_map_file(
    path: Path, plugin: str | None, captures: Path | None = None, *, free_space: bool = False
) -> ViewSource:
    """One saved map file, loaded by `plugin`'s loader; cameras and ground truth from `captures`.

    Raises:
        InputError: no `--plugin`, an unknown one, or a file it cannot load.
    """
    registry = core_registry.load_registry()
    if not plugin:
        raise InputError(
            f"{path}: a map file needs --plugin NAME (its plugin loads it); registered: "
            f"{', '.join(registry.names()) or '(none)'}"
        )
    source = ViewSource(title=str(path))
    if captures is not None:
        source.captures = _load_captures(captures, source.notes, "--captures")
    bounds = source.captures.bounds if source.captures is not None else None
    rep, layer = load_map(path, plugin, registry, bounds, free_space=free_space)
    source.maps.append(MapView(plugin, path, layer, rep=rep))
    return _finish(source, [])


def _map_file(folder: RunFolder, row: ResultRow | None, name: str) -> Path | None:
    rel = row.get("map_file") if row else None
    if isinstance(rel, str) and rel:
        candidate = (folder.root / rel).resolve()
        # the row's path stays inside the run folder (a hand-edited row cannot point elsewhere)
        if candidate.is_relative_to(folder.root.resolve()) and candidate.is_file():
            return candidate
    found = sorted(p for p in folder.maps_dir.glob(f"{name}.*") if p.is_file() and not p.name.startswith("."))
    return found[0] if found else None


def _recorded_captures(run_dir: Path, info: Mapping[str, Any]) -> Path | None:
    """The capture folder run.json names, or None; a relative path was relative to where the
    run was started, so it is also tried beside the run folder."""
    recorded = (info.get("captures") or {}).get("path")
    if not isinstance(recorded, str) or not recorded:
        return None
    path = Path(recorded)
    if not path.is_absolute() and not path.exists():
        path = next((p for p in (run_dir / path, run_dir.parent / path) if p.exists()), path)
    return path


def open_run(
    run_dir: Path,
    captures: Path | None = None,
    *,
    free_space: bool = False,
    progress: Callable[[str], None] | None = None,
) -> ViewSource:
    """Every saved map of a run folder, each loaded by the plugin of its row.

    A map without a row is loaded by the plugin its file stem names. A failed row's map, if
    any, is still shown (it says so in the notes); a row without a map file is noted.

    A map whose plugin is not registered (uninstalled since the run) is left out with a note.

    Raises:
        InputError: the folder holds no map to show, or a map cannot be loaded (names the file).
    """
    folder = RunFolder(run_dir)
    info = folder.read_run_info()
    rows = folder.read_rows()
    by_name = {str(r["name"]): r for r in rows}
    source = ViewSource(title=str(run_dir))
    cap_path = captures if captures is not None else _recorded_captures(run_dir, info)
    if cap_path is not None:
        source.captures = _load_captures(cap_path, source.notes, "the run's capture folder")
    else:
        source.notes.append("no cameras or ground truth: run.json names no capture folder (pass --captures)")
    bounds = source.captures.bounds if source.captures is not None else None

    registry = core_registry.load_registry()
    for name in _map_names(folder, by_name):
        row = by_name.get(name)
        path = _map_file(folder, row, name)
        if path is None:
            if row is not None and row.get("status") == "ok":
                source.notes.append(f"{name}: no saved map in {folder.maps_dir}")
            continue
        if name not in registry.representations:
            # a plugin uninstalled since the run: the other maps still show
            source.notes.append(f"{name}: {path.name} not shown: no plugin {name!r} is registered to load it")
            continue
        if progress is not None:
            progress(f"loading {path.relative_to(folder.root) if path.is_relative_to(folder.root) else path}")
        rep, layer = load_map(path, name, registry, bounds, free_space=free_space)
        if row is not None and is_failure(row):
            source.notes.append(f"{name}: the run's row failed ({row.get('error')}); its saved map is shown")
        source.maps.append(MapView(name, path, layer, row, rep=rep))
    if any(isinstance(r.get("online"), dict) for r in rows):
        source.notes.append(
            "this run also streamed frames online: the view shows each plugin's final saved map; "
            "replaying the map growing frame by frame is not supported yet"
        )
    if not source.maps:
        why = "; ".join(n for n in source.notes if "not shown" in n) or "maps/ is empty or missing"
        raise InputError(
            f"{run_dir}: no saved map to show ({why}): run `repbench run` into it, or pass a "
            "map file with --plugin"
        )
    return _finish(source, rows)


def _map_names(folder: RunFolder, by_name: Mapping[str, Any]) -> list[str]:
    """The plugins to show: every row's, then the stems of maps/ files that have no row."""
    names = list(by_name)
    if folder.maps_dir.is_dir():
        stems = {p.name.split(".", 1)[0] for p in folder.maps_dir.iterdir() if p.is_file()}
        names += sorted(s for s in stems if s and s not in by_name and not s.startswith("."))
    return names


def open_captures(path: Path) -> ViewSource:
    """A capture folder alone: its cameras, images, bounds and ground truth, no map.

    Raises:
        InputError: the folder is not a capture folder.
    """
    source = ViewSource(title=str(path), captures=load_captures(path))
    return _finish(source, [])


def is_run_folder(path: Path) -> bool:
    """A folder that a run wrote (run.json, results/ or maps/)."""
    return any((path / n).exists() for n in ("run.json", "results", "maps"))


def open_target(
    target: Path,
    plugin: str | None = None,
    captures: Path | None = None,
    *,
    free_space: bool = False,
    progress: Callable[[str], None] | None = None,
) -> ViewSource:
    """A run folder, a map file (with `plugin`) or a capture folder, told apart by what it holds.

    Raises:
        InputError: it does not exist, or is none of the three; or what the openers raise.
    """
    if not target.exists():
        raise InputError(f"{target}: no such run folder, map file or capture folder")
    if target.is_file():
        return open_map_file(target, plugin, captures, free_space=free_space)
    if plugin:
        raise InputError(f"{target}: --plugin goes with a map file, not a folder")
    if is_run_folder(target):
        return open_run(target, captures, free_space=free_space, progress=progress)
    try:
        return open_captures(target)
    except InputError as exc:
        raise InputError(
            f"{target}: neither a run folder (run.json, maps/) nor a capture folder ({exc})"
        ) from None


def panel_text(row: ResultRow | None) -> str:
    """The result row's headline numbers as Markdown lines (size, PSNR, F-score, distance MAE)."""
    if row is None:
        return "no result row (a map file opened on its own)"
    lines = [f"**status** {row.get('status', '?')}"]
    for key, label, unit in PANEL_COLUMNS:
        value = row.get(key)
        if not isinstance(value, int | float) or isinstance(value, bool):
            continue
        if unit == "MB":
            text = f"{value / 1e6:.3g} MB"
        elif unit == "mm":
            text = f"{value * 1000:.3g} mm"
        elif value == math.inf:
            text = "inf"
        else:
            text = f"{value:.4g}{' ' + unit if unit else ''}"
        lines.append(f"**{label}** {text}")
    return "  \n".join(lines)
