"""The quality-against-noise sweep: the same plugins on one capture per sensor-noise level.

`repbench sweep --noise none,low,high PLUGIN...` takes a base capture made by `repbench
capture` (its `metadata.options` say how to render it again), renders it once more per noise
level with that sensor model (`repbench.datasets.sensor_noise`; cached like the default
capture, so a second sweep renders nothing), and builds and measures every selected plugin on
every level, each in its own child as `repbench sweep` does. The train views of a level are
noisy; its held-out views, masks and ground truth are exact and the same in every level, so
the scores of the levels compare the maps, not the references.

The folder is a sweep folder (`sweep_folder`, layout in `sweep`) whose factors are `plugin`
and `noise`: the same resume (finished runs are skipped, an interrupt loses nothing that
finished), atomic rows, lock and tables (`sweep_report.table1` / `table2`); run ids are
`noise=<level>__plugin=<name>`. Its `sweep.json` also records each level's model
(`levels`, what `metadata.noise` of its capture holds, None for "none"), its capture folder
(`level_captures`) and each plugin's fixed params (`fixed`). The config key covers the
profile, the measurement options and the base capture, so plugins and levels may be added to
a folder later; a level or plugin whose settings changed under the same name is refused.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.bench.harness.job import result_options
from repbench.bench.harness.memory_cap import memory_capped
from repbench.bench.report.sweep_report import write_tables
from repbench.bench.run import capture_baselines, plugin_params
from repbench.bench.sweep_folder import SweepFolder, check_out_path
from repbench.bench.sweeps.executors import executor_for
from repbench.bench.sweeps.grid import captures_fingerprint, config_key, run_id
from repbench.bench.sweeps.loop import FORMAT_VERSION, Event, Level, SweepResult, run_levels, runs_of
from repbench.core.errors import InputError
from repbench.core.representation import Representation
from repbench.datasets.sensor_noise import SensorNoise, parse_noise

NOISE_FACTOR = "noise"
PLUGIN_FACTOR = "plugin"
KIND = "noise"


@dataclass(frozen=True)
class NoiseLevel:
    """One level of the sweep: its text as given and the model it names (None: no noise)."""

    name: str
    model: SensorNoise | None


def parse_levels(texts: Sequence[str]) -> list[NoiseLevel]:
    """`--noise` texts to levels: each a comma list of models (`none,low,high`); a piece with
    "=" and no ":" continues the model before it (`none,kinect:scale=2,max_range=3,high` is
    none, kinect:scale=2,max_range=3 and high). A level is named by its text, a JSON file's
    by its file name.

    Raises:
        InputError: no level, a level given twice, or a model `parse_noise` refuses.
    """
    names: list[str] = []
    for text in texts:
        for piece in (p.strip() for p in text.split(",")):
            if not piece:
                raise InputError(f"--noise {text!r}: an empty level (check the commas)")
            if "=" in piece and ":" not in piece and names:
                names[-1] += f",{piece}"
            else:
                names.append(piece)
    if not names:
        raise InputError("--noise: no noise levels given (expected e.g. none,low,high)")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"--noise: level {dup[0]!r} given twice")
    # a JSON file's level is named by its file name (the figure's label), as its model is
    levels = [NoiseLevel(Path(n).name if n.lower().endswith(".json") else n, parse_noise(n)) for n in names]
    dup = sorted({lv.name for lv in levels if [x.name for x in levels].count(lv.name) > 1})
    if dup:
        raise InputError(f"--noise: two levels are named {dup[0]!r}; rename one")
    return levels


def base_options(captures_dir: Path) -> Any:
    """The `CaptureOptions` a repbench capture folder was rendered with (its metadata.options).

    Raises:
        InputError: not a repbench PyBullet capture, a capture with noise already, or options
            this version cannot read (the file named).
    """
    from repbench.datasets.formats import load_captures
    from repbench.datasets.pybullet_capture import CaptureOptions

    meta = load_captures(captures_dir).metadata
    where = f"--captures {captures_dir}"
    options = meta.get("options")
    if not isinstance(options, dict):
        raise InputError(
            f"{where}: a noise sweep renders the capture again per level and needs a folder made "
            "by `repbench capture` (its transforms.json has no repbench.metadata.options)"
        )
    if meta.get("noise") is not None:
        raise InputError(f"{where}: this capture has sensor noise already; give a noise-free one")
    try:
        return CaptureOptions(**options)
    except TypeError as exc:
        raise InputError(f"{where}: metadata.options cannot be read by this version ({exc})") from None


def level_captures(captures_dir: Path, levels: Sequence[NoiseLevel]) -> dict[str, Path]:
    """{level name: capture folder}: the base folder for "none", else the cached rendering of
    the base options with the level's model (rendered now when absent)."""
    from repbench.datasets.cache import cached_capture_dir

    opts = base_options(captures_dir)
    out: dict[str, Path] = {}
    for level in levels:
        if level.model is None:
            out[level.name] = Path(captures_dir).resolve()
            continue
        fields = {k: v for k, v in dataclasses.asdict(opts).items() if k not in ("object", "noise")}
        fields["noise"] = level.model  # asdict made it a dict; the cache wants the model
        out[level.name] = cached_capture_dir(opts.object, **fields)
    return out


