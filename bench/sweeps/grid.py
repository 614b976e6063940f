"""Parameter sweeps: a grid over one plugin's build parameters, resumable, on one capture set.

A sweep expands `--grid name=v1,v2,...` factors into their product, runs every point with
`bench.harness.parent.run_plugin` (each in its own child process with a time limit) and writes each
run's row as soon as it finishes. Running the same sweep again into the same folder skips the
runs already there, so an interrupt (Ctrl-C, a killed worker, a lost machine) loses nothing
that finished. One sweep runs in a folder at a time: it holds the folder's lock
(`.sweep.lock`, filelock) from opening the folder to its last row, and a second sweep into the
same folder stops at once with "another sweep is running in FOLDER" (exit 2) instead of
building every run again.

Folder layout (every file written atomically)::

    OUT/
        sweep.json           plugin, config key, factors, fixed params, captures, baselines,
                             memory_limit_bytes (the last sweep's; None: no limit)
        .sweep.lock          the lock file of the running sweep
        runs/<run_id>.json   one row per finished run (the harness row plus run_id, factors)
        runs/<run_id>/       that run's run folder: maps/, renders/
        table1.csv/.md       one row per run (bench.report.sweep_report)
        table2.csv/.md       means per non-seed factor combination over ok runs
        heatmap.png          PSNR mean per pair of factors; report.md links it all

A run id is the sorted `name=value` pairs of its factors (`lr=0.0005__num_freqs=9__seed=2057`).
The folder's config key hashes everything else that decides a result: the plugin, its fixed
parameters (profile plus `--set`), the factor names, the measurement options (not the time
limit) and the capture folder (path and the hash of its transforms.json). A sweep whose key
differs from the folder's is refused: a changed setting never silently reuses old runs. Adding
values to a factor keeps the key, so a grid can be extended in place.


The loop every sweep kind shares is `loop.run_levels` (the grid is one level); the executors
(local threads, Ray) are in `executors`; the folder and run status in `sweep_folder`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.bench.harness.job import result_options
from repbench.bench.harness.memory_cap import memory_capped
from repbench.bench.report.paper import PAPER_GRID
from repbench.bench.report.sweep_report import write_tables
from repbench.bench.run import capture_baselines, plugin_params
from repbench.bench.sweep_folder import (
    SweepFolder,
    check_out_path,
    format_value,
)
from repbench.bench.sweeps.executors import Executor, executor_for
from repbench.bench.sweeps.loop import FORMAT_VERSION, Event, Level, SweepResult, run_levels, runs_of
from repbench.core.errors import InputError, ParamError
from repbench.core.representation import Representation


# ----------------------------------------------------------------------------- grid
def parse_grid(texts: Sequence[str]) -> dict[str, list[str]]:
    """Read `--grid name=v1,v2,...` options into {name: [value texts]}, in the order given.

    Raises:
        InputError: no "=", an empty name or value, a factor given twice, or a value repeated.
    """
    grid: dict[str, list[str]] = {}
    for text in texts:
        name, sep, rest = text.partition("=")
        name = name.strip()
        if not sep:
            raise InputError(f"--grid {text!r}: expected name=v1,v2,... (no '=')")
        if not name:
            raise InputError(f"--grid {text!r}: the parameter name before '=' is empty")
        values = [v.strip() for v in rest.split(",")]
        if not rest.strip():
            raise InputError(f"--grid {text!r}: no values after '='")
        if any(not v for v in values):
            raise InputError(f"--grid {text!r}: an empty value in the list (check the commas)")
        if name in grid:
            raise InputError(f"--grid {name}: factor given twice; put all its values in one --grid")
        grid[name] = values
    return grid


def parse_values(
    params_cls: type[Any], owner: str, grid: Mapping[str, Sequence[str]]
) -> dict[str, list[Any]]:
    """Parse each factor's value texts as its `Params` field type.

    Raises:
        ParamError: an unknown parameter (the known ones listed) or an unreadable value.
        InputError: two texts of one factor that read as the same value (`1e-3,0.001`).
    """
    known = {f.name for f in dataclasses.fields(params_cls)}
    out: dict[str, list[Any]] = {}
    for name, texts in grid.items():
        if name not in known:
            raise ParamError(f"--grid: unknown parameter '{owner}.{name}'; known: {', '.join(sorted(known))}")
        # from_strings parses with the field's type and checks its bounds, naming the field
        values = [getattr(params_cls.from_strings({name: t}, owner=owner), name) for t in texts]
        seen: dict[str, str] = {}
        for text, value in zip(texts, values, strict=True):
            key = format_value(value)
            if key in seen:
                raise InputError(f"--grid {name}: {text!r} repeats the value {seen[key]!r}")
            seen[key] = text
        out[name] = values
    return out


_SAFE = re.compile(r"[^A-Za-z0-9.+\-]")


def run_id(point: Mapping[str, Any]) -> str:
    """The id of one grid point: its `name=value` pairs sorted by name, joined by "__".

    Characters that do not belong in a file name are replaced; a short hash then keeps two
    such values apart.
    """
    parts = []
    for name in sorted(point):
        text = format_value(point[name])
        safe = _SAFE.sub("_", text)
        if safe != text:
            safe += "-" + hashlib.sha256(text.encode()).hexdigest()[:6]
        parts.append(f"{name}={safe}")
    return "__".join(parts)


@dataclass(frozen=True)
class SweepSpec:
    """One plugin's sweep: the fixed params and the factors over them.

    Attributes:
        rep_cls: the representation class.
        base: its params before the factors (profile plus fixed overrides).
        factors: {param name: [parsed values]}, in the order given.
        profile: the profile the base params came from.
    """

    rep_cls: type[Representation]
    base: Any
    factors: dict[str, list[Any]]
    profile: str = "quick"

    @property
    def plugin(self) -> str:
        return self.rep_cls.name

    def points(self) -> list[dict[str, Any]]:
        """Every grid point, the product of the factors (last factor varying fastest)."""
        names = list(self.factors)
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*self.factors.values())]

    def params_for(self, point: Mapping[str, Any]) -> Any:
        """The base params with `point` applied (validated)."""
        return dataclasses.replace(self.base, **point)

    def fixed(self) -> dict[str, Any]:
        """The base params that no factor varies."""
        return {k: v for k, v in self.base.to_dict().items() if k not in self.factors}


def make_spec(
    rep_cls: type[Representation],
    grid: Mapping[str, Sequence[str]],
    sets: Mapping[str, str] | None = None,
    profile: str = "quick",
) -> SweepSpec:
    """Validate a sweep of `rep_cls`: factors, fixed overrides and every grid point's params.

    Args:
        rep_cls: the representation class.
        grid: {param: [value texts]} from `parse_grid`.
        sets: fixed overrides {param: value text}, applied to the profile's params.
        profile: "smoke", "quick" or "paper".

    Raises:
        InputError / ParamError: an empty grid, an unknown parameter, a bad value, a parameter
            both fixed and swept, or a grid point its Params reject (the message names it).
    """
    if not grid:
        raise InputError("no --grid factors given (expected --grid name=v1,v2,...)")
    owner = rep_cls.name
    sets = dict(sets or {})
    both = sorted(set(sets) & set(grid))
    if both:
        raise InputError(f"{', '.join(both)}: given both as --set and as --grid; choose one")
    factors = parse_values(rep_cls.Params, owner, grid)
    base = plugin_params(rep_cls, profile, sets)
    spec = SweepSpec(rep_cls, base, factors, profile)
    for point in spec.points():
        try:
            spec.params_for(point)
        except ParamError as exc:
            raise ParamError(f"grid point {run_id(point)}: {exc}") from None
    return spec


def rate_distortion_grid(rep_cls: type[Representation]) -> dict[str, list[Any]] | None:
    """The preset rate-distortion grid of a plugin, `{param: [values]}`, from its
    `rate_distortion` class attribute (a `RateDistortion`); None when it declares none."""
    preset = rep_cls.rate_distortion
    return preset.grid() if preset is not None else None


def paper_grid_texts() -> dict[str, list[str]]:
    """The paper's grid as `parse_grid` output (36 points)."""
    return {k: [format_value(v) for v in vals] for k, vals in PAPER_GRID.items()}


