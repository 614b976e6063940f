"""How each map's cost grows with the work: `repbench sweep --scaling`.

The capture grows one factor at a time around a base setting: the number of views at the base
image size (the "views" series), and the image side at the base number of views (the
"resolution" series). Each setting is one capture set (generated once and cached,
`datasets.cache`), and every selected plugin is built and measured on it by the harness in
its own child process, as in `repbench run`. For every plugin, factor and metric the fitted
exponent is the least-squares slope of log(metric) against log(train pixels): 1 means linear in
the pixels the build reads, 2 quadratic; the query rate's exponent says how the answer slows
(negative) as the map grows.

Metrics (per row): "build_s" (wall seconds), "cpu_s" (the build's CPU seconds, all threads:
on a shared machine the steadier measure of work), "build_memory_bytes" (the build's peak RSS less
the RSS before it: what the build added beyond the loaded captures), "size_bytes" (on disk) and
"query_rate" (points per second); beside them "input_bytes" (the train rgb, depth and masks:
8 bytes a pixel) and "memory_ratio" = build memory / (input + output bytes).

Neural plugins (any whose `Params` has an `iterations` field) train for a fixed small budget,
`NEURAL_ITERATIONS` steps unless `--set` says otherwise: their build time is bound by that
budget, not by the capture, and the report says so.

It reuses the sweep machinery: the folder, its lock and config key (`sweep_folder`), atomic
rows, resume (a run with a row is skipped; failed ones again with `retry_failed`; a
not-applicable run is done), and the executors. Folder layout::

    OUT/
        sweep.json                    kind "scaling", the plan, plugins, config key
        runs/<plugin>__size=S__views=V.json   one row per run (harness row + setting)
        runs/<plugin>__size=S__views=V/       its run folder (maps/, renders/)
        scaling.csv/.md               one record per run
        exponents.csv/.md             the fitted exponents
        scaling.png                   log-log figure per metric (`scaling_figure`)
        report.md
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from repbench.bench.harness.job import PluginJob, result_options
from repbench.bench.run import capture_baselines, plugin_params
from repbench.bench.sweep_folder import SweepFolder, check_out_path, run_status
from repbench.bench.sweeps.executors import Executor, Task, executor_for
from repbench.bench.sweeps.grid import record_results
from repbench.core.errors import InputError
from repbench.core.representation import Representation
from repbench.datasets.formats import MAX_IMAGE_SIDE, MAX_TOTAL_PIXELS, MAX_VIEWS

FORMAT_VERSION = 1
KIND = "scaling"
DEFAULT_VIEWS = (25, 50, 100, 200, 400)
DEFAULT_SIZES = (64, 128, 256, 512)
BASE_VIEWS = 100  # the views of the resolution series
BASE_SIZE = 128  # the image side (pixels) of the views series
# the training steps of a neural plugin in every setting: a fixed budget, so its build time
# measures the per-step cost, not convergence
NEURAL_ITERATIONS = 200
BUDGET_FIELD = "iterations"
FACTORS = ("views", "resolution")
# (row key, label, unit) of the metrics the sweep fits and draws
METRICS: tuple[tuple[str, str, str], ...] = (
    ("build_s", "build time", "s"),
    ("cpu_s", "build CPU time", "s"),
    ("build_memory_bytes", "build memory", "bytes"),
    ("size_bytes", "size on disk", "bytes"),
    ("query_rate", "query rate", "points/s"),
)
BYTES_PER_PIXEL = 3 + 4 + 1  # uint8 rgb, float32 depth, bool mask: what a build is handed


@dataclass(frozen=True)
class Setting:
    """One capture: `views` views of `size` x `size` pixels."""

    views: int
    size: int

    @property
    def pixels(self) -> int:
        """Pixels of all views (train and test)."""
        return self.views * self.size * self.size

    def key(self) -> str:
        return f"size={self.size}__views={self.views}"


@dataclass(frozen=True)
class ScalingPlan:
    """The settings of a scaling sweep: two series that meet at (base_views, base_size).

    Attributes:
        views: the view counts of the views series, at `base_size` pixels a side.
        sizes: the image sides of the resolution series, at `base_views` views.
        base_views, base_size: the fixed value of the other factor in each series.
    """

    views: tuple[int, ...] = DEFAULT_VIEWS
    sizes: tuple[int, ...] = DEFAULT_SIZES
    base_views: int = BASE_VIEWS
    base_size: int = BASE_SIZE

    def __post_init__(self) -> None:
        for name in ("views", "sizes"):
            values = getattr(self, name)
            if not values or any(not isinstance(v, int) or v < 1 for v in values):
                raise InputError(f"--scaling-{name}: expected positive integers, got {list(values)}")
            if len(set(values)) != len(values):
                raise InputError(f"--scaling-{name}: a value is repeated in {list(values)}")
        if self.base_views < 1 or self.base_size < 1:
            raise InputError(
                f"--scaling-base: expected positive VIEWSxSIZE, got {self.base_views}x{self.base_size}"
            )

    def series(self, factor: str) -> list[Setting]:
        """The settings of one factor, small to large."""
        if factor == "views":
            return [Setting(v, self.base_size) for v in sorted(self.views)]
        return [Setting(self.base_views, s) for s in sorted(self.sizes)]

    def settings(self) -> list[Setting]:
        """Every setting once, by pixel count (the cheap ones first)."""
        unique = {s for f in FACTORS for s in self.series(f)}
        return sorted(unique, key=lambda s: (s.pixels, s.views))

    def factors_of(self, setting: Setting) -> list[str]:
        """The series a setting belongs to (the base point is in both)."""
        return [f for f in FACTORS if setting in self.series(f)]


def parse_ints(text: str, option: str) -> tuple[int, ...]:
    """ "25,50,100" as (25, 50, 100).

    Raises:
        InputError: naming `option` and the value that is not a positive integer.
    """
    out = []
    for part in text.split(","):
        try:
            value = int(part.strip())
        except ValueError:
            raise InputError(f"{option} {text!r}: {part.strip()!r} is not an integer") from None
        if value < 1:
            raise InputError(f"{option} {text!r}: {value} must be >= 1")
        out.append(value)
    return tuple(out)


def parse_base(text: str) -> tuple[int, int]:
    """ "100x128" as (views, size).

    Raises:
        InputError: not VIEWSxSIZE of positive integers.
    """
    views, sep, size = text.lower().partition("x")
    if not sep:
        raise InputError(f"--scaling-base {text!r}: expected VIEWSxSIZE, e.g. 100x128")
    v = parse_ints(views, "--scaling-base")
    s = parse_ints(size, "--scaling-base")
    if len(v) != 1 or len(s) != 1:
        raise InputError(f"--scaling-base {text!r}: expected VIEWSxSIZE, e.g. 100x128")
    return v[0], s[0]


def scaling_plan(views: str | None, sizes: str | None, base: str | None) -> ScalingPlan:
    """The plan of `--scaling-views`, `--scaling-sizes` and `--scaling-base` (None: the default).

    Raises:
        InputError: a value that is not a positive integer, or a repeated one.
    """
    v = parse_ints(views, "--scaling-views") if views else DEFAULT_VIEWS
    s = parse_ints(sizes, "--scaling-sizes") if sizes else DEFAULT_SIZES
    bv, bs = parse_base(base) if base else (BASE_VIEWS, BASE_SIZE)
    # every setting's capture within the capture caps, checked before the first run (a size of
    # 100000 used to fail at its own setting, after the earlier settings had run)
    for option, n_views, side in [
        *(("--scaling-views", n, bs) for n in v),
        *(("--scaling-sizes", bv, px) for px in s),
        ("--scaling-base", bv, bs),
    ]:
        if side > MAX_IMAGE_SIDE:
            raise InputError(
                f"{option}: an image side of {side} px is over the {MAX_IMAGE_SIDE} px capture limit"
            )
        if n_views > MAX_VIEWS:
            raise InputError(f"{option}: {n_views} views is over the {MAX_VIEWS} view capture limit")
        if n_views * side * side > MAX_TOTAL_PIXELS:
            raise InputError(
                f"{option}: {n_views} views of {side}x{side} px is over the {MAX_TOTAL_PIXELS} pixel capture limit"
            )
    return ScalingPlan(v, s, bv, bs)


# ----------------------------------------------------------------------------- fitting
def fit_exponent(x: Sequence[float], y: Sequence[float]) -> float | None:
    """The least-squares slope of log(y) against log(x): k in y ~ c * x^k.

    Points with a non-positive or non-finite value are left out (a log cannot hold them).
    None when fewer than two points with distinct x remain.
    """
    pts = [(math.log(a), math.log(b)) for a, b in zip(x, y, strict=True) if _positive(a) and _positive(b)]
    if len({p[0] for p in pts}) < 2:
        return None
    lx = np.array([p[0] for p in pts])
    ly = np.array([p[1] for p in pts])
    dx = lx - lx.mean()
    return float((dx * (ly - ly.mean())).sum() / (dx * dx).sum())


def _number(v: Any) -> float | None:
    """A finite number as float; None for anything else (missing, bool, NaN, text)."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def _positive(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


