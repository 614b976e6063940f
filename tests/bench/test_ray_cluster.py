"""Sweeps on a multi-node Ray cluster (`ray.cluster_utils.Cluster`, every node 1 CPU on this machine).

The nodes share this machine's disk, so the tests take the capture folder away from the tasks
(moved once every task is submitted) and pin the runs to a node that is not the driver's (a
custom resource only that node has): a run can then only finish with the data Ray ships.
One cluster serves the module; Ray starts slowly on a busy machine, hence the long timeouts.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _ray_plugins import Sleepy

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.sweeps import grid as S
from repbench.bench.sweeps import ray_executor as RE
from repbench.bench.sweeps.ray_executor import make_ray_executor
from repbench.core.errors import InputError
from repbench.plugins.voxel_carving import VoxelCarving

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'repbench[ray]')")

OPTIONS = MeasureOptions(
    timeout_s=120.0, query_points=1000, surface_points=200, gt_points=500, saved_renders=2
)
# the row fields that are timings, process ids or memory samples: they differ run to run
VOLATILE_SUFFIXES = ("_s", "_rate", "_rss_bytes")
VOLATILE = {"child_pid", "exitcode"}


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """A head node and node "pinned" (custom resource `pinned`), 1 CPU each; the driver connected."""
    from ray.cluster_utils import Cluster

    assert not ray.is_initialized()
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1, resources={"pinned": 1})
    ray.init(address=c.address, logging_level="WARNING")
    c.wait_for_nodes()
    try:
        yield c
    finally:
        ray.shutdown()
        c.shutdown()


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from repbench.core.analytic import analytic_captures
    from repbench.datasets.formats import save_captures

    folder = tmp_path_factory.mktemp("ray") / "captures"
    save_captures(analytic_captures("sphere", size=0.5, views=8, width=16, height=16, grid=8), folder)
    return folder


def _files(root: Path) -> dict[str, bytes]:
    """{relative path: bytes} of every file under a sweep's runs/, row JSONs left out."""
    runs = root / "runs"
    return {
        p.relative_to(runs).as_posix(): p.read_bytes()
        for p in sorted(runs.rglob("*"))
        if p.is_file() and p.parent != runs
    }


def _stable(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in VOLATILE and not k.endswith(VOLATILE_SUFFIXES)}


