"""Parameter sweeps: a grid over one plugin's build parameters, resumable, on one capture set.

A sweep expands `--grid name=v1,v2,...` factors into their product, runs every point with
`core.harness.run_plugin` (each in its own child process with a time limit) and writes each
run's row as soon as it finishes. Running the same sweep again into the same folder skips the
runs already there, so an interrupt (Ctrl-C, a killed worker, a lost machine) loses nothing
that finished. One sweep runs in a folder at a time: it holds the folder's lock
(`.sweep.lock`, filelock) from opening the folder to its last row, and a second sweep into the
same folder stops at once with "another sweep is running in FOLDER" (exit 2) instead of
building every run again.

Folder layout (every file written atomically)::

    OUT/
        sweep.json           plugin, config key, factors, fixed params, captures, baselines,
                             memory_limit_bytes (the last sweep's; None: the harness default)
        .sweep.lock          the lock file of the running sweep
        runs/<run_id>.json   one row per finished run (the harness row plus run_id, factors)
        runs/<run_id>/       that run's run folder: maps/, renders/
        table1.csv/.md       one row per run (core.sweep_report)
        table2.csv/.md       means per non-seed factor combination over ok runs
        heatmap.png          PSNR mean per pair of factors; report.md links it all

A run id is the sorted `name=value` pairs of its factors (`lr=0.0005__num_freqs=9__seed=2057`).
The folder's config key hashes everything else that decides a result: the plugin, its fixed
parameters (profile plus `--set`), the factor names, the measurement options (not the time
limit) and the capture folder (path and the hash of its transforms.json). A sweep whose key
differs from the folder's is refused: a changed setting never silently reuses old runs. Adding
values to a factor keeps the key, so a grid can be extended in place.

Executors:
    local: a thread pool of `workers` threads, each calling `run_plugin`. Each run already
        spawns its own child process, so the threads only wait on pipes: this is a process pool
        in effect, without pickling the harness's parent side.
    ray: one `ray.remote(num_cpus=1)` task per run (Ray schedules them over the cluster) and
        `ray.wait` to write each result as it finishes. The plugin must be importable on every
        node (installed, or a `source_file` on a shared filesystem) and the capture and output
        folders must be on a filesystem the nodes share. Ray is the optional extra
        `pip install 'repbench[ray]'`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from repbench.core.atomic import write_json
from repbench.core.errors import InputError, ParamError
from repbench.core.representation import Representation

SEED_FACTOR = "seed"
STATUSES = ("ok", "collapsed", "diverged", "failed")
SWEEP_FILE = "sweep.json"
LOCK_FILE = ".sweep.lock"  # held by the one sweep that runs in a folder (filelock)
FORMAT_VERSION = 1

# The paper's Tiny-NeRF grid (Table 1), by the tiny_nerf plugin's Params names: L is num_freqs.
PAPER_PLUGIN = "tiny_nerf"
PAPER_GRID: dict[str, list[Any]] = {
    "seed": [2057, 5680, 7461],
    "lr": [5e-3, 5e-4, 5e-5],
    "num_freqs": [6, 9, 10, 12],
}
PAPER_COLLAPSED_DB = 2.6257  # every collapsed run of the paper scored exactly this
PAPER_POOR_DB = 20.0  # its two other failed runs (10.36, 13.07 dB) sit far below the converged ones
# paper Table 1, PSNR dB: (seed, lr) -> values for L = 6, 9, 10, 12
_PAPER_ROWS: dict[tuple[int, float], tuple[float, float, float, float]] = {
    (2057, 5e-3): (2.6257, 25.2288, 13.0715, 2.6257),
    (2057, 5e-4): (2.6257, 26.0206, 2.6257, 2.6257),
    (2057, 5e-5): (2.6257, 25.8503, 2.6257, 2.6257),
    (7461, 5e-3): (10.3574, 24.9485, 2.6257, 2.6257),
    (7461, 5e-4): (2.6257, 25.8503, 2.6257, 2.6257),
    (7461, 5e-5): (2.6257, 26.0206, 2.6257, 2.6257),
    (5680, 5e-3): (2.6257, 24.9485, 2.6257, 24.8149),
    (5680, 5e-4): (2.6257, 25.6864, 2.6257, 26.1979),
    (5680, 5e-5): (2.6257, 25.6864, 2.6257, 25.6864),
}
PAPER_PSNR: dict[tuple[int, float, int], float] = {
    (seed, lr, L): v
    for (seed, lr), vals in _PAPER_ROWS.items()
    for L, v in zip((6, 9, 10, 12), vals, strict=True)
}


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


def format_value(value: Any) -> str:
    """A factor value as run-id and table text: repr for floats (0.0005, 5e-05), lower-case bools."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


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
    base = rep_cls.profile_params(profile)
    if sets:
        parsed = rep_cls.Params.from_strings(sets, owner=owner)
        base = dataclasses.replace(base, **{k: getattr(parsed, k) for k in sets})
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