# ----------------------------------------------------------------------------- params
def scaling_params(
    cls: type[Representation], profile: str, overrides: Mapping[str, str], iterations: int = NEURAL_ITERATIONS
) -> tuple[Any, bool]:
    """The params of `cls` for the sweep and whether a training budget was imposed.

    A plugin whose `Params` has an `iterations` field trains `iterations` steps unless the
    `--set` overrides name it.
    """
    params = plugin_params(cls, profile, overrides)
    names = {f.name for f in dataclasses.fields(params)}
    if BUDGET_FIELD in names and BUDGET_FIELD not in overrides:
        return dataclasses.replace(params, **{BUDGET_FIELD: iterations}), True
    return params, False


# ----------------------------------------------------------------------------- captures
@dataclass(frozen=True)
class PyBulletSource:
    """Captures of `object` from the PyBullet generator, cached per setting (`datasets.cache`)."""

    object: str = "r2d2.urdf"

    @property
    def label(self) -> str:
        return f"pybullet:{self.object}"

    def __call__(self, setting: Setting) -> Path:
        from repbench.datasets.cache import cached_capture_dir

        return cached_capture_dir(self.object, views=setting.views, width=setting.size, height=setting.size)


# a capture source: called with a setting, returns its capture folder; `label` names it in the
# config key (so another object or generator gets another folder)
CaptureSource = Callable[[Setting], Path]


