"""The run folder: where a benchmark run writes each result as soon as it exists.

Layout (every file written atomically, so an interrupted run keeps what finished)::

    RUN_DIR/
        run.json              the run's options: captures, profile, plugins and params, baselines
        environment.json      versions, CPU, GPU, commit, seeds (bench.environment)
        results/<plugin>.json one row per plugin, written when its child process ends
        results.csv           all rows so far, rewritten after each plugin
        results.json          {"baselines": ..., "results": [rows]}, rewritten after each plugin
        maps/<plugin><suffix> the saved representations (the files `size_bytes` measures)
        renders/<plugin>/view_<k>.png     the first held-out views each renderer drew
        renders/ground_truth/view_<k>.png the same views' targets
        figures/*.png, report.md, report.html   written by bench.report.run_report

run.json holds "interrupted": False from the start; an interrupted run (Ctrl-C) rewrites it
with True (`RunFolder.mark_interrupted`), so the report can say the run is incomplete.

Rows are flat dicts (see `COLUMNS`); "status" is "ok", "failed" (with "error" and "stage") or
"not_applicable" (with the plugin's "reason", and nothing measured). Image metrics: "psnr" is the mean of per-view PSNR
(spread "psnr_std"), "psnr_pooled" the PSNR of the pooled MSE. Geometry: the headline keys
compare with the surface the cameras saw ("geometry_reference": "visible") or the whole
surface ("whole") when the capture does not say what was seen; the "*_whole" keys always
compare with the whole surface. Distance (`bench.harness.distance`, maps with `distance` only):
"distance_mae", "distance_p95", "distance_mae_near" (metres), "distance_unsafe_free" (a
fraction), "distance_rate" (points/s). "peak_rss_bytes" is the build's own high-water mark, measured
as "rss_method" says, beside "baseline_rss_bytes" (RSS just before the build). "build_s" and
"cpu_s" time the build; "eval_s" (wall), "eval_cpu_s" and "eval_stage_s" ({stage: s}) the
evaluation after it. "limit_cpu_s" (CPU seconds per "limit_threads") and "limit_wall_s" (the
wall-clock backstop) are the time limits the run had. JSON has no infinity: an infinite value (the PSNR of a
perfect image) is written as null and its key listed in the row's "infinite" list, from which
`read_rows` restores `math.inf`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import statistics
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypedDict, cast

from repbench.bench.run_schema import Row, RunInfo
from repbench.core.atomic import file_in_the_way, write_json, write_text
from repbench.core.errors import CaptureError, InputError
from repbench.core.schema import validate
from repbench.datasets.safe_read import read_json


class ResultRow(TypedDict, total=False):
    """One result row as the harness writes it and `read_row` gives it back (the module
    docstring says what each field means; `run_schema.Row` bounds them when read).

    A row holds the keys its plugin's capabilities measured and no others: every key is
    optional. Units: bytes, seconds (wall unless "cpu"), dB, metres, points per second.
    """

    name: str
    status: str  # STATUS_OK, STATUS_FAILED or STATUS_NOT_APPLICABLE
    error: str | None
    stage: str | None
    reason: str | None
    traceback: str | None
    params: dict[str, Any]
    infinite: list[str]
    # the build and the files
    size_bytes: int
    file_bytes: int
    map_file: str
    build_s: float
    cpu_s: float
    peak_rss_bytes: int
    baseline_rss_bytes: int
    rss_method: str
    build_info: dict[str, Any]
    # the evaluation
    eval_s: float
    eval_cpu_s: float
    eval_stage_s: dict[str, float]
    query_points: int
    query_rate: float
    occupied_fraction: float | None
    # the held-out views (a Renderable)
    test_views: int
    render_s: float
    psnr: float | None
    psnr_std: float | None
    psnr_views: list[float]
    psnr_pooled: float
    psnr_object: float
    psnr_object_pooled: float
    ssim: float | None
    lpips: float | None
    lpips_note: str | None
    collapsed: bool
    # the rendered depth against the sensor's on the held-out views (`metrics.depth_errors`)
    depth_views: int
    depth_abs_rel: float | None
    depth_rmse: float | None
    depth_delta_1_25: float | None
    depth_coverage: float | None
    # the same on the extrapolation views (off the camera path), where the capture has them
    extrap_views: int
    render_s_extrap: float
    psnr_extrap: float | None
    psnr_std_extrap: float | None
    psnr_views_extrap: list[float]
    psnr_pooled_extrap: float
    psnr_object_extrap: float
    psnr_object_pooled_extrap: float
    ssim_extrap: float | None
    lpips_extrap: float | None
    lpips_note_extrap: str | None
    depth_views_extrap: int
    depth_abs_rel_extrap: float | None
    depth_rmse_extrap: float | None
    depth_delta_1_25_extrap: float | None
    depth_coverage_extrap: float | None
    # geometry (a HasSurface; iou with any ground truth)
    chamfer_l1: float
    fscore: float
    precision: float
    recall: float
    chamfer_l1_whole: float
    fscore_whole: float
    precision_whole: float
    recall_whole: float
    geometry_reference: str
    fscore_threshold: float
    iou: float
    # distance (a Distance)
    distance_signed: bool
    distance_mae: float | None
    distance_p95: float | None
    distance_mae_near: float | None
    distance_unsafe_free: float | None
    distance_rate: float
    distance_prep_s: float
    distance_points: int
    distance_near_points: int
    distance_collision_points: int
    # the parent's view of the child and its limits
    child_wall_s: float
    child_peak_rss_bytes: int | None
    child_cpu_s: float | None
    exitcode: int | None
    child_pid: int | None
    memory_limit_bytes: int | None
    limit_cpu_s: float | None
    limit_threads: int | None
    limit_wall_s: float | None
    # a run with --online (`bench.harness.online`): {clock: its stream's summary,
    # "series_file", "batch", "final", "delta"}
    online: dict[str, Any]
    # a sweep's row adds its run
    run_id: str
    factors: dict[str, Any]
    sweep_status: str


# the columns of results.csv, in order; rows may hold more keys (results.json keeps them all)
COLUMNS = (
    "name",
    "status",
    "error",
    "stage",
    "reason",
    "size_bytes",
    "file_bytes",
    "build_s",
    "cpu_s",
    "eval_s",
    "eval_cpu_s",
    "peak_rss_bytes",
    "baseline_rss_bytes",
    "rss_method",
    "child_peak_rss_bytes",
    "memory_limit_bytes",
    "limit_cpu_s",
    "limit_threads",
    "limit_wall_s",
    "child_wall_s",
    "query_rate",
    "query_points",
    "psnr",
    "psnr_std",
    "psnr_pooled",
    "psnr_object",
    "psnr_object_pooled",
    "ssim",
    "lpips",
    "lpips_note",
    "collapsed",
    "render_s",
    "test_views",
    "depth_abs_rel",
    "depth_rmse",
    "depth_delta_1_25",
    "depth_coverage",
    "chamfer_l1",
    "fscore",
    "precision",
    "recall",
    "geometry_reference",
    "chamfer_l1_whole",
    "fscore_whole",
    "precision_whole",
    "recall_whole",
    "fscore_threshold",
    "iou",
    "distance_signed",
    "distance_mae",
    "distance_p95",
    "distance_mae_near",
    "distance_unsafe_free",
    "distance_rate",
    "distance_points",
    "map_file",
    "params",
)

STATUS_OK = "ok"
STATUS_FAILED = "failed"
# the plugin said it cannot work on this capture (`Representation.not_applicable`): nothing
# was built; the row holds the plugin's "reason" and no measurement. Not a failure: a run
# with only ok and not-applicable rows succeeded, and a sweep does not retry such a run
STATUS_NOT_APPLICABLE = "not_applicable"
NOT_APPLICABLE_KEY = "reason"


def is_failure(row: Mapping[str, Any]) -> bool:
    """Whether a row failed: any status but ok and not_applicable (a row without one too)."""
    return row.get("status") not in (STATUS_OK, STATUS_NOT_APPLICABLE)


def not_applicable_text(row: Mapping[str, Any]) -> str:
    """The words a report prints for a not-applicable row: "not applicable: <reason>"."""
    return f"not applicable: {row.get(NOT_APPLICABLE_KEY) or 'no reason given'}"


class RunFolder:
    """Paths and atomic writers of one run folder."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    # paths -------------------------------------------------------------------
    @property
    def results_dir(self) -> Path:
        return self.root / "results"

    @property
    def maps_dir(self) -> Path:
        return self.root / "maps"

    @property
    def renders_dir(self) -> Path:
        return self.root / "renders"

    @property
    def figures_dir(self) -> Path:
        return self.root / "figures"

    def result_path(self, name: str) -> Path:
        """Where the row of plugin `name` is written."""
        return self.results_dir / f"{name}.json"

    def render_path(self, name: str, view: int) -> Path:
        """The PNG of held-out view `view` (a capture index) as plugin `name` rendered it."""
        return self.renders_dir / name / f"view_{view:03d}.png"

    # writing -----------------------------------------------------------------
    def create(self) -> None:
        """Make the folder; refuse one that already holds a run (never mix two runs' rows).

        Raises:
            InputError: the folder exists and is not empty, it or a folder above it is a
                file, or it cannot be made (the OS's reason).
        """
        check_can_create(self.root)
        if self.root.exists() and any(self.root.iterdir()):
            raise InputError(f"{self.root} exists and is not empty; choose another --out")
        try:
            for d in (self.root, self.results_dir, self.maps_dir, self.renders_dir):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{self.root}: cannot make the run folder ({exc.strerror or exc})") from None

    def write_run_info(self, info: dict[str, Any]) -> None:
        write_json(self.root / "run.json", info)

    def mark_interrupted(self) -> None:
        """Rewrite run.json (atomically) with "interrupted": True: the run did not finish."""
        info = self.read_run_info()
        info["interrupted"] = True
        self.write_run_info(info)

    def write_environment(self, env: dict[str, Any]) -> None:
        write_json(self.root / "environment.json", env)

    def write_result(self, row: Mapping[str, Any], order: list[str] | None = None) -> None:
        """Write one plugin's row, then rewrite results.csv and results.json from all rows."""
        write_json(self.result_path(str(row["name"])), encode_row(row))
        rows = self.read_rows(order)
        baselines = self.read_run_info().get("baselines", {})
        write_json(
            self.root / "results.json", {"baselines": baselines, "results": [encode_row(r) for r in rows]}
        )
        write_text(self.root / "results.csv", rows_to_csv(rows))

    # reading -----------------------------------------------------------------
    def read_run_info(self) -> dict[str, Any]:
        """run.json, or {} when absent (a run folder made by an older or another tool).

        Raises:
            InputError: a run.json whose fields have the wrong type or range (`run_schema`).
        """
        path = self.root / "run.json"
        info = read_json_object(path, "a run file", missing_ok=True)
        validate(RunInfo, info, path)
        return info

    def read_environment(self) -> dict[str, Any]:
        """environment.json, or {} when absent."""
        return read_json_object(self.root / "environment.json", "an environment file", missing_ok=True)

    def read_rows(self, order: list[str] | None = None) -> list[ResultRow]:
        """Every finished row, in `order` (default: the run's plugin order, then by name)."""
        if not self.results_dir.is_dir():
            return []
        rows = {}
        for path in sorted(self.results_dir.glob("*.json")):
            rows[path.stem] = read_row(path, "a result file")
        if order is None:
            order = [p["name"] for p in self.read_run_info().get("plugins", [])]
        ranked = [n for n in order if n in rows] + sorted(n for n in rows if n not in order)
        return [rows[n] for n in ranked]


