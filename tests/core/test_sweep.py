"""`repbench sweep`: grid parsing, resumable folders, both executors, tables and the CLI."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from click.testing import CliRunner

from repbench.core import sweep as S
from repbench.core import sweep_report as R
from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.harness import MeasureOptions
from repbench.core.params import RepParams, param
from repbench.core.registry import Registry
from repbench.core.representation import Representation, check_points

LOG_ENV = "REPBENCH_SWEEP_TEST_LOG"
OPTIONS = MeasureOptions(
    timeout_s=60.0, query_points=1000, surface_points=200, gt_points=500, saved_renders=1
)


class GridToy(Representation):
    """A cheap renderer: seed 1 draws the background (collapsed), other seeds the sphere in grey b/10.

    Each build appends a line to $REPBENCH_SWEEP_TEST_LOG, so a test counts the child runs;
    the point named by `crash_on` ("seed:b") kills its own process mid-build.
    """

    name: ClassVar[str] = "grid_toy"
    description: ClassVar[str] = "test-only representation for sweeps"
    suffix: ClassVar[str] = ".json"
    rate_distortion_grid: ClassVar[dict[str, list[Any]]] = {"b": [1, 3]}

    @dataclass(frozen=True)
    class Params(RepParams):
        seed: int = param(0, "Seed.", ge=0)
        b: int = param(1, "Grey level in tenths.", ge=0, le=10)
        crash_on: str = param("", "seed:b of the run that crashes.")

    background = np.ones(3, np.float32)

    def build(self, captures: CaptureSet) -> None:
        p = self.params
        assert isinstance(p, GridToy.Params)
        log = os.environ.get(LOG_ENV)
        if log:
            with open(log, "a") as f:
                f.write(f"{p.seed}:{p.b}\n")
        if p.crash_on == f"{p.seed}:{p.b}":
            os._exit(3)
        self.background = np.asarray(captures.background, np.float32)

    def build_info(self) -> dict[str, Any]:
        assert isinstance(self.params, GridToy.Params)
        return {"final_loss": 0.1 * self.params.b}

    def save(self, path: str | os.PathLike[str]) -> Path:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.params.to_dict()))
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GridToy:
        return cls(cls.Params(**json.loads(Path(path).read_text())))

    def query(self, points: Any) -> Any:
        return np.zeros(len(check_points(points)), np.float32)

    def render(self, camera: Camera) -> tuple[Any, Any]:
        assert isinstance(self.params, GridToy.Params)
        rgb = np.broadcast_to(self.background, (camera.height, camera.width, 3)).astype(np.float32)
        if self.params.seed != 1:
            # the test scene's sphere (radius 0.5 at the origin) in grey b/10: better than any
            # constant image, so not collapsed (a constant grey would score below both baselines)
            o, d = camera.rays()
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
            od = (o * d).sum(1)
            hit = (od < 0) & (od**2 - (o * o).sum(1) + 0.25 >= 0)
            rgb = rgb.copy()
            rgb[hit.reshape(camera.height, camera.width)] = self.params.b / 10
        return rgb, np.full((camera.height, camera.width), np.nan, np.float32)


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from repbench.datasets.analytic import analytic_captures
    from repbench.datasets.formats import save_captures

    folder = tmp_path_factory.mktemp("sweep") / "captures"
    save_captures(analytic_captures("sphere", size=0.5, views=6, width=16, height=16, grid=8), folder)
    return folder


@pytest.fixture
def log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "builds.log"
    monkeypatch.setenv(LOG_ENV, str(path))
    return path


def builds(log: Path) -> list[str]:
    return sorted(log.read_text().split()) if log.exists() else []


def spec(grid: dict[str, list[str]] | None = None, **sets: str) -> S.SweepSpec:
    return S.make_spec(GridToy, grid or {"seed": ["1", "2"], "b": ["1", "2"]}, sets, "quick")


# ----------------------------------------------------------------------------- grid
def test_parse_grid_keeps_order_and_values() -> None:
    assert S.parse_grid(["lr=5e-3, 5e-4", "L=6"]) == {"lr": ["5e-3", "5e-4"], "L": ["6"]}


@pytest.mark.parametrize(
    ("texts", "message"),
    [
        (["lr"], "no '='"),
        (["lr="], "no values"),
        (["=1"], "name before '=' is empty"),
        (["lr=1,,2"], "empty value"),
        (["lr=1", "lr=2"], "given twice"),
    ],
)
def test_parse_grid_rejects(texts: list[str], message: str) -> None:
    with pytest.raises(InputError, match=message):
        S.parse_grid(texts)


def test_spec_validates_names_values_and_points() -> None:
    s = spec()
    assert [S.run_id(p) for p in s.points()] == ["b=1__seed=1", "b=2__seed=1", "b=1__seed=2", "b=2__seed=2"]
    with pytest.raises(ParamError, match=r"unknown parameter 'grid_toy\.nope'.*known: b, crash_on, seed"):
        spec({"nope": ["1"]})
    with pytest.raises(ParamError, match="b: cannot read 'x' as int"):
        spec({"b": ["1", "x"]})
    with pytest.raises(ParamError, match=r"\.b: must be <= 10"):
        spec({"b": ["11"]})
    with pytest.raises(InputError, match="repeats the value"):
        spec({"b": ["1", "01"]})
    with pytest.raises(InputError, match="both as --set and as --grid"):
        spec({"b": ["1"]}, b="2")


def test_run_id_is_sorted_and_file_safe() -> None:
    assert S.run_id({"lr": 5e-5, "L": 6, "seed": 2057}) == "L=6__lr=5e-05__seed=2057"
    odd = S.run_id({"mode": "a/b"})
    assert "/" not in odd and odd.startswith("mode=a_b-")


def test_paper_table_and_status() -> None:
    assert len(S.PAPER_PSNR) == 36
    status = [S.paper_status(v) for v in S.PAPER_PSNR.values()]
    assert (status.count("collapsed"), status.count("poor"), status.count("ok")) == (
        22,
        2,
        12,
    )  # 24 of 36 failed
    assert S.paper_psnr("tiny_nerf", {"seed": 5680, "lr": 0.0005, "num_freqs": 12}) == 26.1979
    assert S.paper_psnr("tiny_nerf", {"seed": 1, "lr": 0.0005, "num_freqs": 12}) is None
    assert len(S.make_spec(_tiny_nerf(), S.paper_grid_texts()).points()) == 36


def _tiny_nerf() -> type[Representation]:
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    return TinyNeRFMap


def test_rate_distortion_presets_match_plugin_params() -> None:
    from repbench.core.registry import load_registry

    registry = load_registry()
    for name in registry.names():
        grid = S.rate_distortion_grid(registry.get(name))
        if grid is not None:
            S.make_spec(registry.get(name), {k: [S.format_value(v) for v in vs] for k, vs in grid.items()})


def test_run_status_from_build_info_and_baselines() -> None:
    base = {"background": 3.0, "mean": 8.0}
    assert S.run_status({"status": "failed"}, base) == "failed"
    assert S.run_status({"status": "ok", "psnr": 20.0}, base) == "ok"
    assert S.run_status({"status": "ok", "psnr": 3.01}, base) == "collapsed"
    assert S.run_status({"status": "ok", "psnr": 20.0, "collapsed": True}, base) == "collapsed"
    assert (
        S.run_status({"status": "ok", "psnr": 20.0, "build_info": {"status": "diverged"}}, base) == "diverged"
    )
    assert S.run_status({"status": "ok", "build_info": {"final_loss": float("nan")}}, base) == "diverged"


def test_tables_from_rows() -> None:
    info = {
        "plugin": "tiny_nerf",
        "factors": {"seed": [2057, 5680], "lr": [0.0005], "num_freqs": [9, 12]},
        "baselines": {"background": 3.0},
    }
    rows = [
        {
            "run_id": f"s{s}L{L}",
            "status": "ok",
            "factors": {"seed": s, "lr": 0.0005, "num_freqs": L},
            "psnr": p,
            "build_info": {"final_loss": 0.01},
            "build_s": 1.0,
        }
        for s, L, p in [(2057, 9, 26.0), (5680, 9, 25.0), (2057, 12, 3.0), (5680, 12, 24.0)]
    ]
    t1 = R.table1(rows, info)
    assert [r["status"] for r in t1] == ["ok", "collapsed", "ok", "ok"]  # sorted by seed, then L
    assert [r["paper_psnr"] for r in t1] == [26.0206, 2.6257, 25.6864, 26.1979]
    assert all(r["final_loss"] == 0.01 for r in t1)
    t2 = {g["num_freqs"]: g for g in R.table2(t1, info)}
    assert t2[9]["psnr_mean"] == pytest.approx(25.5) and t2[9]["psnr_std"] == pytest.approx(0.7071, abs=1e-4)
    assert (t2[12]["collapsed"], t2[12]["psnr_n"], t2[12]["psnr_mean"]) == (1, 1, 24.0)
    assert (t2[9]["paper_psnr_n"], t2[12]["paper_failed"]) == (2, 1)
    assert "25.5000 ± 0.7071 (n=2)" in R.table2_markdown(list(t2.values()), ["lr", "num_freqs"])


# ----------------------------------------------------------------------------- runs
def _check_tables(folder: Path) -> None:
    info = S.SweepFolder(folder).read_info()
    t1 = R.table1(S.SweepFolder(folder).read_rows(), info)
    status = {r["run_id"]: r["status"] for r in t1}
    assert status == {
        "b=1__seed=1": "collapsed",
        "b=2__seed=1": "collapsed",
        "b=1__seed=2": "ok",
        "b=2__seed=2": "failed",
    }
    ok = next(r for r in t1 if r["status"] == "ok")
    assert ok["psnr"] is not None and ok["build_s"] is not None and ok["size_bytes"] > 0
    raw = next(r for r in S.SweepFolder(folder).read_rows() if r["run_id"] == ok["run_id"])
    # the harness adds build_info where the representation defines build_info()
    assert ok["final_loss"] == (pytest.approx(0.1) if "build_info" in raw else None)
    t2 = {g["b"]: g for g in R.table2(t1, info)}
    assert (t2[1]["runs"], t2[1]["ok"], t2[1]["collapsed"], t2[1]["psnr_n"]) == (2, 1, 1, 1)
    assert t2[1]["psnr_mean"] == pytest.approx(ok["psnr"]) and t2[1]["psnr_std"] is None
    assert (t2[2]["collapsed"], t2[2]["failed"], t2[2]["psnr_mean"]) == (1, 1, None)
    for name in ("table1.csv", "table1.md", "table2.csv", "table2.md"):
        assert (folder / name).stat().st_size > 0
    assert "crashed" in (folder / "table1.md").read_text()


def test_local_sweep_crash_resume_and_extend(capture_dir: Path, tmp_path: Path, log: Path) -> None:
    out = tmp_path / "sweep"
    s = spec(crash_on="2:2")
    res = S.run_sweep(s, capture_dir, out, OPTIONS, workers=2)
    assert sorted(res.ran) == sorted(S.run_id(p) for p in s.points()) and res.skipped == []
    assert builds(log) == ["1:1", "1:2", "2:1", "2:2"]  # the crash did not stop the others
    _check_tables(out)
    assert (out / "runs" / "b=1__seed=2" / "maps" / "grid_toy.json").is_file()

    log.unlink()
    again = S.run_sweep(s, capture_dir, out, OPTIONS, workers=2)
    assert again.ran == [] and len(again.skipped) == 4 and builds(log) == []

    bigger = S.make_spec(GridToy, {"seed": ["1", "2"], "b": ["1", "2", "3"]}, {"crash_on": "2:2"})
    res = S.run_sweep(bigger, capture_dir, out, OPTIONS, workers=2, retry_failed=True)
    assert builds(log) == ["1:3", "2:2", "2:3"]  # only what is missing, and the retried failure
    assert S.SweepFolder(out).read_info()["factors"]["b"] == [1, 2, 3]

    paths = R.write_sweep_report(out)
    assert paths["heatmap"].stat().st_size > 0 and "Table 2" in paths["report"].read_text()


def test_changed_setting_is_refused(capture_dir: Path, tmp_path: Path, log: Path) -> None:
    out = tmp_path / "sweep"
    S.run_sweep(spec({"b": ["1"]}), capture_dir, out, OPTIONS, workers=1)
    with pytest.raises(InputError, match=r"other settings.*fixed\.crash_on: '' -> '9:9'"):
        S.run_sweep(spec({"b": ["1"]}, crash_on="9:9"), capture_dir, out, OPTIONS)
    assert builds(log) == ["0:1"]


def test_interrupt_keeps_finished_runs_and_names_the_rest(
    capture_dir: Path, tmp_path: Path, log: Path
) -> None:
    out = tmp_path / "sweep"
    s = spec({"b": ["1", "2", "3"]})

    def interrupt(kind: str, data: dict[str, Any]) -> None:
        if kind == "row":
            raise KeyboardInterrupt

    with pytest.raises(S.SweepInterrupted) as err:
        S.run_sweep(s, capture_dir, out, OPTIONS, workers=1, on_event=interrupt)
    assert err.value.left == ["b=2", "b=3"]
    assert S.SweepFolder(out).finished_ids() == {"b=1"}
    log.unlink()
    res = S.run_sweep(s, capture_dir, out, OPTIONS, workers=1)
    assert sorted(res.ran) == err.value.left and builds(log) == ["0:2", "0:3"]


@pytest.mark.slow
def test_ray_sweep(capture_dir: Path, tmp_path: Path, log: Path) -> None:
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'repbench[ray]')")
    assert not ray.is_initialized()
    out = tmp_path / "sweep"
    res = S.run_sweep(spec(crash_on="2:2"), capture_dir, out, OPTIONS, executor="ray", workers=2)
    assert len(res.ran) == 4 and builds(log) == ["1:1", "1:2", "2:1", "2:2"]
    assert not ray.is_initialized()  # the local instance it started is shut down
    _check_tables(out)


def test_ray_missing_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real = builtins.__import__

    def no_ray(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(InputError, match=r"pip install 'repbench\[ray\]'"):
        S.import_ray()


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch) -> Any:
    from repbench.core import registry as reg
    from repbench.core.cli import main

    registry = Registry()
    registry.add(GridToy)
    monkeypatch.setattr(reg, "load_registry", lambda *a, **k: registry)

    def invoke(*args: str) -> Any:
        return CliRunner().invoke(main, ["sweep", *args])

    return invoke


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--grid", "b"], "no '='"),
        (["--grid", "b="], "no values"),
        (["--grid", "=1"], "name before '=' is empty"),
        (["--grid", "b=1", "--grid", "b=2"], "b: factor given twice"),
        (["--grid", "nope=1,2"], "unknown parameter 'grid_toy.nope'"),
        (["--grid", "b=1", "--set", "nope=1"], "unknown parameter 'grid_toy.nope'"),
        ([], "no --grid factors"),
    ],
)
def test_cli_bad_grid_exits_2(cli: Any, args: list[str], message: str, tmp_path: Path) -> None:
    res = cli("grid_toy", *args, "--captures", str(tmp_path))
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_cli_unknown_plugin_and_paper_misuse(cli: Any) -> None:
    res = cli("nope", "--grid", "b=1")
    assert res.exit_code == 2 and "unknown plugin 'nope'; available: grid_toy" in res.output
    res = cli("grid_toy", "--paper")
    assert res.exit_code == 2 and "needs PLUGIN tiny_nerf" in res.output


def test_cli_runs_and_prints_json(cli: Any, capture_dir: Path, tmp_path: Path, log: Path) -> None:
    out = tmp_path / "sweep"
    res = cli(
        "grid_toy",
        "--grid",
        "b=1,2",
        "--set",
        "seed=2",
        "--captures",
        str(capture_dir),
        "--out",
        str(out),
        "--workers",
        "2",
        "--json",
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert [r["status"] for r in doc["table1"]] == ["ok", "ok"]
    assert [g["b"] for g in doc["table2"]] == [1, 2]
    assert (out / "report.md").is_file() and (out / "heatmap.png").is_file()


def test_cli_rate_distortion_uses_the_class_preset(
    cli: Any, capture_dir: Path, tmp_path: Path, log: Path
) -> None:
    out = tmp_path / "rd"
    res = cli(
        "--rate-distortion", "--captures", str(capture_dir), "--out", str(out), "--set", "grid_toy.seed=2"
    )
    assert res.exit_code == 0, res.output
    assert builds(log) == ["2:1", "2:3"]
    assert (out / "rate_distortion.png").stat().st_size > 0
    assert "| grid_toy | b | 3 |" in (out / "rate_distortion.md").read_text()
    assert (out / "grid_toy" / "table1.csv").is_file()
