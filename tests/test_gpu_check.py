"""scripts/gpu_check.py on a CPU: it refuses (exit 2, nothing written) rather than pass, and its
summaries read what the neural benchmark and the sweep write."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "gpu_check.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_without_cuda_it_fails_clearly_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = os.environ | {"CUDA_VISIBLE_DEVICES": ""}  # no device, even on a machine with one
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out)], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert "no CUDA device" in proc.stderr
    assert not out.exists()


def test_neural_summary_reads_the_benchmark_json() -> None:
    runs = {
        "hash_nerf": {
            "time_to_26db_s": 4.5,
            "time_to_30db_s": None,
            "final_test_psnr": 29.1,
            "train_seconds": 60.0,
            "status": "ok",
            "curve": [{"step": 10, "psnr": 20.0}, {"step": 900, "psnr": 29.1}],
        }
    }
    got = _module().neural_summary({"runs": runs})
    assert got == {
        "hash_nerf": {
            "time_to_26db_s": 4.5,
            "time_to_30db_s": None,
            "final_test_psnr": 29.1,
            "train_seconds": 60.0,
            "steps": 900,
            "status": "ok",
        }
    }


def test_grid_summary_counts_the_finished_runs(tmp_path: Path) -> None:
    (tmp_path / "runs").mkdir()
    for i, psnr in enumerate((24.0, 25.5)):
        row = {"run_id": f"lr=0.005__num_freqs=6__seed={i}", "status": "ok", "psnr": psnr, "build_s": 3.0}
        (tmp_path / "runs" / f"{row['run_id']}.json").write_text(json.dumps(row))
    got = _module().grid_summary(tmp_path)
    assert got["planned"] == 36 and got["finished"] == 2
    assert [r["psnr"] for r in got["runs"]] == [24.0, 25.5]


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child is POSIX")
def test_a_step_past_its_limit_gets_ctrl_c_and_is_marked(tmp_path: Path) -> None:
    code = "import time\ntry:\n    time.sleep(30)\nexcept KeyboardInterrupt:\n    raise SystemExit(7)\n"
    step = _module().run_step([sys.executable, "-c", code], 1.0, tmp_path / "log")
    assert step["timed_out"] is True
    assert step["rc"] == 7  # the child saw Ctrl-C (a sweep keeps its finished runs on it)
    assert step["seconds"] < 20
