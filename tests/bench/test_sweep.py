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

from repbench.bench import sweep_folder as F
from repbench.bench.harness.job import MeasureOptions
from repbench.bench.report import paper
from repbench.bench.report import sweep_report as R
from repbench.bench.sweeps import executors
from repbench.bench.sweeps import grid as S
from repbench.core.atomic import atomic_path
from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError, ParamError
from repbench.core.params import RepParams, param
from repbench.core.registry import Registry
from repbench.core.representation import RateDistortion, Representation, check_points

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
    rate_distortion = RateDistortion("b", (1, 3))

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
    from repbench.core.analytic import analytic_captures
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
    assert len(paper.PAPER_PSNR) == 36
    status = [paper.paper_status(v) for v in paper.PAPER_PSNR.values()]
    assert (status.count("collapsed"), status.count("poor"), status.count("ok")) == (
        22,
        2,
        12,
    )  # 24 of 36 failed
    assert paper.paper_psnr("tiny_nerf", {"seed": 5680, "lr": 0.0005, "num_freqs": 12}) == 26.1979
    assert paper.paper_psnr("tiny_nerf", {"seed": 1, "lr": 0.0005, "num_freqs": 12}) is None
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
            S.make_spec(registry.get(name), {k: [F.format_value(v) for v in vs] for k, vs in grid.items()})


def test_run_status_from_build_info_and_baselines() -> None:
    base = {"background": 3.0, "mean": 8.0}
    assert F.run_status({"status": "failed"}, base) == "failed"
    assert F.run_status({"status": "ok", "psnr": 20.0}, base) == "ok"
    assert F.run_status({"status": "ok", "psnr": 3.01}, base) == "collapsed"
    assert F.run_status({"status": "ok", "psnr": 20.0, "collapsed": True}, base) == "collapsed"
    assert (
        F.run_status({"status": "ok", "psnr": 20.0, "build_info": {"status": "diverged"}}, base) == "diverged"
    )
    assert F.run_status({"status": "ok", "build_info": {"final_loss": float("nan")}}, base) == "diverged"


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
    info = F.SweepFolder(folder).read_info()
    t1 = R.table1(F.SweepFolder(folder).read_rows(), info)
    status = {r["run_id"]: r["status"] for r in t1}
    assert status == {
        "b=1__seed=1": "collapsed",
        "b=2__seed=1": "collapsed",
        "b=1__seed=2": "ok",
        "b=2__seed=2": "failed",
    }
    ok = next(r for r in t1 if r["status"] == "ok")
    assert ok["psnr"] is not None and ok["build_s"] is not None and ok["size_bytes"] > 0
    raw = next(r for r in F.SweepFolder(folder).read_rows() if r["run_id"] == ok["run_id"])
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
    assert F.SweepFolder(out).read_info()["factors"]["b"] == [1, 2, 3]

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
    assert F.SweepFolder(out).finished_ids() == {"b=1"}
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
        executors.import_ray()


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch) -> Any:
    from repbench.cli.main import main
    from repbench.core import registry as reg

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
    md = (out / "rate_distortion.md").read_text()
    assert "| grid_toy | b | 3 |" in md
    assert "| chamfer_l1 | fscore | iou | query_rate | build_s | status |" in md  # every measured metric
    assert (out / "grid_toy" / "table1.csv").is_file()


# ----------------------------------------------------------------------------- issue 10: locks, --out, limits
def test_a_second_sweep_into_a_running_folder_is_refused(
    capture_dir: Path, tmp_path: Path, log: Path
) -> None:
    """Two identical sweeps at once: the second stops with a message, each run is built once."""
    import threading

    out = tmp_path / "sweep"
    s = spec({"b": ["1", "2"]})
    inside, release = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def hold(kind: str, data: dict[str, Any]) -> None:
        if kind == "start":  # the first sweep holds the folder's lock here
            inside.set()
            release.wait(30)

    def first() -> None:
        try:
            S.run_sweep(s, capture_dir, out, OPTIONS, workers=1, on_event=hold)
        except BaseException as exc:  # reported by the assertion below
            errors.append(exc)

    t = threading.Thread(target=first)
    t.start()
    try:
        assert inside.wait(30)
        with pytest.raises(InputError, match=f"another sweep is running in {out}"):
            S.run_sweep(s, capture_dir, out, OPTIONS, workers=1)
    finally:
        release.set()
        t.join(60)
    assert not errors and builds(log) == ["0:1", "0:2"]
    # once the first has finished the folder is free: the same sweep resumes (nothing to do)
    assert S.run_sweep(s, capture_dir, out, OPTIONS, workers=1).skipped == ["b=1", "b=2"]