def capture_facts(captures_dir: Path) -> dict[str, Any]:
    """What the builds of one setting are handed: train views and pixels, their bytes, and the
    test views' constant baselines (for the run status)."""
    from repbench.datasets.formats import load_captures

    captures = load_captures(captures_dir)
    h, w = captures.image_size
    train = len(captures.train)
    return {
        "train_views": train,
        "train_pixels": train * h * w,
        "input_bytes": train * h * w * BYTES_PER_PIXEL,
        "baselines": capture_baselines(captures),
    }


# ----------------------------------------------------------------------------- running
@dataclass
class ScalingResult:
    """What one `run_scaling` call did: the folder, every row in it, the runs it ran and skipped."""

    folder: Path
    rows: list[dict[str, Any]]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


Event = Callable[[str, dict[str, Any]], None]


def run_id(plugin: str, setting: Setting) -> str:
    """`point_cloud__size=128__views=25`: one run of one plugin on one setting."""
    return f"{plugin}__{setting.key()}"


def scaling_config(
    source_label: str, plan: ScalingPlan, options: Any, profile: str, sets: Sequence[str]
) -> dict[str, Any]:
    """What decides a run's result besides its plugin and setting (hashed into the key).

    The plugins and the series' values are left out, so a sweep can be extended in place
    with more plugins or settings; the base setting is in, since every series hangs on it.
    """
    opts = result_options(options)
    return {
        "kind": KIND,
        "captures": source_label,
        "base": [plan.base_views, plan.base_size],
        "profile": profile,
        "sets": sorted(sets),
        "neural_iterations": NEURAL_ITERATIONS,
        "options": opts,
    }