def level_records(dirs: Mapping[str, Path]) -> dict[str, Any]:
    """{level: its capture's metadata.noise}: the model's fields, its length unit and the model
    in metres; None for a noise-free capture."""
    import json

    from repbench.datasets.formats import TRANSFORMS

    out: dict[str, Any] = {}
    for name, folder in dirs.items():
        doc = json.loads((Path(folder) / TRANSFORMS).read_text())
        out[name] = ((doc.get("repbench") or {}).get("metadata") or {}).get("noise")
    return out


@dataclass(frozen=True)
class NoiseSweep:
    """What one noise sweep runs: the plugins (with their params) and the levels.

    Attributes:
        plugins: {name: (class, params)} in the order given.
        levels: the noise levels in the order given (the figure's x axis).
        profile: the profile the params came from.
    """

    plugins: dict[str, tuple[type[Representation], Any]]
    levels: list[NoiseLevel]
    profile: str = "quick"

    def points(self) -> list[dict[str, str]]:
        """Every (noise, plugin) pair, the level varying slowest (one capture at a time)."""
        return [{NOISE_FACTOR: lv.name, PLUGIN_FACTOR: p} for lv in self.levels for p in self.plugins]


def make_noise_sweep(
    classes: Mapping[str, type[Representation]],
    levels: Sequence[NoiseLevel],
    sets: Mapping[str, Mapping[str, str]] | None = None,
    profile: str = "quick",
) -> NoiseSweep:
    """Validate the plugins' params (profile plus `--set`) before anything runs.

    Raises:
        InputError: no plugin. ParamError: a bad `--set` (named).
    """
    if not classes:
        raise InputError("a noise sweep needs at least one PLUGIN (e.g. point_cloud voxel_carving)")
    sets = sets or {}
    plugins = {n: (c, plugin_params(c, profile, sets.get(n, {}))) for n, c in classes.items()}
    return NoiseSweep(plugins, list(levels), profile)


def noise_config(sweep: NoiseSweep, captures_dir: Path, options: Any) -> dict[str, Any]:
    """What decides every run's result besides its plugin and level (hashed into the key)."""
    opts = result_options(options)
    return {
        "kind": KIND,
        "profile": sweep.profile,
        "options": opts,
        "captures": {
            "path": str(Path(captures_dir).resolve()),
            "fingerprint": captures_fingerprint(captures_dir),
        },
    }


def _merge_named(old: Mapping[str, Any], new: Mapping[str, Any], what: str, root: Path) -> dict[str, Any]:
    """`old` updated with `new`, refusing a name whose settings changed.

    Raises:
        InputError: naming the level or plugin and the folder.
    """
    for name, value in new.items():
        if name in old and old[name] != value:
            raise InputError(
                f"{root}: {what} {name!r} ran here with other settings ({old[name]!r}, now {value!r}); "
                "its runs would not be comparable. Use another --out"
            )
    return {**old, **new}