def paper_psnr(plugin: str, factors: Mapping[str, Any]) -> float | None:
    """The paper's PSNR (dB) for this run's seed, lr and L, where the paper ran them."""
    if plugin != PAPER_PLUGIN or not all(k in factors for k in PAPER_GRID):
        return None
    try:
        key = (int(factors["seed"]), float(factors["lr"]), int(factors["num_freqs"]))
    except (TypeError, ValueError):
        return None
    for (s, lr, L), v in PAPER_PSNR.items():
        if (s, L) == key[::2] and math.isclose(lr, key[1], rel_tol=1e-9):
            return v
    return None


def paper_status(value: float | None) -> str | None:
    """The status of one of the paper's runs: None where absent.

    "collapsed": the constant-output score 2.6257 dB (22 runs); "poor": far below the converged
    runs (10.36 and 13.07 dB; the paper counts these two with the collapsed ones as its 24 of
    36 failed runs); "ok": the rest (24.8-26.2 dB).
    """
    if value is None:
        return None
    if math.isclose(value, PAPER_COLLAPSED_DB, abs_tol=1e-4):
        return "collapsed"
    return "poor" if value < PAPER_POOR_DB else "ok"


# ----------------------------------------------------------------------------- status
def run_status(row: Mapping[str, Any], baselines: Mapping[str, float] | None = None) -> str:
    """ok, collapsed, diverged or failed, from the harness row.

    failed: the harness says so (crash, timeout, exception). Otherwise the plugin's own verdict
    (`build_info["status"]`, e.g. tiny_nerf's health check) wins; then a non-finite final loss
    or PSNR means diverged, and the harness's `collapsed` flag or a test PSNR within 0.05 dB
    of a constant prediction's (`baselines`) means collapsed.
    """
    from repbench.core.metrics import is_collapsed

    if row.get("status") != "ok":
        return "failed"
    info = row.get("build_info") or {}
    if not isinstance(info, Mapping):
        info = {}
    verdict = info.get("status")
    if verdict in ("collapsed", "diverged"):
        return str(verdict)
    loss, psnr = info.get("final_loss"), row.get("psnr")
    if isinstance(loss, float) and not math.isfinite(loss):
        return "diverged"
    if isinstance(psnr, float) and math.isnan(psnr):
        return "diverged"
    if row.get("collapsed") is True:
        return "collapsed"
    if isinstance(psnr, int | float) and baselines and is_collapsed(float(psnr), dict(baselines)):
        return "collapsed"
    return "ok"


# ----------------------------------------------------------------------------- folder
def captures_fingerprint(captures_dir: Path) -> str:
    """A short hash of a capture folder's index file (transforms.json or the file itself)."""
    captures_dir = Path(captures_dir)
    index = captures_dir
    if captures_dir.is_dir():
        names = ["transforms.json", "transforms_train.json"]
        index = next((captures_dir / n for n in names if (captures_dir / n).is_file()), captures_dir)
    h = hashlib.sha256()
    if index.is_file():
        with index.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def config_of(spec: SweepSpec, captures_dir: Path, options: Any) -> dict[str, Any]:
    """What decides a run's result besides its factor values (hashed into the config key)."""
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k != "timeout_s"}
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
    }


