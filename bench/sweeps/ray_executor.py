"""The Ray executor of a sweep: runs on a cluster whose nodes share no filesystem.

Data go by value, never by path:

1. the driver packs the capture folder once (`capture_pack.pack_folder`: relative path ->
   bytes, each with its sha256) and puts it in Ray's object store (`ray.put`); every task gets
   the reference, and Ray copies the pack to a node once, however many tasks run there;
2. a task (`run_task`) unpacks it into a temporary folder on its node (paths checked to stay
   inside, digests checked), runs the same `harness.run_plugin` child as the local executor
   there, packs the run folder (map file, renders) and returns it with the row;
3. the driver writes those files into the task's run folder in the sweep folder, each
   atomically, then yields the row; `sweep._record` writes the row JSON as for local runs, so
   both executors leave the same files and row fields, and resuming, `--retry-failed` and the
   settings check do not know which executor ran a row.

Resources per run come from the plugin's `Representation.resources` (`task_options`). Before
the first task the driver asks every node for its repbench version (`check_versions`); a
mismatch is an InputError naming the node. A lost worker or node fails the runs it held (their
rows say why) and the others finish; closing the result stream (Ctrl-C) cancels what is left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import platform
import tempfile
from collections.abc import Callable, Generator, Iterator, Mapping
from pathlib import Path
from typing import Any

from repbench.bench.sweeps.capture_pack import pack_folder, unpack
from repbench.bench.sweeps.tasks import Executor, Task, failed_row, import_ray
from repbench.core.errors import InputError
from repbench.core.representation import Representation
from repbench.core.resources import GIB, Resources, build_cpus

# seconds the driver waits for every node's version answer (a worker start on a busy node)
VERSION_PROBE_TIMEOUT_S = 300.0
# the longest error text of a lost task kept in its row (Ray's own messages run to pages)
MAX_ERROR_CHARS = 600

#: extra Ray resources of one task, e.g. {"gpu_box": 1} to pin runs to labelled nodes
Placement = Callable[[Task], Mapping[str, float]]


def repbench_version() -> str:
    """The installed repbench distribution's version ("unknown" when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("repbench")
    except PackageNotFoundError:
        return "unknown"