def _sweep_info(
    sweep: NoiseSweep,
    folder: SweepFolder,
    config: dict[str, Any],
    extra: Mapping[str, Any],
    dirs: Mapping[str, Path],
) -> dict[str, Any]:
    """sweep.json of this sweep merged with the folder's levels, level captures and fixed params
    (`SweepFolder.open` merges the factors and refuses another key); `dirs`: each level's
    capture folder."""
    old = folder.read_info()
    levels = level_records(dirs)
    fixed = {n: p.to_dict() for n, (_, p) in sweep.plugins.items()}
    captures = {k: str(v) for k, v in dirs.items()}
    if old.get("key") == config_key(config):
        levels = _merge_named(old.get("levels") or {}, levels, "noise level", folder.root)
        fixed = _merge_named(old.get("fixed") or {}, fixed, "plugin", folder.root)
        captures = {**(old.get("level_captures") or {}), **captures}
    return {
        "format": FORMAT_VERSION,
        "kind": KIND,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "plugin": "noise sweep",
        "key": config_key(config),
        "config": config,
        "profile": sweep.profile,
        "factors": {NOISE_FACTOR: [lv.name for lv in sweep.levels], PLUGIN_FACTOR: list(sweep.plugins)},
        "fixed": fixed,
        "levels": levels,
        "level_captures": captures,
        **extra,
    }


def default_noise_out(key: str) -> Path:
    """sweeps/noise-<key>: the same sweep resumes there."""
    return Path("sweeps") / f"noise-{key}"


def run_noise_sweep(
    sweep: NoiseSweep,
    captures_dir: Path,
    out: Path | None,
    options: Any,
    *,
    executor: str | Any = "local",
    workers: int | None = None,
    address: str | None = None,
    retry_failed: bool = False,
    on_event: Event | None = None,
    memory_limit_bytes: int | None = None,
) -> SweepResult:
    """Render each level's capture (cached), then run every (level, plugin) not yet in the folder.

    Each noise level is one level of `loop.run_levels`: its capture and the plugins on it.

    Args: as `grid.run_sweep`, with `sweep` from `make_noise_sweep` and `captures_dir` the
        noise-free base capture (a `repbench capture` folder).

    Returns:
        The rows and what ran.

    Raises:
        InputError: a base capture that cannot be rendered again, a folder of another sweep (or
            of this one with a level or plugin whose settings changed), `out` a file or under
            one, another sweep running in the folder, Ray missing.
        SweepInterrupted: on KeyboardInterrupt, after saving what finished.
    """
    from repbench.datasets.formats import load_captures

    captures_dir = Path(captures_dir).resolve()
    with memory_capped(memory_limit_bytes, str(captures_dir)):  # the parent under the runs' limit
        base = load_captures(captures_dir)
    config = noise_config(sweep, captures_dir, options)
    folder = SweepFolder(out if out is not None else default_noise_out(config_key(config)))
    check_out_path(folder.root)
    run = executor_for(executor, address)
    dirs = level_captures(captures_dir, sweep.levels)  # before the folder: a bad base writes nothing
    baselines = capture_baselines(base)  # the held-out views are exact: one set for all levels
    extra = {
        "baselines": baselines,
        "options": dataclasses.asdict(options),
        "memory_limit_bytes": memory_limit_bytes,
        "base_captures": str(captures_dir),
    }
    return run_levels(
        folder,
        lambda: _sweep_info(sweep, folder, config, extra, dirs),
        levels(sweep, dirs, baselines),
        options,
        run,
        refresh=lambda info: write_tables(folder.root, info),
        workers=workers,
        retry_failed=retry_failed,
        on_event=on_event,
        memory_limit_bytes=memory_limit_bytes,
    )


def levels(sweep: NoiseSweep, dirs: Mapping[str, Path], baselines: Mapping[str, float]) -> list[Level]:
    """One `Level` per noise level: its capture folder (`dirs`) and a run per plugin on it,
    run id `noise=<level>__plugin=<name>`."""
    from repbench.bench.harness.job import PluginJob

    def job_of(point: Mapping[str, Any]) -> PluginJob:
        cls, params = sweep.plugins[point[PLUGIN_FACTOR]]
        return PluginJob.from_class(cls, params)

    def captures_of(level: NoiseLevel) -> Callable[[], Path]:
        return lambda: dirs[level.name]

    def facts(_dir: Path) -> tuple[Mapping[str, float], Mapping[str, Any]]:
        return baselines, {}

    points = sweep.points()
    return [
        Level(
            runs_of([p for p in points if p[NOISE_FACTOR] == lv.name], run_id, job_of), captures_of(lv), facts
        )
        for lv in sweep.levels
    ]
