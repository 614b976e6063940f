"""What a plugin child runs and under which limits: the job, the measurement options, the time limit.

`PluginJob` names an importable `Representation` class and its params (what crosses to the
child process); `MeasureOptions` says how it is measured and how long it may take;
`time_limit` turns the two into the CPU limit and the wall-clock backstop the parent
(`harness.parent`) enforces.

The time limit (`TimeLimit`) counts what the child consumed, not how long it waited for a
core: its CPU seconds (the child and its own children) per thread it may use, so a build on a
loaded machine, which gets a fraction of a core, is not killed for the machine's load. A
wall-clock backstop `WALL_BACKSTOP_FACTOR` times the CPU limit ends a run that sleeps or hangs
(and so uses no CPU).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from repbench.bench.harness.online import OnlineOptions
from repbench.core.errors import InputError
from repbench.core.representation import PROFILES, Representation
from repbench.core.resources import Resources, build_cpus

# each plugin's time limit by profile when none is given (--timeout), in CPU seconds per
# thread the plugin may use: generous, a build that computes without end still ends
DEFAULT_TIMEOUT_S = {"smoke": 300.0, "quick": 900.0, "paper": 86400.0}
# without --timeout, a plugin's limit is at least this many times its declared cost
# (`Representation.expected_cpu_s`, per thread): an honest cost fits in a third of its limit
EXPECTED_COST_FACTOR = 3.0
# the wall-clock backstop, as a multiple of the CPU limit. 4: a single-thread build at load
# average 8 on 2 cores gets a quarter of a core, so below that load only the CPU limit ends a
# build that computes; a build within its declared cost (a third of the limit) survives a
# 12x slowdown; one that sleeps or hangs ends after 4x its limit (an hour for quick's 900 s)
WALL_BACKSTOP_FACTOR = 4.0


@dataclass(frozen=True)
class PluginJob:
    """What a child process needs to rebuild a plugin: an importable class and its params.

    Attributes:
        name: registry name.
        module: the class's `__module__`.
        qualname: the class's `__qualname__` inside the module.
        params: the fields of its `Params`, JSON-ready scalars.
        source_file: the module's file, used when `module` is not importable in the child
            (a test module that pytest put on `sys.path`).
        threads: the threads the build may use (`build_cpus`): the time limit counts the
            child's CPU seconds divided by this.
        expected_cpu_s: the plugin's declared cost per profile (`Representation.expected_cpu_s`,
            total CPU seconds of one run), which raises the default time limit.
    """

    name: str
    module: str
    qualname: str
    params: dict[str, Any]
    source_file: str | None = None
    threads: int = 1
    expected_cpu_s: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_class(cls, rep_cls: type[Representation], params: Any) -> PluginJob:
        """A job for `rep_cls` with `params` (a `RepParams` instance).

        Raises:
            InputError: the class's `resources` is not a `Resources`, or its `expected_cpu_s`
                is not {profile: CPU seconds > 0}.
        """
        try:
            source = inspect.getsourcefile(rep_cls)
        except TypeError:
            source = None
        values = params.to_dict()
        res = rep_cls.resources
        if not isinstance(res, Resources):
            raise InputError(f"{rep_cls.name}.resources must be a repbench.core.Resources, got {res!r}")
        return cls(
            rep_cls.name,
            rep_cls.__module__,
            rep_cls.__qualname__,
            values,
            source,
            threads=build_cpus(res, values),
            expected_cpu_s=expected_costs(rep_cls),
        )


def expected_costs(rep_cls: type[Representation]) -> dict[str, float]:
    """`rep_cls.expected_cpu_s`, checked: {profile: total CPU seconds of one run, finite > 0}.

    Raises:
        InputError: not a mapping, a key that is not a profile, or a value that is not a
            finite number > 0 (the message names the plugin, the key and the value).
    """
    costs = getattr(rep_cls, "expected_cpu_s", {})
    where = f"{rep_cls.name}.expected_cpu_s"
    if not isinstance(costs, Mapping):
        raise InputError(f"{where} must be a mapping {{profile: CPU seconds}}, got {costs!r}")
    out: dict[str, float] = {}
    for key, value in costs.items():
        if key not in PROFILES:
            raise InputError(f"{where}: unknown profile {key!r}; known: {', '.join(PROFILES)}")
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not (ok and math.isfinite(value) and value > 0):
            raise InputError(f"{where}[{key!r}] must be a finite number of CPU seconds > 0, got {value!r}")
        out[key] = float(value)
    return out


@dataclass(frozen=True)
class MeasureOptions:
    """How each plugin is measured.

    Attributes:
        timeout_s: the time limit of each plugin in all (import, build and measurements), in
            CPU seconds per thread it may use (`PluginJob.threads`), counted from the child's
            first message, so a slow interpreter start on a loaded machine does not eat into
            it (the start itself gets `STARTUP_GRACE_S` more); None: no limit (nor backstop).
            See `time_limit` for the wall-clock backstop and the declared costs.
        limit_profile: the profile whose declared cost (`PluginJob.expected_cpu_s`) may raise
            each plugin's limit above `timeout_s`; None (a `--timeout` given): `timeout_s`
            holds for every plugin as it is.
        backstop_factor: the wall-clock backstop as a multiple of the CPU limit.
        query_points: points uniform in the capture bounds for the query rate.
        surface_points: points asked of `surface_points(n)` for Chamfer and F-score.
        gt_points: ground-truth surface points used (a fixed random subset when there are more).
        saved_renders: how many held-out views to save as PNG for the report's grid.
        fscore_fraction: F-score threshold as a fraction of the ground truth's bbox diagonal.
        seed: seed of the query points and subsets.
        distance_points: points for the distance metrics of a `Distance` map (half uniform in
            the bounds, half within 10 cm of the seen surface: `bench.harness.distance`); None: as
            many as `query_points`.
        online: stream each plugin's train frames instead of a batch build
            (`bench.harness.online`); None: a batch run.
        capture_format: the capture's layout (`datasets.formats.FORMATS`); None: recognised.
        capture_split: a sequence's split file (absolute path); None: the folder's own or
            every k-th frame (`datasets.formats.load_captures`).
    """

    timeout_s: float | None = DEFAULT_TIMEOUT_S["quick"]
    limit_profile: str | None = None
    backstop_factor: float = WALL_BACKSTOP_FACTOR
    query_points: int = 1_000_000
    surface_points: int = 100_000
    gt_points: int = 100_000
    saved_renders: int = 3
    fscore_fraction: float = 0.01
    seed: int = 0
    distance_points: int | None = None
    online: OnlineOptions | None = None
    capture_format: str | None = None
    capture_split: str | None = None

    @classmethod
    def for_profile(cls, profile: str, timeout_s: float | None = None, **fields: Any) -> MeasureOptions:
        """The options of a run in `profile`: a limit of `timeout_s` CPU seconds (per thread)
        for every plugin; None: `DEFAULT_TIMEOUT_S[profile]`, raised per plugin to
        `EXPECTED_COST_FACTOR` times its declared cost in `profile`."""
        if timeout_s is not None:
            return cls(timeout_s=timeout_s, **fields)
        return cls(timeout_s=DEFAULT_TIMEOUT_S[profile], limit_profile=profile, **fields)


# the options that bound a run rather than decide its result: a sweep's config key leaves
# them out, so a rerun with another --timeout resumes the same sweep
LIMIT_OPTIONS = ("timeout_s", "limit_profile", "backstop_factor")


def result_options(options: MeasureOptions) -> dict[str, Any]:
    """`options` as a dict without the time limits (`LIMIT_OPTIONS`): what decides a result."""
    return {k: v for k, v in asdict(options).items() if k not in LIMIT_OPTIONS}


@dataclass(frozen=True)
class TimeLimit:
    """One run's time limits.

    Attributes:
        cpu_s: the CPU limit: the child's CPU seconds (it and its own children) divided by
            `threads`, counted from its first message.
        threads: the threads the run may use (`PluginJob.threads`).
        wall_s: the wall-clock backstop, seconds from the child's first message: a run that
            sleeps or hangs uses no CPU and would never reach `cpu_s`.
    """

    cpu_s: float
    threads: int
    wall_s: float


def time_limit(job: PluginJob, options: MeasureOptions) -> TimeLimit | None:
    """The limits `job` runs under: None when `options.timeout_s` is None.

    The CPU limit is `options.timeout_s`, raised (when `options.limit_profile` is set, i.e. no
    --timeout was given) to `EXPECTED_COST_FACTOR` x the job's declared cost in that profile
    per thread; the backstop is `options.backstop_factor` x the CPU limit.
    """
    if options.timeout_s is None:
        return None
    threads = max(1, int(job.threads))
    cpu = float(options.timeout_s)
    expected = job.expected_cpu_s.get(options.limit_profile) if options.limit_profile else None
    if expected is not None:
        cpu = max(cpu, EXPECTED_COST_FACTOR * expected / threads)
    return TimeLimit(cpu_s=cpu, threads=threads, wall_s=cpu * options.backstop_factor)