# ----------------------------------------------------------------------------- folder
# the files that list a capture's frames and poses, per layout (`captures_fingerprint`)
INDEX_FILES = (
    "transforms.json",
    "transforms_train.json",
    "rgb.txt",
    "depth.txt",
    "groundtruth.txt",
    "traj.txt",
    "repbench_split.json",
)


def captures_fingerprint(captures_dir: Path) -> str:
    """A short hash of a capture folder's index files (or of the file itself).

    The index is what lists the frames and poses: transforms.json (repbench, nerfstudio,
    Blender), rgb.txt/depth.txt/groundtruth.txt (TUM), traj.txt (Replica), the split file;
    a ScanNet export's pose/ folder is hashed by its file names and sizes.
    """
    captures_dir = Path(captures_dir)
    files = [captures_dir] if captures_dir.is_file() else []
    if captures_dir.is_dir():
        files = [captures_dir / n for n in INDEX_FILES if (captures_dir / n).is_file()]
    h = hashlib.sha256()
    for index in files:  # contents only: a transforms.json folder keeps its earlier hash
        with index.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    poses = captures_dir / "pose"
    if poses.is_dir():
        for p in sorted(poses.iterdir()):
            h.update(f"{p.name}:{p.stat().st_size}\0".encode())
    return h.hexdigest()[:16]


def config_of(spec: SweepSpec, captures_dir: Path, options: Any) -> dict[str, Any]:
    """What decides a run's result besides its factor values (hashed into the config key)."""
    opts = result_options(options)
    return {
        "plugin": spec.plugin,
        "class": f"{spec.rep_cls.__module__}.{spec.rep_cls.__qualname__}",
        "fixed": spec.fixed(),
        "factor_names": sorted(spec.factors),
        "options": opts,
        "captures": {
            "path": str(Path(captures_dir).resolve()),
            "fingerprint": captures_fingerprint(captures_dir),
        },
    } | _split_fingerprint(options)