def _info(
    config: dict[str, Any],
    plan: ScalingPlan,
    params: Mapping[str, Any],
    budgeted: Sequence[str],
    options: Any,
) -> dict[str, Any]:
    key = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return {
        "format": FORMAT_VERSION,
        "kind": KIND,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "key": key,
        "config": config,
        "plugin": "scaling",
        "factors": {"views": list(plan.views), "size": list(plan.sizes)},
        "base": {"views": plan.base_views, "size": plan.base_size},
        "plugins": {n: p.to_dict() for n, p in params.items()},
        "budgeted": list(budgeted),
        "options": dataclasses.asdict(options),
    }


def run_scaling(
    classes: Mapping[str, type[Representation]],
    params: Mapping[str, Any],
    source: CaptureSource,
    out: Path,
    plan: ScalingPlan,
    options: Any,
    *,
    config: dict[str, Any],
    budgeted: Sequence[str] = (),
    executor: str | Executor = "local",
    address: str | None = None,
    workers: int = 1,
    retry_failed: bool = False,
    on_event: Event | None = None,
    memory_limit_bytes: int | None = None,
) -> ScalingResult:
    """Build and measure every plugin on every setting not yet in `out`; write rows and tables.

    Args:
        classes, params: the plugins (name -> class, name -> its params).
        source: makes (or finds) the capture folder of a setting.
        out: the sweep folder.
        plan: the settings.
        options: the harness's `MeasureOptions`.
        config: `scaling_config(...)`: a folder made with another config is refused.
        budgeted: the plugins whose training budget the sweep fixed (said in the report).
        executor, address, workers, retry_failed, memory_limit_bytes: as `sweep.run_sweep`; one worker
            by default, so the timings do not share the CPU with each other.
        on_event: "start" ({"folder", "todo", "skipped"}), "setting" ({"setting"}) and "row"
            ({"row", "done", "total"}).

    Raises:
        InputError: a folder of another sweep, `out` under a file, another sweep running in it.
        SweepInterrupted: on Ctrl-C, after saving what finished.
    """
    folder = SweepFolder(out)
    check_out_path(folder.root)
    run = executor_for(executor, address)
    with folder.locked():
        info = folder.open(_info(config, plan, params, budgeted, options))
        done = folder.finished_ids(include_failed=not retry_failed)
        todo = {s: [n for n in classes if run_id(n, s) not in done] for s in plan.settings()}
        skipped = [run_id(n, s) for s in plan.settings() for n in classes if n not in todo[s]]
        total = sum(len(v) for v in todo.values())
        if on_event:
            ids = [run_id(n, s) for s, names in todo.items() for n in names]
            on_event("start", {"folder": folder.root, "todo": ids, "skipped": skipped})
        ran: list[str] = []
        for setting, names in todo.items():
            if names:
                _run_setting(
                    setting,
                    names,
                    classes,
                    params,
                    source,
                    folder,
                    plan,
                    options,
                    run,
                    workers,
                    memory_limit_bytes,
                    on_event,
                    ran,
                    total,
                )
        write_scaling_report(folder.root, info)
        return ScalingResult(folder.root, folder.read_rows(), ran, skipped)


def _run_setting(
    setting: Setting,
    names: Sequence[str],
    classes: Mapping[str, type[Representation]],
    params: Mapping[str, Any],
    source: CaptureSource,
    folder: SweepFolder,
    plan: ScalingPlan,
    options: Any,
    run: Executor,
    workers: int,
    memory_limit_bytes: int | None,
    on_event: Event | None,
    ran: list[str],
    total: int,
) -> None:
    """Make the setting's capture, run the plugins on it, write each row as it finishes."""
    if on_event:
        on_event("setting", {"setting": setting})
    captures_dir = Path(source(setting)).resolve()
    facts = capture_facts(captures_dir)
    tasks = [
        Task(
            run_id(n, setting),
            {"views": setting.views, "size": setting.size},
            PluginJob.from_class(classes[n], params[n]),
            folder.run_dir(run_id(n, setting)),
        )
        for n in names
    ]
    extra = {
        "views": setting.views,
        "size": setting.size,
        "pixels": setting.pixels,
        "series": plan.factors_of(setting),
        "captures_dir": str(captures_dir),
        **{k: v for k, v in facts.items() if k != "baselines"},
    }
    record_results(
        run(tasks, captures_dir, options, workers, memory_limit_bytes),
        tasks,
        folder,
        facts["baselines"],
        ran=ran,
        total=total,
        refresh=lambda: write_scaling_report(folder.root),  # the report follows every row
        on_event=on_event,
        extra=extra,
    )


