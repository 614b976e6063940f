"""`repbench run` and `report` exit codes: bad options, bad folders, CUDA, a full disk, Ctrl-C."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import _harness_plugins as hp
import pytest
from click.testing import CliRunner

from repbench.bench import run as bench_run
from repbench.bench.harness import parent as harness
from repbench.cli import options
from repbench.cli.main import main
from repbench.core import registry as core_registry
from repbench.core.analytic import analytic_captures
from repbench.core.errors import EXIT_BAD_INPUT, EXIT_PLUGIN_FAILED, ParamError
from repbench.core.registry import Registry, load_registry
from repbench.datasets.formats import save_captures

FAST = ("--plugin", "ball_map")


@pytest.fixture(scope="module")
def captures_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=12, width=32, height=32), folder)
    return folder


@pytest.fixture
def registry(monkeypatch: pytest.MonkeyPatch) -> Registry:
    reg = load_registry(extra_plugins=[hp, hp.EXTRA], entry_points=False)
    monkeypatch.setattr(core_registry, "load_registry", lambda: reg)
    return reg


@pytest.fixture
def no_children(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if any plugin child would start."""

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a child process was started")

    monkeypatch.setattr(harness, "run_plugin", refuse)


def _run(*args: str) -> Any:
    return CliRunner().invoke(main, ["run", *args], catch_exceptions=False)


def test_out_under_an_existing_file_is_bad_input(
    registry: Registry, captures_dir: Path, tmp_path: Path, no_children: None
) -> None:
    blocker = tmp_path / "notes.txt"
    blocker.write_text("x")
    res = _run("--captures", str(captures_dir), *FAST, "--out", str(blocker / "run"))
    assert res.exit_code == EXIT_BAD_INPUT
    assert f"{blocker} is a file, not a folder" in res.stderr
    res = _run("--captures", str(captures_dir), *FAST, "--out", str(blocker))
    assert res.exit_code == EXIT_BAD_INPUT and f"{blocker} exists and is a file" in res.stderr
    assert blocker.read_text() == "x"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0", "-1"])
def test_timeout_must_be_finite_and_positive(
    registry: Registry, captures_dir: Path, tmp_path: Path, no_children: None, value: str
) -> None:
    res = _run("--captures", str(captures_dir), *FAST, "--timeout", value, "--out", str(tmp_path / "r"))
    assert res.exit_code == EXIT_BAD_INPUT
    assert "--timeout" in res.stderr and "finite number of seconds > 0" in res.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1048576", 2**20),
        ("2e9", 2 * 10**9),
        ("8G", 8 * 1024**3),
        ("512M", 512 * 1024**2),
        ("1.5GiB", 3 * 1024**3 // 2),
        ("4096k", 4 * 2**20),
        ("512MiB", 512 * 2**20),
        ("1.5 GB", 3 * 2**30 // 2),
    ],
)
def test_memory_sizes(text: str, expected: int) -> None:
    assert options.parse_memory_size(text) == expected


@pytest.mark.parametrize("value", ["lots", "0", "-5G", "nanG", "8X", "8 parsecs", "1000", ""])
def test_bad_memory_limit_is_bad_input(
    registry: Registry, captures_dir: Path, no_children: None, value: str
) -> None:
    res = _run("--captures", str(captures_dir), *FAST, "--memory-limit", value)
    assert res.exit_code == EXIT_BAD_INPUT and "--memory-limit" in res.stderr


def test_help_shows_the_memory_limit_default() -> None:
    res = CliRunner().invoke(main, ["run", "--help"], terminal_width=200)
    assert res.exit_code == 0
    assert "--memory-limit SIZE" in res.stdout
    limit = harness.default_memory_limit_bytes()
    assert limit is not None
    assert f"[default: 75% of RAM, {limit / 1024**3:.1f}G here]" in " ".join(res.stdout.split())


def test_memory_limit_reaches_the_harness(
    registry: Registry, captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen = []

    def fake(job: Any, captures: Path, run_dir: Path, options: Any, progress: Any, **kw: Any) -> dict:
        seen.append(kw["memory_limit_bytes"])
        return {"name": job.name, "status": "ok", "error": None, "params": job.params}

    monkeypatch.setattr(harness, "run_plugin", fake)
    monkeypatch.setattr("repbench.bench.report.run_report.write_report", lambda root: {})
    assert (
        _run(
            "--captures", str(captures_dir), *FAST, "--memory-limit", "2G", "--out", str(tmp_path / "a")
        ).exit_code
        == 0
    )
    assert _run("--captures", str(captures_dir), *FAST, "--out", str(tmp_path / "b")).exit_code == 0
    assert seen == [2 * 1024**3, harness.default_memory_limit_bytes()]
    assert json.loads((tmp_path / "a" / "run.json").read_text())["memory_limit_bytes"] == 2 * 1024**3


@pytest.mark.parametrize("device", ["cuda", "cuda:1", "CUDA:0"])
def test_cuda_without_cuda_is_bad_input_before_any_child(
    registry: Registry,
    captures_dir: Path,
    tmp_path: Path,
    no_children: None,
    monkeypatch: pytest.MonkeyPatch,
    device: str,
) -> None:
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    res = _run(
        "--captures", str(captures_dir), "--plugin", "device_map", "--set", f"device_map.device={device}",
        "--out", str(tmp_path / "r"),
    )  # fmt: skip
    assert res.exit_code == EXIT_BAD_INPUT
    assert f"device_map.device={device}: CUDA is not available" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "r").exists()