# ----------------------------------------------------------------------------- resources
def task_options(
    rep_cls: type[Representation], params: Mapping[str, Any], cluster_gpus: float
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Ray options of one run, and its params as the task runs them.

    `num_cpus` (`build_cpus`, the count the harness's time limit divides CPU seconds by): the
    plugin's `threads` param when it has one above 0 (the build runs that many threads, so a
    `--set threads=4` reserves 4 cores); else `resources.cpus` (the task then sets
    OMP_NUM_THREADS to it, so "0 = torch's default" uses what was reserved). `num_gpus`: 1 when
    the plugin can use a GPU (`resources.gpu`, or `device=cuda` asked for), its `device` is not
    "cpu" and the cluster has a GPU; its `device` "auto" then becomes "cuda". `memory`: the
    plugin's estimate in bytes, when it gives one.

    Args:
        rep_cls: the plugin class.
        params: its build params ({field: value}).
        cluster_gpus: GPUs in the cluster (`ray.cluster_resources()["GPU"]`, 0 when none).

    Returns:
        ({"num_cpus", "num_gpus", optionally "memory"}, params).

    Raises:
        InputError: `resources` is not a `Resources`, or `device=cuda` on a cluster without GPUs.
    """
    res = rep_cls.resources
    if not isinstance(res, Resources):
        raise InputError(f"{rep_cls.name}.resources must be a repbench.core.Resources, got {res!r}")
    num_cpus = build_cpus(res, params)
    device = params.get("device")
    if device == "cuda" and cluster_gpus < 1:
        raise InputError(f"{rep_cls.name}: device=cuda, but the Ray cluster has no GPU")
    gpu = cluster_gpus >= 1 and (device == "cuda" or (res.gpu and device in (None, "auto")))
    out = dict(params)
    if gpu and device == "auto":
        out["device"] = "cuda"
    opts: dict[str, Any] = {"num_cpus": num_cpus, "num_gpus": 1 if gpu else 0}
    if res.memory_bytes is not None:
        opts["memory"] = res.memory_bytes
    return opts, out


# ----------------------------------------------------------------------------- the task
@contextlib.contextmanager
def _environ(env: Mapping[str, str]) -> Iterator[None]:
    """`os.environ` with `env` set for the block (the harness child inherits it), then restored."""
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_task(
    pack: dict[str, Any],
    job: Any,
    options: Any,
    memory_limit_bytes: int | None,
    driver_version: str,
    env: Mapping[str, str],
) -> dict[str, Any]:
    """The body of one Ray task: unpack, `run_plugin` in a temporary folder, pack the results.

    Args:
        pack: the capture folder's pack (Ray resolves the driver's object reference to it).
        job: the `PluginJob`. options: the harness's `MeasureOptions`.
        memory_limit_bytes: the run's memory limit (as the local executor passes it).
        driver_version: the driver's repbench version; another one here fails the run.
        env: environment variables the build runs with (OMP_NUM_THREADS).

    Returns:
        {"row": the harness row or None, "error": why there is no row or None,
        "artifacts": the pack of the run folder or None, "node": this node's host name}.
    """
    node = platform.node()
    mine = repbench_version()
    if mine != driver_version:
        error = (
            f"repbench {mine} on node {node}, but the driver runs {driver_version}; install the same version"
        )
        return {"row": None, "error": error, "artifacts": None, "node": node}
    from repbench.bench.harness.parent import run_plugin

    with tempfile.TemporaryDirectory(prefix="repbench-ray-") as tmp:
        try:
            captures = unpack(pack, Path(tmp) / "captures")
        except InputError as exc:  # damaged in transit: no run
            return {"row": None, "error": f"on node {node}: {exc}", "artifacts": None, "node": node}
        run_dir = Path(tmp) / "run"
        run_dir.mkdir()
        with _environ(env):
            row = run_plugin(job, captures, run_dir, options, memory_limit_bytes=memory_limit_bytes)
        try:
            artifacts = pack_folder(run_dir)
        except InputError as exc:  # too big to send back: the run's measurements are kept
            row = {**row, "status": "failed", "stage": "return", "error": f"ray: results not returned: {exc}"}
            artifacts = None
    return {"row": row, "error": None, "artifacts": artifacts, "node": node}


def _version_probe() -> tuple[str, str]:
    """What a node answers the driver: (host name, repbench version)."""
    return platform.node(), repbench_version()


# ----------------------------------------------------------------------------- the driver
def check_versions(driver: str, found: Mapping[str, str]) -> None:
    """Refuse a cluster whose nodes run another repbench than the driver.

    Args:
        driver: the driver's version. found: {node description: its version}.

    Raises:
        InputError: naming each node with another version.
    """
    bad = {node: v for node, v in found.items() if v != driver}
    if bad:
        listed = ", ".join(f"{node}: {v}" for node, v in sorted(bad.items()))
        raise InputError(
            f"the Ray cluster's nodes must run the driver's repbench {driver}; found {listed}. "
            "Install the same repbench (and its dependencies) on every node"
        )


def probe_versions(
    ray: Any,
    timeout_s: float = VERSION_PROBE_TIMEOUT_S,
    probe_fn: Callable[[], tuple[str, str]] = _version_probe,
) -> dict[str, str]:
    """{"host (node id)": repbench version} of every alive node, one zero-CPU task pinned to each.

    A node that dies while asked is left out (its runs will fail as lost); a node where the
    probe cannot run (repbench not importable there) answers "not importable (...)".
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probe = ray.remote(num_cpus=0, max_retries=0)(probe_fn)
    refs = {}
    for node in ray.nodes():
        if node.get("Alive"):
            strategy = NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)
            refs[node["NodeID"]] = probe.options(scheduling_strategy=strategy).remote()
    found: dict[str, str] = {}
    for node_id, ref in refs.items():
        try:
            host, version = ray.get(ref, timeout=timeout_s)
        except ray.exceptions.GetTimeoutError:
            raise InputError(
                f"Ray node {node_id[:12]} did not answer the version check in {timeout_s:g} s"
            ) from None
        except (ray.exceptions.NodeDiedError, ray.exceptions.TaskUnschedulableError):
            continue  # lost meanwhile, or gone already while still listed alive
        except ray.exceptions.RayError as exc:
            found[f"node {node_id[:12]}"] = f"not importable ({type(exc).__name__})"
            continue
        found[f"{host} ({node_id[:12]})"] = version
    return found