def test_the_lock_holds_across_processes(capture_dir: Path, tmp_path: Path, log: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "sweep"
    out.mkdir()
    code = (
        "import sys; from filelock import FileLock; "
        f"lock = FileLock({str(out / F.LOCK_FILE)!r}); lock.acquire(); print('held', flush=True); sys.stdin.read()"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match="another sweep is running in"):
            S.run_sweep(spec({"b": ["1"]}), capture_dir, out, OPTIONS, workers=1)
        assert builds(log) == []
    finally:
        holder.communicate("", timeout=30)
    S.run_sweep(spec({"b": ["1"]}), capture_dir, out, OPTIONS, workers=1)  # its holder is gone
    assert builds(log) == ["0:1"]


def test_cli_out_under_a_file_exits_2_naming_it(cli: Any, capture_dir: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out, what in ((blocker / "sub", f"lies under {blocker}, which is a file"), (blocker, "is a file")):
        res = cli("grid_toy", "--grid", "b=1", "--captures", str(capture_dir), "--out", str(out))
        assert res.exit_code == 2, res.output
        assert what in res.output and "Traceback" not in res.output
        res = cli("--rate-distortion", "--captures", str(capture_dir), "--out", str(out))
        assert res.exit_code == 2 and what in res.output, res.output
    assert blocker.read_text() == "x"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0", "-5"])
def test_cli_timeout_must_be_finite_and_positive(cli: Any, capture_dir: Path, value: str) -> None:
    res = cli("grid_toy", "--grid", "b=1", "--captures", str(capture_dir), "--timeout", value)
    assert res.exit_code == 2, res.output
    assert "--timeout" in res.output and "must be a finite number of seconds > 0" in res.output


@pytest.fixture
def limit_aware_harness(monkeypatch: pytest.MonkeyPatch) -> list[int | None]:
    """A run_plugin that takes memory_limit_bytes (as the harness's will) and records it."""
    from repbench.bench.harness import parent as harness

    real = harness.run_plugin
    seen: list[int | None] = []

    def run_plugin(
        job: Any,
        captures_dir: Path,
        run_dir: Path,
        options: Any,
        progress: Any = None,
        memory_limit_bytes: int | None = None,
    ) -> dict[str, Any]:
        seen.append(memory_limit_bytes)
        return real(job, captures_dir, run_dir, options, progress)

    monkeypatch.setattr(harness, "run_plugin", run_plugin)
    return seen


def test_cli_memory_limit_reaches_every_run(
    cli: Any, capture_dir: Path, tmp_path: Path, log: Path, limit_aware_harness: list[int | None]
) -> None:
    out = tmp_path / "sweep"
    args = [
        "grid_toy",
        "--grid",
        "b=1,2",
        "--captures",
        str(capture_dir),
        "--out",
        str(out),
        "--workers",
        "1",
    ]
    res = cli(*args, "--memory-limit", "512MiB")
    assert res.exit_code == 0, res.output
    assert limit_aware_harness == [512 * 2**20] * 2
    assert F.SweepFolder(out).read_info()["memory_limit_bytes"] == 512 * 2**20
    # not part of the config key (like the time limit): another limit resumes the same folder
    res = cli(*args, "--memory-limit", "1G")
    assert res.exit_code == 0 and "2 already finished (skipped)" in res.output, res.output
    assert builds(log) == ["0:1", "0:2"] and len(limit_aware_harness) == 2


def test_without_memory_limit_the_harness_default_applies(
    cli: Any, capture_dir: Path, tmp_path: Path, log: Path, limit_aware_harness: list[int | None]
) -> None:
    from repbench.bench.harness import parent as harness

    out = tmp_path / "s"
    res = cli("grid_toy", "--grid", "b=1", "--captures", str(capture_dir), "--out", str(out))
    assert res.exit_code == 0, res.output
    # the same default as `repbench run`: a share of this machine's RAM, not "no limit"
    default = harness.default_memory_limit_bytes()
    assert default is not None and limit_aware_harness == [default]
    assert F.SweepFolder(out).read_info()["memory_limit_bytes"] == default


def test_the_memory_limit_reaches_every_local_run(
    capture_dir: Path, tmp_path: Path, log: Path, limit_aware_harness: list[int | None]
) -> None:
    S.run_sweep(
        spec({"b": ["1", "2"]}), capture_dir, tmp_path / "s", OPTIONS, workers=2, memory_limit_bytes=2**30
    )
    assert limit_aware_harness == [2**30, 2**30]


# ----------------------------------------------------------------------------- issue 12: columns fit the map
def _classical_rows(psnr: float = 20.0) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    info = {"plugin": "voxel_carving", "factors": {"resolution": [32, 64]}, "baselines": {"background": 3.0}}
    rows = [
        {
            "run_id": f"resolution={r}",
            "status": "ok",
            "factors": {"resolution": r},
            "psnr": psnr,
            "chamfer_l1": 0.01,
            "fscore": 0.75,
            "iou": 0.5,
            "query_rate": 2.0e6,
            "size_bytes": 1000 * r,
            "build_s": 1.0,
        }
        for r in (32, 64)
    ]
    return rows, info


def test_a_map_without_training_health_gets_no_health_columns_and_every_metric() -> None:
    rows, info = _classical_rows()
    assert not R.has_health(rows)
    t1 = R.table1(rows, info)
    assert "final_loss" not in t1[0] and (t1[0]["fscore"], t1[0]["iou"], t1[0]["query_rate"]) == (
        0.75,
        0.5,
        2.0e6,
    )
    t2 = R.table2(t1, info)
    assert "collapsed" not in t2[0] and "diverged" not in t2[0] and "final_loss_mean" not in t2[0]
    assert (t2[0]["fscore_mean"], t2[0]["iou_mean"], t2[0]["query_rate_mean"]) == (0.75, 0.5, 2.0e6)
    header = R.table2_markdown(t2, ["resolution"]).splitlines()[0]
    assert header == (
        "| resolution | runs | ok | failed | psnr | ssim | lpips | build_s | chamfer_l1 | fscore | iou | query_rate |"
    )
    assert "final_loss" not in R.table1_markdown(t1).splitlines()[0]
    assert "fscore | iou | query_rate" in R.table1_markdown(t1).splitlines()[0]
    _, _, means, notes = R.heatmap_grid(t1, info) or ([], [], [], [])
    assert notes == [["1/1 ok", "1/1 ok"]] and means == [[20.0, 20.0]]
    _, _, means, _ = R.heatmap_grid(t1, info, "fscore") or ([], [], [], [])
    assert means == [[0.75, 0.75]]


def test_a_map_with_training_health_keeps_its_columns() -> None:
    rows, info = _classical_rows()
    for r in rows:
        r["build_info"] = {"final_loss": 0.01}
    assert R.has_health(rows)
    t1 = R.table1(rows, info)
    t2 = R.table2(t1, info)
    assert t1[0]["final_loss"] == 0.01 and t2[0]["collapsed"] == 0 and t2[0]["final_loss_mean"] == 0.01
    assert "| collapsed | diverged | failed |" in R.table2_markdown(t2, ["resolution"])
    assert R.heatmap_grid(t1, info)[3] == [["0/1 coll.", "0/1 coll."]]  # type: ignore[index]


def test_a_collapse_is_shown_even_without_reported_health() -> None:
    rows, info = _classical_rows(psnr=3.01)  # within 0.05 dB of the background baseline
    t1 = R.table1(rows, info)
    assert [r["status"] for r in t1] == ["collapsed", "collapsed"] and "final_loss" in t1[0]
    assert R.table2(t1, info)[0]["collapsed"] == 1


def test_heatmap_of_a_map_that_renders_nothing_shows_its_fscore(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rows, info = _classical_rows()
    for r in rows:
        del r["psnr"]
    titles: list[str] = []
    real = R.save_figure

    def keep(fig: Any, path: Path) -> Path:
        titles.extend(ax.get_title() for ax in fig.axes if ax.get_title())
        return real(fig, path)

    monkeypatch.setattr(R, "save_figure", keep)
    assert R.figure_heatmap(R.table1(rows, info), info, tmp_path / "h.png") is not None
    assert titles == ["F-score, mean of ok runs: ours"]