# ----------------------------------------------------------------------------- tables
RECORD_COLUMNS = (
    "plugin",
    "views",
    "size",
    "train_pixels",
    "status",
    "build_s",
    "cpu_s",
    "build_memory_bytes",
    "peak_rss_bytes",
    "input_bytes",
    "size_bytes",
    "memory_ratio",
    "query_rate",
    "error",
)


def record_of(row: Mapping[str, Any]) -> dict[str, Any]:
    """One run's record: its setting, status and the metrics (None where not measured)."""
    peak, base = _number(row.get("peak_rss_bytes")), _number(row.get("baseline_rss_bytes"))
    size, given = _number(row.get("size_bytes")), _number(row.get("input_bytes"))
    memory = peak - base if peak is not None and base is not None else None
    ratio = memory / (given + size) if memory is not None and given and size and given + size > 0 else None
    status = row.get("sweep_status") or run_status(row)
    return {
        "plugin": row.get("name"),
        "views": row.get("views"),
        "size": row.get("size"),
        "train_pixels": row.get("train_pixels"),
        "series": list(row.get("series") or []),
        "status": status,
        "build_s": row.get("build_s"),
        "cpu_s": row.get("cpu_s"),
        "build_memory_bytes": memory,
        "peak_rss_bytes": peak,
        "input_bytes": given,
        "size_bytes": size,
        "memory_ratio": ratio,
        "query_rate": row.get("query_rate"),
        "error": row.get("error") or row.get("reason"),
    }


