"""Running a suite (`suite_spec`): every (case, plugin, seed) one run of the sweep machinery.

Each (case, seed) is one level of `loop.run_levels`: its capture (rendered once and cached per
recipe and seed, `datasets.cache`) and a run per plugin on it, each in its own child, under
the folder's lock, on any executor; a rerun skips the finished runs (failed ones again with
`retry_failed`) and a Ctrl-C keeps what finished. Run ids are `case=<c>__plugin=<p>__seed=<s>`.

Folder layout (every file written atomically)::

    OUT/
        sweep.json                   kind "suite", config key, factors (case, plugin, seed),
                                     "suite" (what the suite report is given: name, file,
                                     seeds, budget, cases with their recipes and run reports)
        runs/<run_id>.json           one row per finished run: the harness row plus case, seed
        cases/<case>/seed-<s>/       the (case, seed)'s run folder, as `repbench run` makes
                                     one: run.json, results/, maps/, renders/, report.html
                                     (linking the suite's page ../../../suite.html)
        suite.md, suite.html, suite-rows.csv/.json, suite-summary.json, the figure
                                     (`bench.report.suite_report`)

The config key hashes every case of the file (recipes, plugins, profiles), the budget and the
measurement options (not the time limits), so a run of some cases (`--cases`) or seeds
(`--seeds`) and the whole suite share a folder; an edited case gets a new key, refused in
the old folder.
"""

from __future__ import annotations

import dataclasses
import importlib
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.bench.harness.job import MeasureOptions, PluginJob, result_options
from repbench.bench.results import ResultRow, RunFolder
from repbench.bench.sweep_folder import SweepFolder, check_out_path
from repbench.bench.sweeps.executors import executor_for
from repbench.bench.sweeps.grid import config_key, run_id
from repbench.bench.sweeps.loop import FORMAT_VERSION, Event, Level, Run, SweepResult, run_levels
from repbench.bench.sweeps.suite_spec import SuiteCase, SuiteSpec, case_params
from repbench.core.errors import InputError
from repbench.core.registry import Registry
from repbench.core.representation import PROFILES

KIND = "suite"
CASE_FACTOR, PLUGIN_FACTOR, SEED_FACTOR = "case", "plugin", "seed"
CASES_DIR = "cases"
SUITE_PAGE = "suite.html"
# the module that writes the suite's statistics and pages (suite.md, suite.html, ...)
REPORT_MODULE = "repbench.bench.report.suite_report"


def case_folder(case: str, seed: int) -> Path:
    """The (case, seed)'s run folder, relative to the suite folder: cases/<case>/seed-<s>."""
    return Path(CASES_DIR) / case / f"seed-{seed}"


def point_id(case: str, plugin: str, seed: int) -> str:
    """The run id of one (case, plugin, seed): `case=<c>__plugin=<p>__seed=<s>`."""
    return run_id({CASE_FACTOR: case, PLUGIN_FACTOR: plugin, SEED_FACTOR: seed})


class SuiteFolder(SweepFolder):
    """A sweep folder whose runs build into their (case, seed)'s run folder, so the maps and
    renders of one case and seed lie together where its run report is written."""

    def __init__(self, root: str | Path, places: Mapping[str, Path] | None = None) -> None:
        super().__init__(root)
        self.places = dict(places or {})

    def run_dir(self, rid: str) -> Path:
        place = self.places.get(rid)
        return self.root / place if place is not None else super().run_dir(rid)


def measure_options(spec: SuiteSpec, timeout_s: float | None = None) -> MeasureOptions:
    """The measurement options of a suite: its `measure` table; the time limit of `timeout_s`
    CPU seconds, else the default of the costliest profile among its cases (the one set of
    options every run gets: a cheaper case's runs only get a looser limit)."""
    costliest = max((c.profile for c in spec.all_cases), key=PROFILES.index)
    return MeasureOptions.for_profile(costliest, timeout_s, **spec.measure)


def suite_config(spec: SuiteSpec, registry: Registry, options: MeasureOptions) -> dict[str, Any]:
    """What decides every run's result besides its case, plugin and seed (hashed into the key)."""
    cases = []
    for c in spec.all_cases:
        capture = {k: v for k, v in dataclasses.asdict(c.capture).items() if k != "seed"}
        classes = {p: f"{registry.get(p).__module__}.{registry.get(p).__qualname__}" for p in c.plugins}
        cases.append({"name": c.name, "capture": capture, "plugins": classes, "profile": c.profile})
    return {
        "kind": KIND,
        "file": spec.file,
        "budget": spec.budget,
        "cases": cases,
        "options": result_options(options),
    }


