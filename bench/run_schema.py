"""The declared shape of a run folder's JSON (`bench.results`): run.json and the result rows.

`RunFolder.read_run_info` and `RunFolder.read_rows` (and so `repbench report`, sweeps and
figures) validate what they read against these models, so a hand-edited or foreign run folder
with `"plugins": "x"`, `"captures": 5`, a row `{}`, `"name": null` or `"size_bytes": -Infinity`
is refused with the file, the field's JSON path and the value (exit 2), not a traceback deep in
a table. Rows may hold more keys than declared here (plugins add their own, sweeps add theirs);
the declared ones are typed and bounded. Units: bytes, seconds, points per second, metres, dB.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from repbench.core.schema import Document, Text, count, finite

Seconds = Annotated[float, finite(ge=0.0, le=1e9)]
Bytes = Annotated[int, count(0, 2**60)]
Rate = Annotated[float, finite(ge=0.0, le=1e15)]
Fraction = Annotated[float, finite(ge=0.0, le=1.0)]
Decibels = Annotated[float, finite(ge=-1e3, le=1e3)]
Metres = Annotated[float, finite(ge=0.0, le=1e9)]
Count = Annotated[int, count(0, 2**53)]


class PluginEntry(Document):
    """One plugin of run.json's "plugins" list."""

    name: Annotated[Text, Field(min_length=1)]
    params: dict[Text, Any] = Field(default_factory=dict)


class RunInfo(Document):
    """run.json: the run's options (every field optional: older folders lack some)."""

    created: Text | None = None
    profile: Text | None = None
    captures: dict[Text, Any] | None = None
    plugins: list[PluginEntry] = Field(default_factory=list, max_length=10_000)
    options: dict[Text, Any] | None = None
    baselines: dict[Text, Decibels | None] = Field(default_factory=dict)
    render_views: list[Count] | None = None
    memory_limit_bytes: Bytes | None = None
    interrupted: bool = False
    workers: Count | None = None


class Row(Document):
    """One result row (results/<plugin>.json, a sweep's runs/<id>.json)."""

    name: Annotated[Text, Field(min_length=1)]
    status: Literal["ok", "failed", "not_applicable"]
    error: Text | None = None
    stage: Text | None = None
    reason: Text | None = None
    params: dict[Text, Any] | None = None
    infinite: list[Text] | None = None
    size_bytes: Bytes | None = None
    file_bytes: Bytes | None = None
    peak_rss_bytes: Bytes | None = None
    baseline_rss_bytes: Bytes | None = None
    child_peak_rss_bytes: Bytes | None = None
    memory_limit_bytes: Bytes | None = None
    build_s: Seconds | None = None
    cpu_s: Seconds | None = None
    eval_s: Seconds | None = None
    eval_cpu_s: Seconds | None = None
    child_wall_s: Seconds | None = None
    child_cpu_s: Seconds | None = None
    limit_cpu_s: Seconds | None = None
    limit_wall_s: Seconds | None = None
    render_s: Seconds | None = None
    query_rate: Rate | None = None
    distance_rate: Rate | None = None
    query_points: Count | None = None
    distance_points: Count | None = None
    test_views: Count | None = None
    depth_views: Count | None = None
    depth_abs_rel: Annotated[float, finite(ge=0.0, le=1e9)] | None = None
    depth_rmse: Metres | None = None
    depth_delta_1_25: Fraction | None = None
    depth_coverage: Fraction | None = None
    psnr: Decibels | None = None
    psnr_std: Annotated[float, finite(ge=0.0, le=1e3)] | None = None
    psnr_pooled: Decibels | None = None
    psnr_object: Decibels | None = None
    psnr_object_pooled: Decibels | None = None
    ssim: Annotated[float, finite(ge=-1.0, le=1.0)] | None = None
    lpips: Annotated[float, finite(ge=0.0, le=10.0)] | None = None
    fscore: Fraction | None = None
    precision: Fraction | None = None
    recall: Fraction | None = None
    fscore_whole: Fraction | None = None
    precision_whole: Fraction | None = None
    recall_whole: Fraction | None = None
    iou: Fraction | None = None
    distance_unsafe_free: Fraction | None = None
    chamfer_l1: Metres | None = None
    chamfer_l1_whole: Metres | None = None
    fscore_threshold: Metres | None = None
    distance_mae: Metres | None = None
    distance_p95: Metres | None = None
    distance_mae_near: Metres | None = None