def check_can_create(folder: Path) -> None:
    """Refuse a folder path that is a file or lies under one (mkdir would fail half-way).

    Raises:
        InputError: naming the file in the way.
    """
    p = file_in_the_way(folder)
    if p == folder:
        raise InputError(f"{folder} exists and is a file, not a folder; choose another --out")
    if p is not None:
        raise InputError(f"{folder}: {p} is a file, not a folder; choose another --out")


def encode_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """A JSON-ready row: infinite floats become null and are listed under "infinite"."""
    out = dict(row)
    inf = sorted(k for k, v in row.items() if isinstance(v, float) and math.isinf(v) and v > 0)
    out["infinite"] = sorted(set(out.get("infinite") or []) | set(inf))
    return out


def decode_row(row: dict[str, Any]) -> dict[str, Any]:
    """Inverse of `encode_row`: the keys listed under "infinite" become `math.inf` again."""
    out = dict(row)
    for key in out.get("infinite") or []:
        out[key] = math.inf
    return out


def upgrade_row(row: dict[str, Any]) -> dict[str, Any]:
    """A row of an older harness in today's fields (a current row comes back as it is).

    Rows written before the harness measured the per-view mean had "psnr" as the pooled PSNR
    beside "psnr_views", and neither "psnr_pooled" nor "psnr_std". Their "psnr" moves to
    "psnr_pooled"; the mean and its sample standard deviation (ddof 1; None for one view) come
    from "psnr_views" when those are all finite, else both are None, so an old run is never
    shown with a mean it did not measure.
    """
    old = "psnr" in row and "psnr_views" in row and "psnr_pooled" not in row and "psnr_std" not in row
    if not old:
        return row
    views = row.get("psnr_views")
    vals = [float(v) for v in views if isinstance(v, int | float)] if isinstance(views, list) else []
    out = {**row, "psnr_pooled": row["psnr"], "psnr": None, "psnr_std": None}
    if vals and all(math.isfinite(v) for v in vals):
        out["psnr"] = statistics.fmean(vals)
        out["psnr_std"] = statistics.stdev(vals) if len(vals) >= 2 else None
    return out