def _connect(ray: Any, address: str | None, workers: int) -> bool:
    """Connect to `address` or start a local instance of `workers` CPUs; True when started here.

    Raises:
        InputError: no cluster answers at `address` (named).
    """
    if ray.is_initialized():
        return False
    if address:
        try:
            ray.init(address=address, logging_level="WARNING")
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise InputError(f"--address {address}: cannot connect to a Ray cluster: {exc}") from None
    else:
        # "local": a new instance even when another Ray cluster runs on this machine (without
        # it, ray.init joins that one and refuses num_cpus)
        ray.init(address="local", num_cpus=max(1, workers), include_dashboard=False, logging_level="WARNING")
    return True


def _plan(ray: Any, tasks: list[Task], placement: Placement | None) -> list[tuple[Task, dict[str, Any], Any]]:
    """(task, its Ray options, its job as run) of every run, all checked before any is submitted.

    Raises:
        InputError: a run no node can hold (`unplaceable`), or a bad `resources` / device.
    """
    from repbench.bench.harness.child import resolve_class

    gpus = float(ray.cluster_resources().get("GPU", 0))
    nodes = ray.nodes()
    planned = []
    for t in tasks:
        opts, params = task_options(resolve_class(t.job), t.job.params, gpus)
        if placement is not None:
            opts["resources"] = dict(placement(t))
        why = unplaceable(opts, nodes)
        if why is not None:
            raise InputError(
                f"run {t.run_id}: {why}; lower --set threads=, give a local Ray more --workers, or add a larger node"
            )
        planned.append((t, opts, dataclasses.replace(t.job, params=params)))
    return planned


def _submit(
    ray: Any,
    planned: list[tuple[Task, dict[str, Any], Any]],
    pack_ref: Any,
    options: Any,
    memory_limit_bytes: int | None,
) -> dict[Any, Task]:
    """One Ray task per planned run, its capture set the reference `pack_ref`; {object ref: task}."""
    remote = ray.remote(max_retries=0)(run_task)
    version = repbench_version()
    refs: dict[Any, Task] = {}
    for t, opts, job in planned:
        # the build's OpenMP / torch default threads: what was reserved, not the node's cores
        env = {"OMP_NUM_THREADS": str(opts["num_cpus"])}
        refs[remote.options(**opts).remote(pack_ref, job, options, memory_limit_bytes, version, env)] = t
    return refs


def unplaceable(opts: Mapping[str, Any], nodes: list[Mapping[str, Any]]) -> str | None:
    """Why no alive node can ever hold a task with Ray options `opts`, or None when one can.

    Ray would keep such a task pending for ever (it waits for a node that never comes), so the
    driver refuses it first. An autoscaling cluster must have its largest node kind up.

    Args:
        opts: `num_cpus`, `num_gpus`, optionally `memory` and `resources` ({name: amount}).
        nodes: `ray.nodes()` (each with "Alive" and "Resources").
    """
    need = {"CPU": float(opts.get("num_cpus", 1)), "GPU": float(opts.get("num_gpus", 0))}
    if opts.get("memory"):
        need["memory"] = float(opts["memory"])
    need.update({k: float(v) for k, v in (opts.get("resources") or {}).items()})
    need = {k: v for k, v in need.items() if v > 0}
    alive = [n.get("Resources", {}) for n in nodes if n.get("Alive")]
    if any(all(have.get(k, 0.0) >= v for k, v in need.items()) for have in alive):
        return None
    most = {k: max((have.get(k, 0.0) for have in alive), default=0.0) for k in need}
    wants = ", ".join(_amount(k, v) for k, v in need.items())
    largest = ", ".join(_amount(k, v) for k, v in most.items())
    return f"no node of the Ray cluster has {wants} (the most on one node: {largest})"