def test_cuda_check_passes_cpu_and_an_available_device(monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    cpu = hp.DeviceMap.Params(device="cpu")
    gpu = hp.DeviceMap.Params(device="cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    bench_run.check_cuda_devices({"device_map": cpu, "ball_map": hp.BallMap.Params()})
    with pytest.raises(ParamError, match=r"device_map\.device=cuda: CUDA is not available"):
        bench_run.check_cuda_devices({"device_map": gpu})
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    bench_run.check_cuda_devices({"device_map": gpu})


def _fake_run_folder(root: Path, result: str) -> Path:
    (root / "results").mkdir(parents=True)
    (root / "run.json").write_text("{}")
    bad = root / "results" / "ball_map.json"
    bad.write_text(result)
    return bad


@pytest.mark.parametrize("result", ["[1, 2]", '"text"', "3", "null"])
def test_report_of_a_result_file_that_is_not_an_object(tmp_path: Path, result: str) -> None:
    bad = _fake_run_folder(tmp_path / "run", result)
    res = CliRunner().invoke(main, ["report", str(tmp_path / "run")], catch_exceptions=False)
    assert res.exit_code == EXIT_BAD_INPUT
    assert f"{bad}: not a result file (expected a JSON object" in res.stderr


def test_a_report_that_cannot_be_written_keeps_the_rows(
    registry: Registry, captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full_disk(root: Path) -> None:
        raise OSError(28, "No space left on device", str(root / "report.html"))

    monkeypatch.setattr("repbench.bench.report.run_report.write_report", full_disk)
    out = tmp_path / "r"
    res = _run("--captures", str(captures_dir), *FAST, "--out", str(out), "--json")
    assert res.exit_code == EXIT_PLUGIN_FAILED
    assert (
        f"error: the report was not written (No space left on device ({out / 'report.html'})); "
        f"the rows are in {out}"
    ) in res.stderr
    assert "Traceback" not in res.stderr
    assert json.loads(res.stdout)["results"][0]["status"] == "ok"
    assert json.loads((out / "results" / "ball_map.json").read_text())["status"] == "ok"


def test_interrupted_run_exits_130_and_marks_the_run(
    registry: Registry, captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = harness.run_plugin

    def ctrl_c_on_the_second(job: Any, *args: Any, **kwargs: Any) -> dict:
        if job.name != "ball_map":
            raise KeyboardInterrupt
        return real(job, *args, **kwargs)

    monkeypatch.setattr(harness, "run_plugin", ctrl_c_on_the_second)
    out = tmp_path / "r"
    # one at a time: ball_map finishes before the Ctrl-C (two at once would stop it too)
    args = ("--plugin", "raise_map", "--workers", "1", "--out", str(out))
    res = _run("--captures", str(captures_dir), *FAST, *args)
    assert res.exit_code == 130
    assert f"interrupted: the finished rows are in {out}" in res.stderr
    info = json.loads((out / "run.json").read_text())
    assert info["interrupted"] is True
    assert sorted(p.name for p in (out / "results").iterdir()) == ["ball_map.json"]
    assert (out / "report.md").is_file()
    assert [p for p in out.rglob(".*")] == []  # rewritten atomically: no temp file left


def test_a_finished_run_is_not_marked_interrupted(
    registry: Registry, captures_dir: Path, tmp_path: Path
) -> None:
    res = _run("--captures", str(captures_dir), *FAST, "--out", str(tmp_path / "r"))
    assert res.exit_code == 0, res.stderr
    assert json.loads((tmp_path / "r" / "run.json").read_text())["interrupted"] is False


def test_interrupted_before_the_run_folder_exits_130_and_leaves_nothing(
    registry: Registry, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_children: None
) -> None:
    def ctrl_c(captures: Any, obj: Any) -> Path:
        raise KeyboardInterrupt  # while the default capture is being rendered

    monkeypatch.setattr(options, "resolve_captures", ctrl_c)
    res = _run(*FAST, "--out", str(tmp_path / "r"))
    assert res.exit_code == 130
    assert res.stderr.strip() == "interrupted"
    assert not (tmp_path / "r").exists()


def test_report_command_on_a_full_disk_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "run.json").write_text("{}")

    def full_disk(root: Path) -> None:
        raise OSError(28, "No space left on device", str(root / "report.md"))

    monkeypatch.setattr("repbench.bench.report.run_report.write_report", full_disk)
    res = CliRunner().invoke(main, ["report", str(tmp_path / "run")], catch_exceptions=False)
    assert res.exit_code == EXIT_PLUGIN_FAILED
    assert (
        res.stderr
        == f"error: the report was not written (No space left on device ({tmp_path / 'run' / 'report.md'}))\n"
    )