def rows_to_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """CSV text of `COLUMNS` (inf written as "inf", missing as empty, params as JSON)."""
    return records_csv(rows, COLUMNS)


def records_csv(
    records: Sequence[Mapping[str, Any]], columns: Sequence[str], text: Callable[[Any], str] = str
) -> str:
    """CSV text of `columns` of `records`, each cell through `csv_cell(value, text)`."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for rec in records:
        writer.writerow([csv_cell(rec.get(col), text) for col in columns])
    return buf.getvalue()


def csv_cell(value: Any, text: Callable[[Any], str] = str) -> str:
    """One CSV cell: missing and NaN empty, infinities "inf"/"-inf", dicts and lists as JSON,
    anything else through `text`."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True)
    return text(value)


def read_row(path: Path, what: str) -> ResultRow:
    """One result row from `path`, checked against `run_schema.Row`, infinities restored and
    an older harness's fields upgraded (`upgrade_row`): every reader of rows goes through it.

    Raises:
        InputError: not JSON, not an object, or a field of the wrong type or range.
    """
    row = read_json_object(path, what)
    validate(Row, row, path)
    return cast(ResultRow, upgrade_row(decode_row(row)))


def read_json_object(path: Path, what: str, *, missing_ok: bool = False) -> dict[str, Any]:
    """The JSON object in `path`, read with the bounded capture reader (`safe_read.read_json`).

    Args:
        path: the file.
        what: what the file should be, for the message ("a result file").
        missing_ok: return {} when there is no such file instead of failing.

    Raises:
        InputError: "<path>: not <what> (<why>)": unreadable, too large, not UTF-8, not JSON,
            or JSON that is not an object.
    """
    if missing_ok and not path.is_file():
        return {}
    try:
        doc = read_json(path)
    except CaptureError as exc:
        raise InputError(f"{path}: not {what} ({str(exc).removeprefix(f'{path}: ')})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: not {what} (expected a JSON object, got {type(doc).__name__})")
    return doc
