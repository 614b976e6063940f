"""The GPU check: on one CUDA machine, in under 8 minutes, what the CPU runs cannot measure.

    bash scripts/gpu_check.sh [OUT]        # sets up the venv, then runs this; OUT default .benchmarks/gpu_check
    .venv/bin/python scripts/gpu_check.py --out OUT [--budget 470]

Steps, each under its own share of the budget (seconds of wall clock):

1. the device: torch's CUDA device name, capability and version, `nvidia-smi`'s driver, and
   whether gsplat's CUDA rasterizer imports;
2. the gpu-marked tests (`pytest -m gpu`), up to 100 s;
3. neural training to 26 and 30 dB held out (`benchmarks/neural_training.py`: hash_nerf and
   gaussian_splats 60 s each, tiny_nerf 90 s, on the default 106-view capture; device "auto"
   is CUDA there and gaussian_splats' backend "auto" is gsplat), up to 330 s;
4. the paper's 36-run tiny_nerf grid at its full 5000 steps (`repbench sweep tiny_nerf --paper`)
   in whatever time is left: the sweep is stopped with Ctrl-C (it keeps every finished run) at
   the deadline, and the JSON says how many of the 36 finished; the rest is a stated subset.

Writes OUT/gpu_check.json atomically (one object: "device", "steps" with each step's command,
return code and seconds, "neural" with seconds to 26/30 dB per plugin, "grid" with the finished
runs' PSNR). Without a CUDA device it exits 2 at once with "no CUDA device" and writes
nothing: the numbers it exists to produce cannot come from a CPU.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PAPER_RUNS = 36  # seed {3} x lr {3} x L {4}: the paper's grid (`repbench sweep --paper`)
TEST_LIMIT_S = 100.0
NEURAL_LIMIT_S = 330.0
NEURAL_SECONDS = {"hash_nerf": 60, "gaussian_splats": 60, "tiny_nerf": 90}
MARGIN_S = 15.0  # writing the JSON and stopping the sweep cleanly


class NoCuda(RuntimeError):
    """No CUDA device is visible to torch."""


def device_info() -> dict[str, Any]:
    """The CUDA device torch sees (name, capability, CUDA version, driver, gsplat), or NoCuda."""
    import torch

    if not torch.cuda.is_available():
        raise NoCuda(
            "no CUDA device: torch.cuda.is_available() is False "
            f"(torch {torch.__version__}, CUDA build {torch.version.cuda}); "
            "this check measures the GPU paths and has nothing to measure on a CPU"
        )
    info: dict[str, Any] = {
        "name": torch.cuda.get_device_name(0),
        "capability": list(torch.cuda.get_device_capability(0)),
        "cuda": torch.version.cuda,
        "torch": torch.__version__,
        "memory_bytes": torch.cuda.get_device_properties(0).total_memory,
    }
    try:
        smi = subprocess.run(
            ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=20,
        )
        info["driver"] = smi.stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        info["driver"] = None
    try:
        import gsplat

        info["gsplat"] = getattr(gsplat, "__version__", "importable")
    except Exception as exc:  # an absent or broken install: say which
        info["gsplat"] = f"not usable: {type(exc).__name__}: {exc}"
    return info


def run_step(cmd: Sequence[str], limit_s: float, log: Path) -> dict[str, Any]:
    """Run `cmd` (output to `log`) for at most `limit_s` seconds; Ctrl-C at the limit, so that a
    sweep keeps its finished runs, then a kill 20 s later. Returns command, rc, seconds."""
    t0 = time.monotonic()
    with log.open("wb") as out:
        proc = subprocess.Popen(list(cmd), cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        timed_out = False
        try:
            proc.wait(timeout=max(1.0, limit_s))
        except subprocess.TimeoutExpired:
            timed_out = True
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return {
        "command": " ".join(cmd),
        "rc": proc.returncode,
        "seconds": round(time.monotonic() - t0, 1),
        "timed_out": timed_out,
        "log": log.name,
    }


def neural_summary(results: Mapping[str, Any]) -> dict[str, Any]:
    """Per plugin, from benchmarks/neural_training.py's JSON: seconds (wall and CPU) to 26 and
    30 dB (None: not reached in the budget), the final held-out PSNR and the steps."""
    out: dict[str, Any] = {}
    for name, run in results.get("runs", {}).items():
        out[name] = {
            "time_to_26db_s": run.get("time_to_26db_s"),
            "time_to_30db_s": run.get("time_to_30db_s"),
            "final_test_psnr": run.get("final_test_psnr"),
            "train_seconds": run.get("train_seconds"),
            "steps": run["curve"][-1]["step"] if run.get("curve") else None,
            "status": run.get("status"),
        }
    return out


def grid_summary(sweep_dir: Path) -> dict[str, Any]:
    """The paper grid's finished runs (`runs/<run_id>.json`): run id, status, PSNR, seconds."""
    rows = []
    for path in sorted((sweep_dir / "runs").glob("*.json")):
        row = json.loads(path.read_text())
        rows.append(
            {
                "run_id": row.get("run_id", path.stem),
                "status": row.get("status"),
                "psnr": row.get("psnr"),
                "build_s": row.get("build_s"),
            }
        )
    return {"planned": PAPER_RUNS, "finished": len(rows), "runs": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / ".benchmarks" / "gpu_check")
    ap.add_argument("--budget", type=float, default=470.0, help="wall seconds for all steps")
    args = ap.parse_args(argv)
    deadline = time.monotonic() + args.budget
    try:
        device = device_info()
    except NoCuda as exc:
        print(f"gpu_check: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    steps: dict[str, Any] = {}
    steps["gpu_tests"] = run_step(
        [py, "-m", "pytest", "-q", "-m", "gpu", "tests", "-p", "no:cacheprovider"],
        TEST_LIMIT_S,
        args.out / "gpu_tests.log",
    )
    neural_out = args.out / "neural"
    neural_cmd = [py, "benchmarks/neural_training.py", "--out", str(neural_out)]
    neural_cmd += [
        f"--{flag}-seconds={NEURAL_SECONDS[name]}"
        for flag, name in (("hash", "hash_nerf"), ("splat", "gaussian_splats"), ("tiny", "tiny_nerf"))
    ]
    steps["neural"] = run_step(neural_cmd, NEURAL_LIMIT_S, args.out / "neural.log")
    grid_dir = args.out / "paper_grid"
    repbench = str(Path(py).with_name("repbench"))
    grid_cmd = [repbench, "sweep", "tiny_nerf", "--paper", "--out", str(grid_dir)]
    grid_cmd += ["--set", "tiny_nerf.device=cuda"]
    steps["paper_grid"] = run_step(grid_cmd, deadline - time.monotonic() - MARGIN_S, args.out / "grid.log")
    neural_json = neural_out / "neural_training.json"
    report = {
        "device": device,
        "budget_s": args.budget,
        "steps": steps,
        "neural": neural_summary(json.loads(neural_json.read_text())) if neural_json.exists() else None,
        "grid": grid_summary(grid_dir) if (grid_dir / "runs").is_dir() else None,
    }
    from repbench.bench.environment import collect_environment
    from repbench.core.atomic import write_json

    report["environment"] = collect_environment()

    write_json(args.out / "gpu_check.json", report)
    print(json.dumps({k: report[k] for k in ("device", "neural")}, indent=1, default=str))
    failed = [name for name, step in steps.items() if step["rc"] not in (0, None) and not step["timed_out"]]
    if failed:
        print(f"gpu_check: step(s) failed: {', '.join(failed)} (logs in {args.out})", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