def suite_record(spec: SuiteSpec, registry: Registry) -> dict[str, Any]:
    """The suite as the report is given it (`write_suite_report`): name, file, seeds, budget
    and per case its recipe in words, plugins, seeds and its seed-0 run report."""
    return {
        "name": spec.name,
        "file": spec.file,
        "description": spec.description,
        "seeds": max(c.seeds for c in spec.cases),
        "budget": spec.budget_text(registry),
        "cases": [
            {
                "name": c.name,
                "description": c.description(),
                "plugins": list(c.plugins),
                "seeds": c.seeds,
                "report": (case_folder(c.name, 0) / "report.html").as_posix(),
            }
            for c in spec.cases
        ],
    }


def _merged_record(old: Mapping[str, Any], new: dict[str, Any], spec: SuiteSpec) -> dict[str, Any]:
    """The folder's suite record with this run's cases added (a filtered run keeps the others),
    in the file's order."""
    cases = {c["name"]: c for c in (old.get("cases") or []) if isinstance(c, Mapping)}
    cases.update({c["name"]: c for c in new["cases"]})
    order = [c.name for c in spec.all_cases]
    ranked = sorted(
        cases.values(), key=lambda c: order.index(c["name"]) if c["name"] in order else len(order)
    )
    return {**new, "cases": ranked, "seeds": max(int(c.get("seeds", 1)) for c in ranked)}


def _sweep_info(
    spec: SuiteSpec,
    folder: SweepFolder,
    config: dict[str, Any],
    record: dict[str, Any],
    extra: Mapping[str, Any],
) -> dict[str, Any]:
    """sweep.json of this suite run, merged with the folder's (`SweepFolder.open` merges the
    factors and refuses another key)."""
    old = folder.read_info()
    key = config_key(config)
    if old.get("key") == key:
        record = _merged_record(old.get("suite") or {}, record, spec)
    return {
        "format": FORMAT_VERSION,
        "kind": KIND,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "plugin": f"suite {spec.name}",
        "key": key,
        "config": config,
        "factors": {
            CASE_FACTOR: [c.name for c in spec.cases],
            PLUGIN_FACTOR: list(dict.fromkeys(p for c in spec.cases for p in c.plugins)),
            SEED_FACTOR: sorted({s for c in spec.cases for s in range(c.seeds)}),
        },
        "suite": record,
        **extra,
    }


def capture_dir(case: SuiteCase, seed: int) -> Path:
    """The cached capture folder of `case` at `seed` (rendered now when absent)."""
    from repbench.datasets.cache import cached_capture_dir

    opts = case.options(seed)
    fields = {f.name: getattr(opts, f.name) for f in dataclasses.fields(opts) if f.name != "object"}
    return cached_capture_dir(opts.object, **fields)


@dataclass(frozen=True)
class _CaseSeed:
    """One level of the suite: a case at one seed, its plugins' classes and jobs."""

    case: SuiteCase
    seed: int
    classes: dict[str, Any]
    jobs: dict[str, PluginJob]

    @property
    def place(self) -> Path:
        return case_folder(self.case.name, self.seed)

    def run_ids(self) -> dict[str, str]:
        """{plugin: run id}."""
        return {p: point_id(self.case.name, p, self.seed) for p in self.case.plugins}


def case_seeds(spec: SuiteSpec, registry: Registry) -> list[_CaseSeed]:
    """Every (case, seed) of the suite, case by case, with each plugin's job at that seed."""
    out = []
    for case in spec.cases:
        classes = {p: registry.get(p) for p in case.plugins}
        for seed in range(case.seeds):
            jobs = {
                p: PluginJob.from_class(c, case_params(case, c, spec.budget, seed))
                for p, c in classes.items()
            }
            out.append(_CaseSeed(case, seed, classes, jobs))
    return out


