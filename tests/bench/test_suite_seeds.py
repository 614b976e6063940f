"""A suite's seed changes what it says it changes and nothing else (real builds, tiny capture).

Seed s sets the capture's seed (camera jitter, split, sensor-noise draw) and every plugin's
`seed` parameter. The same seed in two folders gives the same rows apart from timings and the
same map bytes (a network's tensors); another seed another split, another noise draw and another trained map.
"""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path
from typing import Any

import pytest
from safetensors.numpy import load_file

from repbench.bench.sweeps import suite as SU
from repbench.bench.sweeps.suite_spec import load_suite
from repbench.core.registry import load_registry

SUITE = """
name = "seeds"
seeds = 2
profile = "smoke"
plugins = ["point_cloud", "tiny_nerf"]
[budget]
iterations = 3
[measure]
query_points = 500
surface_points = 500
gt_points = 500
saved_renders = 1
[[case]]
name = "duck"
object = "duck_vhacd.urdf"
views = 8
size = [24, 16]
gt_grid = 8
gt_samples = 500
test_fraction = 0.25
noise = "low"
"""

# what a run measures about time, memory and its process: the only fields that may differ
TIMING = {
    "build_s",
    "cpu_s",
    "eval_s",
    "eval_cpu_s",
    "eval_stage_s",
    "render_s",
    "render_s_extrap",
    "query_rate",
    "distance_rate",
    "distance_prep_s",
    "child_wall_s",
    "child_cpu_s",
    "child_pid",
    "peak_rss_bytes",
    "baseline_rss_bytes",
    "child_peak_rss_bytes",
}
# build_info's clock readings (a neural map's training time)
INFO_TIMING = {"train_seconds"}


def untimed(row: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in row.items() if k not in TIMING}
    info = out.get("build_info")
    if isinstance(info, dict):
        out["build_info"] = {k: v for k, v in info.items() if k not in INFO_TIMING}
    return out


def rows_of(out: Path) -> dict[str, dict[str, Any]]:
    return {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*.json")}


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The suite at seeds 0 and 1 in one folder, and at seed 0 alone in another."""
    root = tmp_path_factory.mktemp("suite-seeds")
    module = types.ModuleType(SU.REPORT_MODULE)
    module.write_suite_report = lambda folder, suite, rows: []  # type: ignore[attr-defined]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("REPBENCH_CACHE", str(root / "cache"))
        mp.setitem(sys.modules, SU.REPORT_MODULE, module)
        mp.setattr(SU, "_write_run_report", lambda run_dir: None)  # the reports are not compared
        (root / "seeds.toml").write_text(SUITE)
        registry = load_registry()
        spec = load_suite(str(root / "seeds.toml"), registry)
        for out, seeds in ((root / "a", 2), (root / "b", 1)):
            s = spec.select(None, seeds)
            result = SU.run_suite(s, registry, out, SU.measure_options(s), workers=1)
            assert all(r["status"] == "ok" for r in result.rows), [r.get("error") for r in result.rows]
    return root / "a", root / "b"


@pytest.mark.slow
def test_the_same_seed_gives_the_same_rows_apart_from_timings_and_the_same_maps(
    folders: tuple[Path, Path],
) -> None:
    a, b = folders
    rows_a, rows_b = rows_of(a), rows_of(b)
    assert set(rows_b) == {SU.point_id("duck", p, 0) for p in ("point_cloud", "tiny_nerf")}
    for rid, row in rows_b.items():
        assert untimed(rows_a[rid]) == untimed(row), rid
    maps_a, maps_b = (sorted((f / "cases/duck/seed-0/maps").iterdir()) for f in (a, b))
    assert [p.name for p in maps_a] == [p.name for p in maps_b] and maps_a
    for pa, pb in zip(maps_a, maps_b, strict=True):
        if pa.suffix == ".safetensors":  # its metadata keeps the training history, with times
            ta, tb = load_file(pa), load_file(pb)
            assert ta.keys() == tb.keys() and all(ta[k].tobytes() == tb[k].tobytes() for k in ta), pa.name
        else:
            assert pa.read_bytes() == pb.read_bytes(), pa.name


@pytest.mark.slow
def test_another_seed_gives_another_split_noise_draw_and_training(folders: tuple[Path, Path]) -> None:
    a, _ = folders
    info = [json.loads((a / f"cases/duck/seed-{s}/run.json").read_text())["captures"] for s in (0, 1)]
    assert info[0]["test"] != info[1]["test"]  # the split
    assert [i["metadata"]["seed"] for i in info] == [0, 1]
    # the same sensor model, whose draws come from the capture seed (`sensor_noise.noise_rng`)
    assert info[0]["metadata"]["noise"] == info[1]["metadata"]["noise"] is not None
    assert info[0]["path"] != info[1]["path"]  # two cached captures, one per seed
    rows = rows_of(a)
    nerf = [rows[SU.point_id("duck", "tiny_nerf", s)] for s in (0, 1)]
    assert [r["params"]["seed"] for r in nerf] == [0, 1]
    assert {k: v for k, v in nerf[0]["params"].items() if nerf[1]["params"][k] != v} == {"seed": 0}
    cloud = [rows[SU.point_id("duck", "point_cloud", s)] for s in (0, 1)]
    assert cloud[0]["params"] == cloud[1]["params"] and cloud[0]["fscore"] != cloud[1]["fscore"]
