"""The scaling sweep: settings, exponent fitting (exact on power laws), rows, resume, the CLI."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import _harness_plugins as hp
import pytest
from click.testing import CliRunner

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.sweeps import scaling as S
from repbench.core.analytic import analytic_captures
from repbench.core.errors import EXIT_BAD_INPUT, InputError
from repbench.datasets.formats import save_captures
from repbench.plugins.voxel_carving import VoxelCarving

OPTIONS = MeasureOptions(
    timeout_s=120.0, query_points=1000, surface_points=200, gt_points=200, saved_renders=0
)


@dataclass(frozen=True)
class AnalyticSource:
    """Sphere captures of each setting, made once in `root`."""

    root: Path
    label: str = "analytic:sphere"

    def __call__(self, setting: S.Setting) -> Path:
        folder = self.root / setting.key()
        if not folder.is_dir():
            caps = analytic_captures(
                "sphere", views=setting.views, width=setting.size, height=setting.size, grid=8
            )
            save_captures(caps, folder)
        return folder


# ----------------------------------------------------------------------------- plan and fitting
def test_the_two_series_meet_at_the_base_setting() -> None:
    plan = S.ScalingPlan(views=(8, 4), sizes=(16, 12), base_views=6, base_size=16)
    assert plan.series("views") == [S.Setting(4, 16), S.Setting(8, 16)]
    assert plan.series("resolution") == [S.Setting(6, 12), S.Setting(6, 16)]
    assert plan.settings() == [S.Setting(6, 12), S.Setting(4, 16), S.Setting(6, 16), S.Setting(8, 16)]
    assert plan.factors_of(S.Setting(6, 16)) == ["resolution"]
    both = S.ScalingPlan(views=(4, 6), sizes=(12, 16), base_views=6, base_size=16)
    assert both.factors_of(S.Setting(6, 16)) == ["views", "resolution"]
    assert len(both.settings()) == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("1,x", None, None), "'x' is not an integer"),
        (("0,2", None, None), "0 must be >= 1"),
        (("2,2", None, None), "a value is repeated"),
        ((None, None, "100"), "expected VIEWSxSIZE"),
    ],
)
def test_bad_plans_name_the_option(args: tuple[Any, ...], message: str) -> None:
    with pytest.raises(InputError, match=message):
        S.scaling_plan(*args)


@pytest.mark.parametrize("k", [1.0, 1.5, 0.5, -1.0, 2.0])
def test_the_exponent_of_a_power_law_is_exact(k: float) -> None:
    x = [25.0, 50.0, 100.0, 200.0, 400.0]
    assert S.fit_exponent(x, [3.7 * v**k for v in x]) == pytest.approx(k, abs=1e-12)


def test_the_fit_is_least_squares_and_skips_what_a_log_cannot_hold() -> None:
    # log2 y = 0, 2, 2 at log2 x = 0, 1, 2: the least-squares slope is 1, not the end-to-end 1
    assert S.fit_exponent([1, 2, 4], [1, 4, 4]) == pytest.approx(1.0)
    assert S.fit_exponent([1, 2, 4, 8], [1, 4, 4, 0.0]) == pytest.approx(1.0)
    assert S.fit_exponent([1, 2, 4], [1, math.nan, 16]) == pytest.approx(2.0)
    assert S.fit_exponent([1, 2], [1, -1]) is None  # one point left
    assert S.fit_exponent([2, 2], [1, 4]) is None  # no spread in x


def test_exponents_per_plugin_and_factor_from_records() -> None:
    def rec(plugin: str, px: int, series: list[str], status: str = "ok") -> dict[str, Any]:
        return {
            "plugin": plugin,
            "train_pixels": px,
            "series": series,
            "status": status,
            "build_s": 1e-6 * px,
            "cpu_s": 2e-6 * px**0.9,
            "build_memory_bytes": 0.01 * px**1.2,
            "size_bytes": 100.0,
            "query_rate": 1e9 / px,
        }

    records = [
        rec("a", 1000, ["views"]),
        rec("a", 2000, ["views", "resolution"]),
        rec("a", 4000, ["views"]),
        rec("a", 8000, ["resolution"]),
        rec("a", 16000, ["resolution"], status="failed"),  # left out of the fit
    ]
    fits = {f["factor"]: f for f in S.exponents(records)}
    assert fits["views"]["runs"] == 3 and fits["resolution"]["runs"] == 2
    for f in fits.values():
        assert f["build_s"] == pytest.approx(1.0)
        assert f["cpu_s"] == pytest.approx(0.9)
        assert f["build_memory_bytes"] == pytest.approx(1.2)
        assert f["size_bytes"] == pytest.approx(0.0, abs=1e-12)
        assert f["query_rate"] == pytest.approx(-1.0)
    assert fits["resolution"]["pixels"] == [2000.0, 8000.0]


def test_neural_plugins_get_a_fixed_budget_unless_set() -> None:
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    params, budgeted = S.scaling_params(TinyNeRFMap, "quick", {})
    assert budgeted and params.iterations == S.NEURAL_ITERATIONS
    params, budgeted = S.scaling_params(TinyNeRFMap, "quick", {"iterations": "7"})
    assert not budgeted and params.iterations == 7
    params, budgeted = S.scaling_params(VoxelCarving, "smoke", {})
    assert not budgeted and params == VoxelCarving.profile_params("smoke")


# ----------------------------------------------------------------------------- running
@pytest.mark.slow  # six child processes
def test_rows_per_setting_resume_and_the_report(tmp_path: Path) -> None:
    plan = S.ScalingPlan(views=(4, 6), sizes=(12, 16), base_views=6, base_size=16)
    classes = {"ball_map": hp.BallMap, "voxel_carving": VoxelCarving}
    params = {"ball_map": hp.BallMap.Params(), "voxel_carving": VoxelCarving.profile_params("smoke")}
    source = AnalyticSource(tmp_path / "captures")
    config = S.scaling_config(source.label, plan, OPTIONS, "smoke", ())
    out = tmp_path / "sweep"
    result = S.run_scaling(classes, params, source, out, plan, OPTIONS, config=config)
    assert sorted(result.ran) == sorted(S.run_id(n, s) for n in classes for s in plan.settings())
    rows = {r["run_id"]: r for r in result.rows}
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows.values())
    base = rows[S.run_id("voxel_carving", S.Setting(6, 16))]
    assert base["series"] == ["views", "resolution"]
    # 6 views with a quarter held out: 4 train views of 16 x 16
    assert (base["train_views"], base["train_pixels"], base["input_bytes"]) == (4, 4 * 256, 4 * 256 * 8)
    fits = {(f["plugin"], f["factor"]): f for f in S.exponents(S.scaling_records(result.rows))}
    assert set(fits) == {(n, f) for n in classes for f in S.FACTORS}
    assert all(f["runs"] == 2 for f in fits.values())
    for name in ("scaling.csv", "exponents.md", "report.md", "scaling.png"):
        assert (out / name).is_file()
    assert "| voxel_carving | views | 2 |" in (out / "exponents.md").read_text()
    again = S.run_scaling(classes, params, source, out, plan, OPTIONS, config=config)
    assert again.ran == [] and len(again.skipped) == 6
    other = S.scaling_config(source.label, S.ScalingPlan((4,), (12,), 4, 12), OPTIONS, "smoke", ())
    with pytest.raises(InputError, match="other settings"):
        S.run_scaling(classes, params, source, out, plan, OPTIONS, config=other)


# ----------------------------------------------------------------------------- CLI
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scaling", "--captures", "."], "makes its own captures"),
        (["--scaling", "--scaling-views", "4,a"], "'a' is not an integer"),
        (["--scaling-views", "4,8"], "need --scaling"),
        (["--scaling", "--grid", "b=1"], "leave out --grid"),
    ],
)
def test_cli_bad_scaling_options_exit_2(args: list[str], message: str, tmp_path: Path) -> None:
    from repbench.cli.main import main

    res = CliRunner().invoke(main, ["sweep", "voxel_carving", *args, "--out", str(tmp_path / "s")])
    assert res.exit_code == EXIT_BAD_INPUT, res.output
    assert message in res.output
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("views", "sizes", "message"),
    [
        (None, "64,100000", r"--scaling-sizes: an image side of 100000 px is over the 4096"),
        ("8,20000", None, r"--scaling-views: 20000 views is over the 10000"),
        ("9000", "4096", r"views of .* px is over the 134217728 pixel capture limit"),
    ],
)
def test_every_setting_is_checked_before_the_first_run(
    views: str | None, sizes: str | None, message: str
) -> None:
    from repbench.bench.sweeps.scaling import scaling_plan
    from repbench.core.errors import InputError

    with pytest.raises(InputError, match=message):
        scaling_plan(views, sizes, None)