def _split_fingerprint(options: Any) -> dict[str, str]:
    """{"split": hash of the --split file's contents}, or {} without one (older keys unchanged)."""
    split = getattr(options, "capture_split", None)
    if split is None or not Path(split).is_file():
        return {}
    return {"split": hashlib.sha256(Path(split).read_bytes()).hexdigest()[:16]}


def config_key(config: Mapping[str, Any]) -> str:
    """A 12-hex-digit hash of `config_of(...)`."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_out(spec: SweepSpec, key: str) -> Path:
    """sweeps/<plugin>-<key>: the same sweep resumes there; a changed setting gets a new folder."""
    return Path("sweeps") / f"{spec.plugin}-{key}"


# ----------------------------------------------------------------------------- running
def read_captures(captures_dir: Path, options: Any, memory_limit_bytes: int | None) -> Any:
    """The capture set as the runs will read it (`options`' format and split), read by this
    parent under the runs' memory limit; raises InputError for a bad folder."""
    from repbench.datasets.formats import load_captures

    with memory_capped(memory_limit_bytes, str(captures_dir)):
        return load_captures(captures_dir, options.capture_format, options.capture_split)


def run_sweep(
    spec: SweepSpec,
    captures_dir: Path,
    out: Path | None,
    options: Any,
    *,
    executor: str | Executor = "local",
    workers: int | None = None,
    address: str | None = None,
    retry_failed: bool = False,
    on_event: Event | None = None,
    memory_limit_bytes: int | None = None,
) -> SweepResult:
    """Run every grid point not yet in the folder (`grid_level` through `loop.run_levels`);
    write each row and the tables as runs finish.

    Args:
        spec: the sweep (`make_spec`).
        captures_dir: the capture folder every run builds from.
        out: the sweep folder; None: `default_out(spec, key)`.
        options: the harness's `MeasureOptions`.
        executor: "local", "ray" or an `Executor` callable (`executors.executor_for`).
        workers: runs at a time (local threads; Ray CPUs of a local instance); default the cores.
        address: Ray cluster address ("auto" or HOST:PORT); only for executor "ray".
        retry_failed: run again the runs whose row says failed.
        on_event: `on_event(kind, data)`: "start" ({"folder", "todo", "skipped"}), "row"
            ({"row", "done", "total"}).
        memory_limit_bytes: each run's memory limit, passed to `run_plugin`; None: no limit
            (the CLI passes the harness's `default_memory_limit_bytes()`). Like the time limit
            it is not part of the config key.

    Returns:
        The rows and what ran.

    Raises:
        InputError: bad captures, a folder of another sweep, `out` a file or under one,
            another sweep running in the folder, Ray missing.
        SweepInterrupted: on KeyboardInterrupt, after saving what finished.
    """
    captures_dir = Path(captures_dir).resolve()
    captures = read_captures(captures_dir, options, memory_limit_bytes)  # before making the folder
    config = config_of(spec, captures_dir, options)
    key = config_key(config)
    folder = SweepFolder(out if out is not None else default_out(spec, key))
    check_out_path(folder.root)
    run = executor_for(executor, address)  # Ray missing fails before the folder is touched
    baselines = capture_baselines(captures)
    return run_levels(
        folder,
        lambda: _sweep_info(spec, key, config, baselines, options, memory_limit_bytes),
        [grid_level(spec, captures_dir, baselines)],
        options,
        run,
        refresh=lambda info: write_tables(folder.root, info),
        workers=workers,
        retry_failed=retry_failed,
        on_event=on_event,
        memory_limit_bytes=memory_limit_bytes,
    )


def grid_level(spec: SweepSpec, captures_dir: Path, baselines: Mapping[str, float]) -> Level:
    """The grid as the loop's one level: a run per grid point, all on `captures_dir`."""
    from repbench.bench.harness.job import PluginJob

    runs = runs_of(
        spec.points(), run_id, lambda point: PluginJob.from_class(spec.rep_cls, spec.params_for(point))
    )
    return Level(runs, lambda: captures_dir, lambda _dir: (baselines, {}))


def _sweep_info(
    spec: SweepSpec,
    key: str,
    config: dict[str, Any],
    baselines: dict[str, float],
    options: Any,
    memory_limit_bytes: int | None,
) -> dict[str, Any]:
    """The sweep.json of this sweep (before `SweepFolder.open` merges it with the folder's)."""
    return {
        "format": FORMAT_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "plugin": spec.plugin,
        "key": key,
        "config": config,
        "profile": spec.profile,
        "factors": {k: list(v) for k, v in spec.factors.items()},
        "fixed": spec.fixed(),
        "baselines": baselines,
        "options": dataclasses.asdict(options),
        "memory_limit_bytes": memory_limit_bytes,
    }