def _amount(name: str, value: float) -> str:
    """`CPU=2` or `memory=1.5 GiB` (Ray counts memory in bytes)."""
    return f"memory={value / GIB:.3g} GiB" if name == "memory" else f"{name}={value:g}"


def _lost(task: Task, exc: BaseException, raised: bool) -> dict[str, Any]:
    """The failed row of a task Ray could not finish.

    Args:
        raised: the task's own code raised (Ray's RayTaskError), rather than its worker or
            node being lost.
    """
    text = " ".join(str(exc).split())
    if len(text) > MAX_ERROR_CHARS:
        text = text[: MAX_ERROR_CHARS - 3] + "..."
    what = "the task raised" if raised else "lost the run's worker or node"
    return failed_row(task, f"ray: {what} ({type(exc).__name__}): {text}")


def receive(task: Task, out: Mapping[str, Any]) -> dict[str, Any]:
    """Write a finished task's files into its run folder (each atomically); returns its row.

    Raises nothing: files that cannot be written fail the row, naming why.
    """
    if out.get("row") is None:
        return failed_row(task, f"ray: {out.get('error')}")
    row = dict(out["row"])
    if out.get("artifacts") is None:  # the task could not send them; its row says why
        return row
    try:
        unpack(out["artifacts"], task.run_dir)
    except (InputError, OSError) as exc:
        return {**row, "status": "failed", "stage": "return", "error": f"ray: results not written: {exc}"}
    return row


def make_ray_executor(
    address: str | None = None,
    *,
    placement: Placement | None = None,
    on_submitted: Callable[[], None] | None = None,
) -> Executor:
    """An executor running each run as a Ray task, its data by value (see the module doc).

    Args:
        address: "auto" (the cluster this machine belongs to), "HOST:PORT" of its head, or
            "ray://HOST:PORT" (Ray Client, from outside the cluster); None starts a local Ray
            instance with `num_cpus=workers` and shuts it down afterwards. A Ray connection
            already open (`ray.init` by the caller) is used as it is.
        placement: extra Ray resources per task (`Placement`), e.g. to pin runs to nodes.
        on_submitted: called once every task is submitted (tests move the capture folder away).
    """

    def ray_executor(
        tasks: list[Task], captures_dir: Path, options: Any, workers: int, memory_limit_bytes: int | None
    ) -> Generator[tuple[Task, dict[str, Any]], None, None]:
        ray = import_ray()
        started = _connect(ray, address, workers)
        refs: dict[Any, Task] = {}
        try:
            check_versions(repbench_version(), probe_versions(ray))
            planned = _plan(ray, tasks, placement)
            # once into the object store; each node fetches it once for all its tasks
            pack_ref = ray.put(pack_folder(captures_dir))
            refs = _submit(ray, planned, pack_ref, options, memory_limit_bytes)
            if on_submitted is not None:
                on_submitted()
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
                for ref in done:
                    task = refs.pop(ref)
                    try:
                        out = ray.get(ref)
                    except Exception as exc:  # a lost worker or node: this run failed, the others go on
                        yield task, _lost(task, exc, isinstance(exc, ray.exceptions.RayTaskError))
                        continue
                    yield task, receive(task, out)
        finally:
            for ref in refs:  # closed early (Ctrl-C): stop every run not finished
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            if started:
                ray.shutdown()

    return ray_executor