def suite_levels(
    folder: SuiteFolder, items: Sequence[_CaseSeed], options: MeasureOptions, memory_limit_bytes: int | None
) -> list[Level]:
    """One `Level` per (case, seed): its cached capture, a run per plugin, and (when it is due)
    its run folder prepared with run.json, so the rows land in a folder `repbench report` reads."""

    def level(item: _CaseSeed) -> Level:
        ids = item.run_ids()
        runs = [
            Run(ids[p], {CASE_FACTOR: item.case.name, PLUGIN_FACTOR: p, SEED_FACTOR: item.seed}, item.jobs[p])
            for p in item.case.plugins
        ]

        def facts(captures_dir: Path) -> tuple[Mapping[str, float], Mapping[str, Any]]:
            baselines = prepare_case_folder(
                folder.root / item.place, item, captures_dir, options, memory_limit_bytes
            )
            return baselines, {CASE_FACTOR: item.case.name, SEED_FACTOR: item.seed}

        return Level(
            runs,
            lambda: capture_dir(item.case, item.seed),
            facts,
            ("case", {"case": item.case.name, "seed": item.seed}),
        )

    return [level(item) for item in items]


def prepare_case_folder(
    root: Path, item: _CaseSeed, captures_dir: Path, options: MeasureOptions, memory_limit_bytes: int | None
) -> dict[str, float]:
    """Make the (case, seed)'s run folder (run.json, environment.json, the ground-truth views)
    as `run_benchmark` makes one, with a link to the suite's page; returns the capture's
    constant baselines. Its rows arrive through `CaseRows`."""
    from repbench.bench.environment import collect_environment
    from repbench.bench.run import _run_info, _save_ground_truth_views
    from repbench.datasets.formats import load_captures

    captures = load_captures(captures_dir)
    run = RunFolder(root)
    for d in (run.root, run.results_dir, run.maps_dir, run.renders_dir):
        d.mkdir(parents=True, exist_ok=True)
    jobs = [item.jobs[p] for p in item.case.plugins]
    info = _run_info(captures, captures_dir, jobs, item.classes, options, item.case.profile)
    depth = len(item.place.parts)
    suite = {"case": item.case.name, "seed": item.seed, "report": "/".join([".."] * depth + [SUITE_PAGE])}
    run.write_run_info(
        {**info, "memory_limit_bytes": memory_limit_bytes, "interrupted": False, "suite": suite}
    )
    run.write_environment(
        collect_environment(
            seeds={"query_points": options.seed, "captures": item.seed}, extra={"profile": item.case.profile}
        )
    )
    _save_ground_truth_views(captures, run, options.saved_renders)
    return dict(info["baselines"])


class CaseRows:
    """The suite's `on_event`: copies each finished row into its (case, seed)'s run folder and,
    once that folder holds a row of every plugin, writes its run report and the suite's pages;
    then passes the event on to `on_event`."""

    def __init__(self, folder: SuiteFolder, items: Sequence[_CaseSeed], on_event: Event | None) -> None:
        self.folder = folder
        self.items = {(it.case.name, it.seed): it for it in items}
        self.on_event = on_event

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if kind == "row":
            self.add(data["row"])
        if self.on_event is not None:
            self.on_event(kind, data)

    def add(self, row: Mapping[str, Any]) -> None:
        item = self.items.get((str(row.get(CASE_FACTOR)), int(row.get(SEED_FACTOR) or 0)))
        if item is None:
            return
        run = RunFolder(self.folder.root / item.place)
        run.write_result(row, list(item.case.plugins))
        if all(run.result_path(p).is_file() for p in item.case.plugins):
            _write_run_report(run.root)
            write_suite_pages(self.folder.root)