def _gone(flag: Path) -> bool:
    """Whether the hanging build's process (its pid in `<flag>.started`) has ended."""
    import psutil

    pid = int(Path(str(flag) + ".started").read_text())
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _wait_for(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_cluster_sweep_needs_no_capture_folder_and_matches_local(
    cluster: Any, capture_dir: Path, tmp_path: Path
) -> None:
    spec = S.make_spec(VoxelCarving, {"resolution": ["8", "12", "16"]}, {}, "smoke")
    local = S.run_sweep(spec, capture_dir, tmp_path / "local", OPTIONS, executor="local", workers=2)
    # the Ray sweep reads a copy that vanishes once its tasks are submitted
    private = tmp_path / "captures"
    shutil.copytree(capture_dir, private)

    def take_away() -> None:
        private.rename(tmp_path / "gone")

    run = make_ray_executor(placement=lambda task: {"pinned": 1}, on_submitted=take_away)
    remote = S.run_sweep(spec, private, tmp_path / "ray", OPTIONS, executor=run)
    assert not private.exists()
    assert sorted(remote.ran) == sorted(local.ran) and len(remote.ran) == 3
    assert [r["status"] for r in remote.rows] == ["ok"] * 3
    by_id = {r["run_id"]: r for r in local.rows}
    for row in remote.rows:
        assert set(row) == set(by_id[row["run_id"]])
        assert _stable(row) == _stable(by_id[row["run_id"]])
    # the same map files and renders, byte for byte, under the same names
    got, want = _files(tmp_path / "ray"), _files(tmp_path / "local")
    assert sorted(got) == sorted(want)
    assert any(name.endswith(".png") for name in got) and any(name.endswith(".ply") for name in got)
    assert got == want
    # the folder does not know its executor: the local one resumes it (nothing left to do),
    # and a changed setting is refused for Ray as for local runs
    (tmp_path / "gone").rename(private)
    assert S.run_sweep(spec, private, tmp_path / "ray", OPTIONS, executor="local").ran == []
    other = S.make_spec(VoxelCarving, {"resolution": ["8"]}, {"carver": "reference"}, "smoke")
    with pytest.raises(InputError, match=r"holds a sweep with other settings"):
        S.run_sweep(other, private, tmp_path / "ray", OPTIONS, executor=make_ray_executor())


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_lost_node_fails_its_runs_the_others_finish_and_a_rerun_resumes(
    cluster: Any, capture_dir: Path, tmp_path: Path
) -> None:
    doomed = cluster.add_node(num_cpus=1, resources={"doomed": 1})
    cluster.wait_for_nodes()
    flag = tmp_path / "hang"
    flag.write_text("")
    spec = S.make_spec(
        Sleepy, {"value": ["1", "2", "3"]}, {"hang_value": "2", "hang_flag": str(flag)}, "quick"
    )
    out = tmp_path / "sweep"

    def lose_the_node() -> None:
        started = Path(str(flag) + ".started")
        _wait_for(started.exists, 600, "the hanging build")
        cluster.remove_node(doomed, allow_graceful=False)

    killer = threading.Thread(target=lose_the_node, daemon=True)
    killer.start()
    run = make_ray_executor(placement=lambda t: {"doomed": 1} if t.factors["value"] == 2 else {"pinned": 1})
    first = S.run_sweep(spec, capture_dir, out, OPTIONS, executor=run)
    killer.join(timeout=60)
    status = {r["run_id"]: r["status"] for r in first.rows}
    assert status == {"value=1": "ok", "value=2": "failed", "value=3": "ok"}
    [lost] = [r for r in first.rows if r["status"] == "failed"]
    assert lost["error"].startswith("ray: lost the run's worker or node")
    assert "node it was running on is dead" in lost["error"]
    _wait_for(lambda: _gone(flag), 120, "the lost node's build process to end")

    # nothing missing: no run again (and no executor started)
    assert S.run_sweep(spec, capture_dir, out, OPTIONS, executor=run).ran == []
    # a missing row and the failed one (with --retry-failed) are the only runs done again
    flag.unlink()
    (out / "runs" / "value=3.json").unlink()
    again = S.run_sweep(spec, capture_dir, out, OPTIONS, executor=make_ray_executor(), retry_failed=True)
    assert sorted(again.ran) == ["value=2", "value=3"] and again.skipped == ["value=1"]
    assert [r["status"] for r in again.rows] == ["ok"] * 3


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_an_interrupt_cancels_the_outstanding_runs_and_names_them(
    cluster: Any, capture_dir: Path, tmp_path: Path
) -> None:
    flag = tmp_path / "hang"
    flag.write_text("")
    spec = S.make_spec(Sleepy, {"value": ["1", "2"]}, {"hang_value": "2", "hang_flag": str(flag)}, "quick")

    def ctrl_c(kind: str, data: dict[str, Any]) -> None:
        if kind == "row":
            _wait_for(Path(str(flag) + ".started").exists, 300, "the hanging build")
            raise KeyboardInterrupt

    with pytest.raises(S.SweepInterrupted) as info:
        S.run_sweep(
            spec, capture_dir, tmp_path / "sweep", OPTIONS, executor=make_ray_executor(), on_event=ctrl_c
        )
    assert info.value.left == ["value=2"]
    assert sorted(p.name for p in (tmp_path / "sweep" / "runs").glob("*.json")) == ["value=1.json"]
    # the cancelled task gives its CPU back (its worker and the build's child are gone)
    # (both read again: a node removed just before may still be leaving the totals)
    _wait_for(
        lambda: ray.available_resources().get("CPU", 0) == ray.cluster_resources().get("CPU", 0),
        120,
        "the cancelled task's CPU",
    )
    _wait_for(lambda: _gone(flag), 120, "the cancelled build's process to end")


@pytest.mark.timeout(300)
def test_a_run_no_node_can_hold_is_refused_before_any_starts(
    cluster: Any, capture_dir: Path, tmp_path: Path
) -> None:
    spec = S.make_spec(Sleepy, {"value": ["1"]}, {"threads": "4"}, "quick")
    with pytest.raises(InputError, match=r"run value=1: no node of the Ray cluster has CPU=4"):
        S.run_sweep(spec, capture_dir, tmp_path / "sweep", OPTIONS, executor=make_ray_executor())
    assert list((tmp_path / "sweep" / "runs").glob("*.json")) == []


def _probe_workers_cannot_import() -> tuple[str, str]:
    # pickled by reference to this test module, which no worker can import: as a node
    # without repbench installed
    return "here", "0"


@pytest.mark.timeout(300)
def test_a_node_that_cannot_import_repbench_is_named(cluster: Any) -> None:
    found = RE.probe_versions(ray, 120, probe_fn=_probe_workers_cannot_import)
    # (a node removed by an earlier test may still be listed alive; the probe leaves it out)
    assert found and all(v.startswith("not importable") for v in found.values())
    with pytest.raises(InputError, match=r"found node [0-9a-f]{12}: not importable"):
        RE.check_versions(RE.repbench_version(), found)
    # and the real probe: every node runs the driver's version
    assert set(RE.probe_versions(ray).values()) == {RE.repbench_version()}