def config_key(config: Mapping[str, Any]) -> str:
    """A 12-hex-digit hash of `config_of(...)`."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_out(spec: SweepSpec, key: str) -> Path:
    """sweeps/<plugin>-<key>: the same sweep resumes there; a changed setting gets a new folder."""
    return Path("sweeps") / f"{spec.plugin}-{key}"


class SweepFolder:
    """Paths and atomic writers of one sweep folder."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    @property
    def info_path(self) -> Path:
        return self.root / SWEEP_FILE

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    def row_path(self, rid: str) -> Path:
        return self.runs_dir / f"{rid}.json"

    def run_dir(self, rid: str) -> Path:
        return self.runs_dir / rid

    def read_info(self) -> dict[str, Any]:
        """sweep.json, or {} when absent.

        Raises:
            InputError: sweep.json is not a JSON object.
        """
        if not self.info_path.is_file():
            return {}
        try:
            doc = json.loads(self.info_path.read_text())
        except ValueError as exc:
            raise InputError(f"{self.info_path}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise InputError(f"{self.info_path}: expected a JSON object")
        return doc

    def open(self, info: dict[str, Any]) -> dict[str, Any]:
        """Create the folder or check that it holds this sweep; returns the info written.

        The factors' values are merged with those already recorded, so an extended grid keeps
        the old runs.

        Raises:
            InputError: the folder holds something else, or a sweep with another config key
                (the message names what changed).
        """
        old = self.read_info()
        if not old:
            if self.root.exists() and any(p.name != LOCK_FILE for p in self.root.iterdir()):
                raise InputError(
                    f"{self.root} exists, is not empty and holds no {SWEEP_FILE}; choose another --out"
                )
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            write_json(self.info_path, info)
            return info
        if old.get("key") != info["key"]:
            changed = _diff(old.get("config", {}), info["config"])
            raise InputError(
                f"{self.root} holds a sweep with other settings (key {old.get('key')}, now {info['key']}; "
                f"changed: {changed}); its runs would not be comparable. Use another --out, or leave "
                "--out out to get a folder named for these settings"
            )
        merged = dict(info)
        merged["created"] = old.get("created", info.get("created"))
        factors = {k: list(v) for k, v in (old.get("factors") or {}).items()}
        for name, values in info["factors"].items():
            have = factors.setdefault(name, [])
            have.extend(v for v in values if v not in have)
        merged["factors"] = factors
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        write_json(self.info_path, merged)
        return merged

    @contextlib.contextmanager
    def locked(self) -> Generator[None, None, None]:
        """Hold the folder's lock for a whole sweep, so a second sweep into it stops at once.

        The lock is `filelock`'s (an OS file lock, released when the holder dies, so a killed
        sweep never leaves the folder locked). The folder is created first (it must be a folder).

        Raises:
            InputError: another sweep holds the lock ("another sweep is running in FOLDER"), or
                the folder cannot be made (a file in the way).
        """
        from filelock import FileLock, Timeout

        check_out_path(self.root)
        self.root.mkdir(parents=True, exist_ok=True)
        lock = FileLock(self.root / LOCK_FILE, timeout=0)
        try:
            lock.acquire()
        except Timeout:
            raise InputError(
                f"another sweep is running in {self.root}; wait for it to finish (then run this "
                "command again to resume), or choose another --out"
            ) from None
        try:
            yield
        finally:
            lock.release()

    def write_row(self, row: dict[str, Any]) -> None:
        from repbench.bench.results import encode_row

        write_json(self.row_path(str(row["run_id"])), encode_row(row))

    def read_rows(self) -> list[dict[str, Any]]:
        """Every finished run's row, by run id.

        Raises:
            InputError: a row file that is not JSON (named).
        """
        from repbench.bench.results import decode_row

        rows: list[dict[str, Any]] = []
        if not self.runs_dir.is_dir():
            return rows
        for path in sorted(self.runs_dir.glob("*.json")):
            try:
                rows.append(decode_row(json.loads(path.read_text())))
            except (OSError, ValueError) as exc:
                raise InputError(f"{path}: not a run result ({exc})") from None
        return rows

    def finished_ids(self, *, include_failed: bool = True) -> set[str]:
        """Run ids that have a row (those that failed too, unless `include_failed` is False)."""
        return {str(r.get("run_id")) for r in self.read_rows() if include_failed or r.get("status") == "ok"}


def check_out_path(root: Path) -> None:
    """Refuse a sweep folder that is a file or lies under one (mkdir would raise a raw OSError).

    Raises:
        InputError: naming the file in the way.
    """
    root = Path(root)
    for p in (root, *root.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                what = "is a file" if p == root else f"lies under {p}, which is a file"
                raise InputError(f"--out {root}: {what}, not a folder; choose another --out")
            return


def _diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> str:
    """The keys whose values differ, as "a.b: old -> new" text."""
    parts = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            sub = _diff(a, b, f"{prefix}{key}.")
            if sub:
                parts.append(sub)
        elif a != b:
            parts.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return "; ".join(parts)


# ----------------------------------------------------------------------------- executors
@dataclass(frozen=True)
class Task:
    """One run to do: its id, factors, the harness job and its run folder."""

    run_id: str
    factors: dict[str, Any]
    job: Any
    run_dir: Path


# called as run(tasks, captures_dir, options, workers, **run_kwargs); run_kwargs only when a
# memory limit is set, so a plain four-argument executor still works without one
Executor = Callable[..., Generator[tuple[Task, dict[str, Any]], None, None]]


def plugin_kwargs(memory_limit_bytes: int | None) -> dict[str, Any]:
    """Extra keyword arguments of `run_plugin` for each run: the memory limit when one is set.

    None passes nothing, so the harness's own default limit applies.

    Raises:
        InputError: a limit is set but this harness's `run_plugin` takes no `memory_limit_bytes`.
    """
    if memory_limit_bytes is None:
        return {}
    import inspect

    from repbench.bench.harness import run_plugin

    if "memory_limit_bytes" not in inspect.signature(run_plugin).parameters:
        raise InputError("--memory-limit: this version of the harness cannot limit a run's memory")
    return {"memory_limit_bytes": int(memory_limit_bytes)}


def local_executor(
    tasks: list[Task], captures_dir: Path, options: Any, workers: int, **run_kwargs: Any
) -> Generator[tuple[Task, dict[str, Any]], None, None]:
    """Run tasks on `workers` threads, each calling `run_plugin` (which spawns the real child).

    `run_kwargs` go to every `run_plugin` call (`plugin_kwargs`: the memory limit).

    Yields (task, row) as runs finish. Closing the generator early (an interrupt) cancels the
    queued runs and kills the children this process spawned, so no build outlives the sweep.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from repbench.bench.harness import run_plugin

    started = time.time()
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="repbench-sweep")
    futures = {
        pool.submit(run_plugin, t.job, captures_dir, t.run_dir, options, **run_kwargs): t for t in tasks
    }
    clean = False
    try:
        pending = set(futures)
        while pending:
            # a timeout keeps the main thread responsive to Ctrl-C
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                task = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # run_plugin never raises for plugin faults; this is ours
                    row = failed_row(task, f"sweep: {type(exc).__name__}: {exc}")
                yield task, row
        clean = True
    finally:
        if not clean:
            for fut in futures:
                fut.cancel()
            kill_spawned_children(started)
        pool.shutdown(wait=True, cancel_futures=True)


def kill_spawned_children(since: float) -> list[int]:
    """Kill this process's multiprocessing-spawn children started after `since` (and theirs).

    Only children whose command line is multiprocessing's `spawn_main` are touched (the
    harness's build processes), never the resource tracker or anything else.

    Returns:
        The pids killed.
    """
    import psutil

    killed: list[int] = []
    for child in psutil.Process().children():
        with contextlib.suppress(psutil.Error):
            if child.create_time() + 1.0 < since or "spawn_main" not in " ".join(child.cmdline()):
                continue
            tree = [child, *child.children(recursive=True)]
            for p in tree:
                with contextlib.suppress(psutil.Error):
                    p.kill()
                    killed.append(p.pid)
    return killed


def _ray_task(
    job: Any, captures_dir: str, run_dir: str, options: Any, run_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """The body of one Ray task: the same `run_plugin` child as the local executor."""
    from repbench.bench.harness import run_plugin

    return run_plugin(job, Path(captures_dir), Path(run_dir), options, **run_kwargs)


RAY_MISSING = "--executor ray needs Ray, an optional extra: pip install 'repbench[ray]'"


def import_ray() -> Any:
    """Import ray or raise InputError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(RAY_MISSING) from None
    return ray


def make_ray_executor(address: str | None = None) -> Executor:
    """An executor running each task as a Ray task with `num_cpus=1`.

    Args:
        address: "auto" or "HOST:PORT" of a running cluster; None starts a local Ray instance
            with `num_cpus=workers` (and shuts it down afterwards).
    """

    def ray_executor(
        tasks: list[Task], captures_dir: Path, options: Any, workers: int, **run_kwargs: Any
    ) -> Generator[tuple[Task, dict[str, Any]], None, None]:
        ray = import_ray()
        started = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, include_dashboard=False, logging_level="WARNING")
            else:
                ray.init(num_cpus=max(1, workers), include_dashboard=False, logging_level="WARNING")
            started = True
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        refs = {
            remote.remote(
                t.job,
                str(Path(captures_dir).resolve()),
                str(Path(t.run_dir).resolve()),
                options,
                run_kwargs,
            ): t
            for t in tasks
        }
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        row = ray.get(ref)
                    except Exception as exc:  # a lost worker or node: the run failed, the others go on
                        row = failed_row(task, f"ray: {type(exc).__name__}: {exc}")
                    yield task, row
        finally:
            for ref in refs:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            if started:
                ray.shutdown()

    return ray_executor


def failed_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a run that ended without a harness row."""
    return {
        "name": task.job.name,
        "params": task.job.params,
        "status": "failed",
        "stage": None,
        "error": error,
    }


# ----------------------------------------------------------------------------- running
class SweepInterrupted(Exception):
    """The sweep stopped early (Ctrl-C); the finished runs are saved.

    Attributes:
        left: the run ids not finished.
        folder: the sweep folder (run again to finish).
    """

    def __init__(self, left: list[str], folder: Path) -> None:
        super().__init__(f"interrupted: {len(left)} run(s) left in {folder}")
        self.left = left
        self.folder = folder


@dataclass
class SweepResult:
    """What one call of `run_sweep` did.

    Attributes:
        folder: the sweep folder.
        rows: every finished row in the folder (this call's and earlier ones).
        ran: run ids run by this call.
        skipped: run ids already finished.
    """

    folder: Path
    rows: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


Event = Callable[[str, dict[str, Any]], None]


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
    """Run every grid point not yet in the folder; write each row and the tables as runs finish.

    Args:
        spec: the sweep (`make_spec`).
        captures_dir: the capture folder every run builds from.
        out: the sweep folder; None: `default_out(spec, key)`.
        options: the harness's `MeasureOptions`.
        executor: "local", "ray" or an `Executor` callable.
        workers: runs at a time (local threads; Ray CPUs of a local instance); default the cores.
        address: Ray cluster address ("auto" or HOST:PORT); only for executor "ray".
        retry_failed: run again the runs whose row says failed.
        on_event: called as `on_event(kind, data)` with kind "start" ({"folder", "todo",
            "skipped"}) and "row" ({"row", "done", "total"}), for progress output.
        memory_limit_bytes: each run's memory limit, passed to `run_plugin`; None: the
            harness's default. Like the time limit it is not part of the config key.

    Returns:
        The rows and what ran.

    Raises:
        InputError: bad captures, a folder of another sweep, `out` a file or under one,
            another sweep running in the folder, Ray missing.
        SweepInterrupted: on KeyboardInterrupt, after saving what finished.
    """
    from repbench.bench.harness import PluginJob
    from repbench.bench.sweep_report import write_tables
    from repbench.datasets.formats import load_captures

    captures_dir = Path(captures_dir).resolve()
    captures = load_captures(captures_dir)  # validate before making the folder
    baselines = _baselines(captures)
    config = config_of(spec, captures_dir, options)
    key = config_key(config)
    folder = SweepFolder(out if out is not None else default_out(spec, key))
    check_out_path(folder.root)
    run_kwargs = plugin_kwargs(memory_limit_bytes)
    if isinstance(executor, str):
        if executor == "ray":
            import_ray()  # fail before touching the folder
            run: Executor = make_ray_executor(address)
        elif executor == "local":
            run = local_executor
        else:
            raise InputError(f"unknown executor {executor!r}; choose local or ray")
    else:
        run = executor
    # one sweep at a time per folder: a second identical sweep would redo every run
    with folder.locked():
        info = folder.open(
            {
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
        )
        done_ids = folder.finished_ids(include_failed=not retry_failed)
        tasks, skipped = [], []
        for point in spec.points():
            rid = run_id(point)
            if rid in done_ids:
                skipped.append(rid)
                continue
            job = PluginJob.from_class(spec.rep_cls, spec.params_for(point))
            tasks.append(Task(rid, point, job, folder.run_dir(rid)))
        if on_event:
            on_event("start", {"folder": folder.root, "todo": [t.run_id for t in tasks], "skipped": skipped})
        ran: list[str] = []
        n_workers = workers if workers else (os.cpu_count() or 1)
        try:
            if tasks:
                with contextlib.closing(
                    run(tasks, captures_dir, options, n_workers, **run_kwargs)
                ) as results:
                    for task, row in results:
                        row = {**row, "run_id": task.run_id, "factors": task.factors}
                        row["sweep_status"] = run_status(row, baselines)
                        folder.write_row(row)
                        ran.append(task.run_id)
                        write_tables(folder.root, info)
                        if on_event:
                            on_event("row", {"row": row, "done": len(ran), "total": len(tasks)})
        except KeyboardInterrupt:
            left = [t.run_id for t in tasks if t.run_id not in set(ran)]
            write_tables(folder.root, info)
            raise SweepInterrupted(left, folder.root) from None
        write_tables(folder.root, info)
        return SweepResult(folder.root, folder.read_rows(), ran, skipped)


def _baselines(captures: Any) -> dict[str, float]:
    """PSNR of constant predictions on the test views ({} without test views)."""
    import numpy as np

    from repbench.core.metrics import constant_baselines

    targets = [captures.target_rgb(i) for i in captures.test.tolist()]
    return constant_baselines(np.stack(targets), captures.background) if targets else {}