def run_suite(
    spec: SuiteSpec,
    registry: Registry,
    out: Path,
    options: MeasureOptions,
    *,
    executor: str | Any = "local",
    workers: int | None = None,
    address: str | None = None,
    retry_failed: bool = False,
    on_event: Event | None = None,
    memory_limit_bytes: int | None = None,
) -> SweepResult:
    """Run every (case, plugin, seed) of `spec` not yet in `out`, (case, seed) by (case, seed).

    Args:
        spec: the suite (`suite_spec.load_suite`, filtered with `select`).
        registry: the plugins.
        out: the suite folder (made; a rerun resumes it).
        options: `measure_options(spec)`.
        executor, workers, address, retry_failed, memory_limit_bytes: as `grid.run_sweep`.
        on_event: as `run_levels`'s, plus "case" ({"case", "seed"}) before each (case, seed).

    The suite's pages are the caller's (`write_suite_pages`), after this returns or raises.

    Raises:
        InputError: `out` a file or under one, a folder of another sweep or of this suite with
            other settings, another run in the folder, Ray missing.
        SweepInterrupted: on KeyboardInterrupt, after saving what finished.
    """
    items = case_seeds(spec, registry)
    places = {rid: it.place for it in items for rid in it.run_ids().values()}
    folder = SuiteFolder(out, places)
    check_out_path(folder.root)
    run = executor_for(executor, address)  # Ray missing fails before the folder is touched
    config = suite_config(spec, registry, options)
    record = suite_record(spec, registry)
    extra = {"options": dataclasses.asdict(options), "memory_limit_bytes": memory_limit_bytes}
    return run_levels(
        folder,
        lambda: _sweep_info(spec, folder, config, record, extra),
        suite_levels(folder, items, options, memory_limit_bytes),
        options,
        run,
        refresh=lambda info: None,  # each row goes to its case folder through CaseRows
        workers=workers,
        retry_failed=retry_failed,
        on_event=CaseRows(folder, items, on_event),
        memory_limit_bytes=memory_limit_bytes,
    )


def is_suite_folder(root: Path) -> bool:
    """Whether `root` holds a suite (a sweep.json of kind "suite")."""
    try:
        return SweepFolder(root).read_info().get("kind") == KIND
    except InputError:
        return False


def suite_rows(rows: Sequence[ResultRow], record: Mapping[str, Any]) -> list[ResultRow]:
    """The rows of the suite's cases, plugins and seeds, in its order (case, plugin, seed)."""
    order: dict[tuple[str, str, int], int] = {}
    for case in record.get("cases") or []:
        for plugin in case["plugins"]:
            for seed in range(int(case["seeds"])):
                order[(case["name"], plugin, seed)] = len(order)

    def key(row: Mapping[str, Any]) -> tuple[str, str, int]:
        return (str(row.get(CASE_FACTOR)), str(row.get("name")), int(row.get(SEED_FACTOR) or 0))

    return sorted((r for r in rows if key(r) in order), key=lambda r: order[key(r)])


def write_suite_pages(root: Path) -> list[Path]:
    """Bring every case folder up to date with the suite's rows (a row missing there after a
    crash, a stale run report), then write the suite's pages (`bench.report.suite_report`).

    Returns:
        The paths the suite report wrote.

    Raises:
        InputError: `root` holds no suite.
    """
    folder = SweepFolder(root)
    info = folder.read_info()
    if info.get("kind") != KIND:
        raise InputError(f"{root}: not a suite folder (no sweep.json of kind {KIND!r})")
    rows = folder.read_rows()
    for place in sync_case_folders(root, rows):
        _write_run_report(place)
    record = {**info["suite"], "environment": _environment(Path(root), info["suite"])}
    report = importlib.import_module(REPORT_MODULE)  # the statistics and pages live there
    paths: list[Path] = report.write_suite_report(Path(root), record, suite_rows(rows, record))
    return paths


def _environment(root: Path, record: Mapping[str, Any]) -> dict[str, Any]:
    """The machine the suite ran on: the first case folder's environment.json ({} before any)."""
    for case in record.get("cases") or []:
        env = RunFolder(root / Path(str(case.get("report", ""))).parent).read_environment()
        if env:
            return env
    return {}


def sync_case_folders(root: Path, rows: Sequence[Mapping[str, Any]]) -> list[Path]:
    """Write each row into its case folder where it is missing; returns the case
    folders whose run report is missing or older than one of their rows."""
    places: set[Path] = set()
    for row in rows:
        run = RunFolder(Path(root) / case_folder(str(row.get(CASE_FACTOR)), int(row.get(SEED_FACTOR) or 0)))
        if not (run.root / "run.json").is_file():
            continue
        if not run.result_path(str(row.get("name"))).is_file():  # a crash between the two writes
            run.write_result(row)
        places.add(run.root)
    stale = []
    for place in sorted(places):
        page = place / "report.html"
        newest = max(p.stat().st_mtime for p in (place / "results").glob("*.json"))
        if not page.is_file() or page.stat().st_mtime < newest:
            stale.append(place)
    return stale


def _write_run_report(run_dir: Path) -> None:
    """The case folder's run report; a full disk leaves the rows and says nothing more here
    (the suite's pages say what they have)."""
    from repbench.bench.run import write_report_or_reason

    write_report_or_reason(run_dir)