def scaling_records(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The records of every run, by plugin then pixel count."""
    recs = [record_of(r) for r in rows]
    return sorted(recs, key=lambda r: (str(r["plugin"]), r["train_pixels"] or 0, r["views"] or 0))


def exponents(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The fitted exponent of every metric, per plugin and factor, over its ok runs.

    Returns:
        One dict per (plugin, factor): "plugin", "factor", "runs" (ok runs in the series),
        "pixels" [smallest, largest], and one key per metric of `METRICS` (None where fewer
        than two runs measured it).
    """
    out = []
    for plugin in sorted({str(r["plugin"]) for r in records}):
        for factor in FACTORS:
            recs = [
                r
                for r in records
                if r["plugin"] == plugin
                and factor in r["series"]
                and r["status"] == "ok"
                and _positive(r["train_pixels"])
            ]
            if not recs:
                continue
            px = [float(r["train_pixels"]) for r in recs]
            fit: dict[str, Any] = {
                "plugin": plugin,
                "factor": factor,
                "runs": len(recs),
                "pixels": [min(px), max(px)],
            }
            for key, _, _ in METRICS:
                values = [_number(r.get(key)) for r in recs]
                fit[key] = fit_exponent(px, [math.nan if v is None else v for v in values])
            out.append(fit)
    return out


def _cell(key: str, value: Any) -> str:
    """A table cell: bytes in MB, seconds and ratios to 3 significant digits, "-" when missing."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    if key.endswith("_bytes"):
        return f"{value / 1e6:.3g}"
    if key in ("views", "size", "train_pixels"):
        return str(int(value))
    return f"{value:.3g}"


def records_markdown(records: Sequence[Mapping[str, Any]]) -> str:
    """Every run: setting, status and the metrics (bytes in MB)."""
    from repbench.bench.report.tables import markdown_table

    header = [c.replace("_bytes", " MB") for c in RECORD_COLUMNS]
    return markdown_table(header, [[_cell(c, r.get(c)) for c in RECORD_COLUMNS] for r in records])


def exponents_markdown(fits: Sequence[Mapping[str, Any]]) -> str:
    """The exponents: one row per plugin and factor, one column per metric."""
    from repbench.bench.report.tables import markdown_table

    header = ["plugin", "factor", "runs", "train pixels", *(f"k {label}" for _, label, _ in METRICS)]
    body = [
        [
            str(f["plugin"]),
            str(f["factor"]),
            str(f["runs"]),
            f"{f['pixels'][0]:.3g}..{f['pixels'][1]:.3g}",
            *(_exponent_text(f.get(key)) for key, _, _ in METRICS),
        ]
        for f in fits
    ]
    return markdown_table(header, body)


def _exponent_text(k: Any) -> str:
    return "-" if k is None else f"{k:.2f}"


def write_scaling_report(root: str | Path, info: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """(Re)write scaling.csv/.md, exponents.csv/.md, scaling.png and report.md from the rows."""
    from repbench.bench.report.scaling_figure import figure_scaling
    from repbench.bench.results import records_csv
    from repbench.core.atomic import write_text

    folder = SweepFolder(root)
    info = info if info is not None else folder.read_info()
    records = scaling_records(folder.read_rows())
    fits = exponents(records)
    paths = {
        name: folder.root / name
        for name in ("scaling.csv", "scaling.md", "exponents.csv", "exponents.md", "report.md")
    }
    write_text(paths["scaling.csv"], records_csv(records, RECORD_COLUMNS))
    write_text(paths["scaling.md"], records_markdown(records) + "\n")
    fit_columns = ("plugin", "factor", "runs", *(k for k, _, _ in METRICS))
    write_text(paths["exponents.csv"], records_csv(fits, fit_columns))
    write_text(paths["exponents.md"], exponents_markdown(fits) + "\n")
    figure = figure_scaling(records, fits, folder.root / "scaling.png")
    if figure is not None:
        paths["scaling.png"] = figure
    write_text(paths["report.md"], report_markdown(records, fits, info, figure is not None))
    return paths


def report_markdown(
    records: Sequence[Mapping[str, Any]],
    fits: Sequence[Mapping[str, Any]],
    info: Mapping[str, Any],
    figure: bool,
) -> str:
    """report.md of a scaling sweep: what was run, the exponents, the figure, every run."""
    base = info.get("base") or {}
    budgeted = list(info.get("budgeted") or [])
    lines = [
        "# repbench scaling sweep",
        "",
        f"- **captures**: {(info.get('config') or {}).get('captures')}",
        f"- **views series**: {info.get('factors', {}).get('views')} views at {base.get('size')} px",
        f"- **resolution series**: {info.get('factors', {}).get('size')} px at {base.get('views')} views",
        f"- **profile**: {(info.get('config') or {}).get('profile')}",
        "",
        "Exponent k of metric ~ (train pixels)^k: the least-squares slope on log-log axes, per "
        "plugin and factor, over the runs that finished. Build memory is the build's peak RSS less "
        "the RSS before it (the loaded captures); memory ratio is that over input (train rgb, "
        "depth, masks) plus output bytes.",
        "",
    ]
    if budgeted:
        lines += [
            f"Neural plugins ({', '.join(budgeted)}) train a fixed budget of "
            f"{(info.get('config') or {}).get('neural_iterations')} steps in every setting: their "
            "build time is bound by that budget, not by the capture.",
            "",
        ]
    lines += ["## Exponents", "", exponents_markdown(fits), ""]
    if figure:
        lines += ["## Figure", "", "![scaling](scaling.png)", ""]
    lines += ["## Runs", "", records_markdown(records), ""]
    not_ok = [r for r in records if r["status"] != "ok"]
    lines += [
        f"- `{r['plugin']}` {r['views']} views x {r['size']} px: {r['status']}: {r['error']}" for r in not_ok
    ]
    return "\n".join(lines) + "\n"
