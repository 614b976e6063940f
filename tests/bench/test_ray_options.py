"""The Ray executor's parts that need no cluster: resources per run, version check, the task body."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import pytest
from _ray_plugins import Sleepy

from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.sweeps import ray_executor as RE
from repbench.bench.sweeps.capture_pack import pack_folder
from repbench.bench.sweeps.executors import Task
from repbench.core.errors import InputError
from repbench.core.representation import Representation
from repbench.core.resources import Resources
from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap
from repbench.plugins.hash_nerf.plugin import HashNeRFMap
from repbench.plugins.point_cloud import PointCloud
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap
from repbench.plugins.tsdf import Tsdf

OPTIONS = MeasureOptions(timeout_s=120.0, query_points=100, surface_points=50, gt_points=50, saved_renders=1)


def test_the_default_is_one_cpu_no_gpu_no_estimate() -> None:
    assert Representation.resources == Resources(cpus=1, gpu=False, memory_bytes=None)
    assert PointCloud.resources == Resources()
    assert Tsdf.resources.memory_bytes is not None and not Tsdf.resources.gpu
    for cls in (TinyNeRFMap, HashNeRFMap, GaussianSplatsMap):
        assert cls.resources.gpu and cls.resources.cpus >= 2, cls.name


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"cpus": 0}, r"cpus must be an int >= 1, got 0"),
        ({"cpus": True}, r"cpus must be an int >= 1, got True"),
        ({"cpus": 1.5}, r"cpus must be an int >= 1"),
        ({"gpu": 1}, r"gpu must be a bool, got 1"),
        ({"memory_bytes": 0}, r"memory_bytes must be a positive int or None, got 0"),
    ],
)
def test_bad_resources_are_refused(fields: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Resources(**fields)


def _params(cls: type[Representation], **fields: Any) -> dict[str, Any]:
    return cls.Params(**fields).to_dict()


def test_threads_above_zero_set_the_cpus_reserved() -> None:
    # the build runs `threads` threads, so that is what the task reserves, whatever the class says
    opts, _ = RE.task_options(TinyNeRFMap, _params(TinyNeRFMap, threads=4), cluster_gpus=0)
    assert opts["num_cpus"] == 4
    opts, _ = RE.task_options(TinyNeRFMap, _params(TinyNeRFMap, threads=1), cluster_gpus=0)
    assert opts["num_cpus"] == 1
    # threads=0 ("torch's default"): the class's cpus, which the task gives as OMP_NUM_THREADS
    opts, _ = RE.task_options(TinyNeRFMap, _params(TinyNeRFMap, threads=0), cluster_gpus=0)
    assert opts["num_cpus"] == TinyNeRFMap.resources.cpus
    opts, _ = RE.task_options(PointCloud, _params(PointCloud), cluster_gpus=0)
    assert opts == {"num_cpus": 1, "num_gpus": 0}


def test_a_gpu_plugin_gets_a_gpu_and_cuda_only_on_a_cluster_with_gpus() -> None:
    params = _params(HashNeRFMap)
    assert params["device"] == "auto"
    opts, run = RE.task_options(HashNeRFMap, params, cluster_gpus=2)
    assert opts["num_gpus"] == 1 and run["device"] == "cuda"
    assert opts["memory"] == HashNeRFMap.resources.memory_bytes
    opts, run = RE.task_options(HashNeRFMap, params, cluster_gpus=0)
    assert opts["num_gpus"] == 0 and run["device"] == "auto"
    # an explicit device=cpu keeps the run off the GPUs
    opts, run = RE.task_options(HashNeRFMap, _params(HashNeRFMap, device="cpu"), cluster_gpus=2)
    assert opts["num_gpus"] == 0 and run["device"] == "cpu"
    # a CPU-only plugin never takes a GPU
    assert RE.task_options(PointCloud, _params(PointCloud), cluster_gpus=2)[0]["num_gpus"] == 0


def test_device_cuda_without_a_gpu_in_the_cluster_is_bad_input() -> None:
    with pytest.raises(InputError, match=r"tiny_nerf: device=cuda, but the Ray cluster has no GPU"):
        RE.task_options(TinyNeRFMap, _params(TinyNeRFMap, device="cuda"), cluster_gpus=0)


def test_a_class_whose_resources_are_not_resources_is_named() -> None:
    class Odd(PointCloud):
        resources: ClassVar[Any] = {"cpus": 2}

    with pytest.raises(InputError, match=r"point_cloud.resources must be a repbench.core.Resources"):
        RE.task_options(Odd, _params(PointCloud), cluster_gpus=0)


def _node(alive: bool = True, **have: float) -> dict[str, Any]:
    return {"Alive": alive, "Resources": have}


def test_a_task_no_node_can_hold_is_named() -> None:
    gib = 1 << 30
    nodes = [_node(CPU=2, memory=4 * gib), _node(CPU=8, GPU=1, memory=gib), _node(False, CPU=64)]
    assert RE.unplaceable({"num_cpus": 2, "num_gpus": 0, "memory": 3 * gib}, nodes) is None
    assert RE.unplaceable({"num_cpus": 8, "num_gpus": 1}, nodes) is None
    # 8 CPUs and 4 GiB exist, but not on one node; the dead node's 64 CPUs do not count
    why = RE.unplaceable({"num_cpus": 8, "num_gpus": 0, "memory": 4 * gib}, nodes)
    assert (
        why
        == "no node of the Ray cluster has CPU=8, memory=4 GiB (the most on one node: CPU=8, memory=4 GiB)"
    )
    assert "pinned=1" in str(RE.unplaceable({"num_cpus": 1, "resources": {"pinned": 1}}, nodes))
    assert "CPU=16" in str(RE.unplaceable({"num_cpus": 16}, nodes))


def test_a_node_with_another_repbench_is_named() -> None:
    RE.check_versions("0.1.0", {"a (1)": "0.1.0", "b (2)": "0.1.0"})
    with pytest.raises(InputError, match=r"driver's repbench 0.1.0; found b \(2\): 0.2.0\. Install the same"):
        RE.check_versions("0.1.0", {"a (1)": "0.1.0", "b (2)": "0.2.0"})


@pytest.fixture(scope="module")
def capture_pack(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from repbench.core.analytic import analytic_captures
    from repbench.datasets.formats import save_captures

    folder = tmp_path_factory.mktemp("pack") / "captures"
    save_captures(analytic_captures("sphere", size=0.5, views=6, width=16, height=16, grid=8), folder)
    return pack_folder(folder)


def test_the_task_body_builds_from_the_pack_with_its_env(capture_pack: dict[str, Any]) -> None:
    job = PluginJob.from_class(Sleepy, Sleepy.Params(value=1))
    out = RE.run_task(capture_pack, job, OPTIONS, None, RE.repbench_version(), {"OMP_NUM_THREADS": "7"})
    assert out["error"] is None and out["row"]["status"] == "ok", out
    assert out["row"]["build_info"] == {"omp_num_threads": "7"}
    assert sorted(out["artifacts"]["files"]) == [f"maps/sleepy{Sleepy.suffix}"]
    assert out["row"]["map_file"] == f"maps/sleepy{Sleepy.suffix}"


def test_a_task_on_a_node_with_another_version_fails_its_run(
    capture_pack: dict[str, Any], tmp_path: Path
) -> None:
    job = PluginJob.from_class(Sleepy, Sleepy.Params(value=1))
    out = RE.run_task(capture_pack, job, OPTIONS, None, "9.9.9", {})
    assert out["row"] is None and out["artifacts"] is None
    assert f"repbench {RE.repbench_version()} on node" in out["error"] and "driver runs 9.9.9" in out["error"]
    task = Task("value=1", {"value": 1}, job, tmp_path / "run")
    row = RE.receive(task, out)
    assert row["status"] == "failed" and row["error"].startswith("ray: repbench")
    assert not (tmp_path / "run").exists()


def test_the_driver_writes_a_finished_tasks_files_into_its_run_folder(tmp_path: Path) -> None:
    src = tmp_path / "node-run"
    (src / "maps").mkdir(parents=True)
    (src / "maps" / "m.ply").write_bytes(b"ply")
    job = PluginJob.from_class(Sleepy, Sleepy.Params(value=1))
    task = Task("value=1", {"value": 1}, job, tmp_path / "sweep" / "runs" / "value=1")
    row = RE.receive(task, {"row": {"status": "ok", "map_file": "maps/m.ply"}, "artifacts": pack_folder(src)})
    assert row == {"status": "ok", "map_file": "maps/m.ply"}
    assert (task.run_dir / "maps" / "m.ply").read_bytes() == b"ply"
    # damaged in transit: the row fails, saying why
    bad = pack_folder(src)
    bad["files"]["maps/m.ply"] = b"plx"
    row = RE.receive(task, {"row": {"status": "ok"}, "artifacts": bad})
    assert row["status"] == "failed" and "sha256 does not match" in row["error"]


def test_no_cluster_at_the_address_is_bad_input_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'repbench[ray]')")

    def no_cluster(**kwargs: Any) -> None:
        raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", no_cluster)
    with pytest.raises(InputError, match=r"--address auto: cannot connect to a Ray cluster: Could not find"):
        RE._connect(ray, "auto", 1)


def test_a_damaged_pack_fails_the_run_on_its_node(capture_pack: dict[str, Any], tmp_path: Path) -> None:
    bad = {**capture_pack, "files": {**capture_pack["files"], "transforms.json": b"{}"}}
    job = PluginJob.from_class(Sleepy, Sleepy.Params(value=1))
    out = RE.run_task(bad, job, OPTIONS, None, RE.repbench_version(), {})
    assert out["row"] is None and "transforms.json: sha256 does not match" in out["error"]
    row = RE.receive(Task("value=1", {"value": 1}, job, tmp_path / "run"), out)
    assert row["status"] == "failed" and row["error"].startswith("ray: on node")


def test_results_too_big_to_return_fail_the_row_and_keep_its_measurements(
    capture_pack: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def too_big(root: Any) -> dict[str, Any]:
        raise InputError(f"{root}: more than 4294967296 bytes to pack")

    monkeypatch.setattr(RE, "pack_folder", too_big)
    job = PluginJob.from_class(Sleepy, Sleepy.Params(value=1))
    out = RE.run_task(capture_pack, job, OPTIONS, None, RE.repbench_version(), {})
    row = RE.receive(Task("value=1", {"value": 1}, job, tmp_path / "run"), out)
    assert row["status"] == "failed" and row["stage"] == "return"
    assert row["error"].startswith("ray: results not returned:") and "more than" in row["error"]
    assert row["map_file"] == f"maps/sleepy{Sleepy.suffix}" and "build_s" in row
    assert not (tmp_path / "run").exists()
