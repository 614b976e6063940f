"""The shipped benchmarks (pytest11 plugin repbench.bench.pytest_plugin), run with pytester."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.measurements import geometry_metrics
from repbench.core.analytic import analytic_captures
from repbench.datasets.formats import load_captures, save_captures
from repbench.plugins.point_cloud import PointCloud

pytest_plugins = ["pytester"]

COMPARE = "import sys; from pytest_benchmark.cli import main; sys.argv[0] = 'pytest-benchmark'; main()"
THIRDPARTY = Path(__file__).parents[1] / "thirdparty" / "repbench_hull" / "src"


@pytest.fixture(scope="module")
def tiny_capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-view 16x16 analytic sphere (4 train, 2 held out) saved as a capture folder."""
    folder = tmp_path_factory.mktemp("caps") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=6, width=16, height=16), folder)
    return folder


@pytest.fixture
def hull_entry_point(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    """The example plugin registered through a conftest hook, as an installed entry point would be."""
    monkeypatch.syspath_prepend(str(THIRDPARTY))
    pytester.makeconftest(
        """
        import importlib.metadata
        from repbench.core.registry import ENTRY_POINT_GROUP

        _real = importlib.metadata.entry_points
        _hull = importlib.metadata.EntryPoint(
            name="convex_hull", value="repbench_hull", group=ENTRY_POINT_GROUP
        )

        def _entry_points(**kw):
            eps = _real(**kw)
            if kw.get("group") == ENTRY_POINT_GROUP:
                return importlib.metadata.EntryPoints([*eps, _hull])
            return eps

        # at import, before any pytest_configure loads the registry; undone when the run ends
        importlib.metadata.entry_points = _entry_points

        def pytest_unconfigure(config):
            importlib.metadata.entry_points = _real
        """
    )


def _run(pytester: pytest.Pytester, *args: str) -> pytest.RunResult:
    # -p no:cacheprovider: nothing written beside the tests; in-process, so the conftest applies
    return pytester.runpytest_inprocess("-p", "no:cacheprovider", *args)


@pytest.mark.usefixtures("hull_entry_point")
def test_two_plugins_side_by_side_in_groups_and_json(pytester: pytest.Pytester, tiny_capture: Path) -> None:
    out_json = pytester.path / "out.json"
    result = _run(
        pytester,
        "--repbench-plugins",
        "point_cloud,convex_hull",
        "--repbench-captures",
        str(tiny_capture),
        "--repbench-profile",
        "smoke",
        "--repbench-query-points",
        "500",
        f"--benchmark-json={out_json}",
    )
    result.assert_outcomes(passed=6)
    held_out = [int(i) for i in load_captures(tiny_capture).test]  # the same views for both
    assert len(held_out) == 2
    text = result.stdout.str()
    for group in ("benchmark 'build'", "benchmark 'query (500 points)'", "benchmark 'render (2 views)'"):
        assert group in text
    data = json.loads(out_json.read_text())
    by = {(b["group"], b["params"]["plugin"]): b for b in data["benchmarks"]}
    assert set(by) == {
        (g, p)
        for g in ("build", "query (500 points)", "render (2 views)")
        for p in ("point_cloud", "convex_hull")
    }
    # the same Chamfer as `repbench run` gives the same map: the run's point counts
    caps = load_captures(tiny_capture)
    cloud = PointCloud(PointCloud.profile_params("smoke"))
    cloud.build(caps)
    assert caps.ground_truth is not None
    run_scores = geometry_metrics(cloud, caps.ground_truth, MeasureOptions.for_profile("smoke"))
    assert by["build", "point_cloud"]["extra_info"]["chamfer_l1"] == pytest.approx(run_scores["chamfer_l1"])
    for p in ("point_cloud", "convex_hull"):
        build = by["build", p]
        assert build["extra_info"]["surface_points"] == MeasureOptions().surface_points
        assert build["extra_info"]["gt_points"] == MeasureOptions().gt_points
        assert build["stats"]["rounds"] == 3  # cheap: several rounds after a warm-up build
        assert build["extra_info"]["size_bytes"] > 0
        assert 0.0 <= build["extra_info"]["fscore"] <= 1.0 and build["extra_info"]["chamfer_l1"] > 0
        assert build["extra_info"]["captures"] == str(tiny_capture)
        assert build["extra_info"]["profile"] == "smoke" and "rounds_note" not in build["extra_info"]
        query = by["query (500 points)", p]
        assert query["stats"]["rounds"] == 5 and query["extra_info"]["points"] == 500
        assert 0.0 <= query["extra_info"]["iou"] <= 1.0
        render = by["render (2 views)", p]
        assert render["extra_info"]["render_views"] == held_out
        assert render["extra_info"]["psnr"] > 0
    compare = subprocess.run(
        # the `pytest-benchmark` command's own entry (its module has no __main__)
        [sys.executable, "-c", COMPARE, "compare", str(out_json), "--group-by=group"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert compare.returncode == 0, compare.stderr
    assert "test_build[convex_hull]" in compare.stdout and "test_build[point_cloud]" in compare.stdout


def test_inert_without_its_option(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        """
        import sys

        def test_nothing_heavy_was_imported():
            heavy = [m for m in ("torch", "numpy", "repbench.bench.pytest_benchmarks") if m in sys.modules]
            assert heavy == []
        """
    )
    # a fresh interpreter: this process has imported numpy long ago
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)


def test_without_pytest_benchmark_the_option_says_what_to_install(pytester: pytest.Pytester) -> None:
    result = _run(pytester, "-p", "no:benchmark", "--repbench-plugins", "point_cloud")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*--repbench-plugins needs pytest-benchmark*pip install pytest-benchmark*"])


def test_an_unknown_plugin_is_a_usage_error_naming_the_choices(
    pytester: pytest.Pytester, tiny_capture: Path
) -> None:
    result = _run(pytester, "--repbench-plugins", "nope", "--repbench-captures", str(tiny_capture))
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*--repbench-plugins: unknown plugin 'nope'; available: *point_cloud*"])


def test_a_bad_capture_path_is_a_usage_error_naming_it(pytester: pytest.Pytester, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_capture"
    result = _run(pytester, "--repbench-plugins", "point_cloud", "--repbench-captures", str(missing))
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines([f"*--repbench-captures: {missing}: no such capture folder or file*"])


def test_a_slow_build_is_timed_in_one_round_and_says_so(
    pytester: pytest.Pytester, tiny_capture: Path
) -> None:
    # every build counts as slow here: the threshold set to 0 s for this run, restored after
    pytester.makeconftest(
        """
        import repbench.bench.pytest_benchmarks as bench

        _threshold = bench.ONE_ROUND_ABOVE_S
        bench.ONE_ROUND_ABOVE_S = 0.0

        def pytest_unconfigure(config):
            bench.ONE_ROUND_ABOVE_S = _threshold
        """
    )
    out_json = pytester.path / "out.json"
    args = ["--repbench-plugins", "point_cloud", "--repbench-captures", str(tiny_capture)]
    result = _run(
        pytester, *args, "--repbench-profile", "smoke", "-k", "test_build", f"--benchmark-json={out_json}"
    )
    result.assert_outcomes(passed=1, deselected=2)  # -k applies to the generated tests
    [build] = json.loads(out_json.read_text())["benchmarks"]
    assert build["stats"]["rounds"] == 1
    assert build["extra_info"]["rounds_note"].startswith("one round: the warm-up build took ")
