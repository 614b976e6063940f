"""A sweep folder on disk and the words of its rows: factor values, run status, the folder's files.

The lowest part of the sweep: `sweep_report` (tables and figures) and `sweep` (running the
grid) both read and write sweep folders through it. The layout is described in `sweep`.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Generator, Mapping
from pathlib import Path
from typing import Any

from repbench.bench.results import STATUS_NOT_APPLICABLE, ResultRow, encode_row, read_json_object, read_row
from repbench.core.atomic import file_in_the_way, write_json
from repbench.core.errors import InputError

SEED_FACTOR = "seed"
SWEEP_FILE = "sweep.json"
LOCK_FILE = ".sweep.lock"  # held by the one sweep that runs in a folder (filelock)


def format_value(value: Any) -> str:
    """A factor value as run-id and table text: repr for floats (0.0005, 5e-05), lower-case bools."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def run_status(row: Mapping[str, Any], baselines: Mapping[str, float] | None = None) -> str:
    """ok, collapsed, diverged, failed or not_applicable, from the harness row.

    failed: the harness says so (crash, timeout, exception). Otherwise the plugin's own verdict
    (`build_info["status"]`, e.g. tiny_nerf's health check) wins; then a non-finite final loss
    or PSNR means diverged, and the harness's `collapsed` flag or a test PSNR within 0.05 dB
    of a constant prediction's (`baselines`) means collapsed.
    """
    from repbench.core.metrics import is_collapsed

    if row.get("status") == STATUS_NOT_APPLICABLE:
        return STATUS_NOT_APPLICABLE  # the plugin said why it cannot run: done, not failed
    if row.get("status") != "ok":
        return "failed"
    info = row.get("build_info") or {}
    if not isinstance(info, Mapping):
        info = {}
    verdict = info.get("status")
    if verdict in ("collapsed", "diverged"):
        return str(verdict)
    loss, psnr = info.get("final_loss"), row.get("psnr")
    if isinstance(loss, float) and not math.isfinite(loss):
        return "diverged"
    if isinstance(psnr, float) and math.isnan(psnr):
        return "diverged"
    if row.get("collapsed") is True:
        return "collapsed"
    if isinstance(psnr, int | float) and baselines and is_collapsed(float(psnr), dict(baselines)):
        return "collapsed"
    return "ok"


class SweepFolder:
    """Paths and atomic writers of one sweep folder."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    @property
    def info_path(self) -> Path:
        return self.root / SWEEP_FILE

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    def row_path(self, rid: str) -> Path:
        return self.runs_dir / f"{rid}.json"

    def run_dir(self, rid: str) -> Path:
        return self.runs_dir / rid

    def read_info(self) -> dict[str, Any]:
        """sweep.json, or {} when absent.

        Raises:
            InputError: sweep.json is not a JSON object.
        """
        return read_json_object(self.info_path, "a sweep file", missing_ok=True)

    def open(self, info: dict[str, Any]) -> dict[str, Any]:
        """Create the folder or check that it holds this sweep; returns the info written.

        The factors' values are merged with those already recorded, so an extended grid keeps
        the old runs.

        Raises:
            InputError: the folder holds something else, or a sweep with another config key
                (the message names what changed).
        """
        old = self.read_info()
        if not old:
            if self.root.exists() and any(p.name != LOCK_FILE for p in self.root.iterdir()):
                raise InputError(
                    f"{self.root} exists, is not empty and holds no {SWEEP_FILE}; choose another --out"
                )
            try:
                self.runs_dir.mkdir(parents=True, exist_ok=True)
                write_json(self.info_path, info)
            except OSError as exc:  # full or read-only: leave no half-made sweep folder behind
                shutil.rmtree(self.runs_dir, ignore_errors=True)
                raise InputError(
                    f"{self.root}: cannot write the sweep folder ({exc.strerror or exc})"
                ) from None
            return info
        if old.get("key") != info["key"]:
            changed = _diff(old.get("config", {}), info["config"])
            raise InputError(
                f"{self.root} holds a sweep with other settings (key {old.get('key')}, now {info['key']}; "
                f"changed: {changed}); its runs would not be comparable. Use another --out, or leave "
                "--out out to get a folder named for these settings"
            )
        merged = dict(info)
        merged["created"] = old.get("created", info.get("created"))
        factors = {k: list(v) for k, v in (old.get("factors") or {}).items()}
        for name, values in info["factors"].items():
            have = factors.setdefault(name, [])
            have.extend(v for v in values if v not in have)
        merged["factors"] = factors
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        write_json(self.info_path, merged)
        return merged

    @contextlib.contextmanager
    def locked(self) -> Generator[None, None, None]:
        """Hold the folder's lock for a whole sweep, so a second sweep into it stops at once.

        The lock is `filelock`'s (an OS file lock, released when the holder dies, so a killed
        sweep never leaves the folder locked). The folder is created first (it must be a folder).

        Raises:
            InputError: another sweep holds the lock ("another sweep is running in FOLDER"), or
                the folder cannot be made (a file in the way).
        """
        from filelock import FileLock, Timeout

        check_out_path(self.root)
        made = not self.root.exists()
        lock = FileLock(self.root / LOCK_FILE, timeout=0)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            lock.acquire()
        except Timeout:
            raise InputError(
                f"another sweep is running in {self.root}; wait for it to finish (then run this "
                "command again to resume), or choose another --out"
            ) from None
        except OSError as exc:  # a read-only mount, a full disk
            if made:
                shutil.rmtree(self.root, ignore_errors=True)
            raise InputError(f"{self.root}: cannot write the sweep folder ({exc.strerror or exc})") from None
        try:
            yield
        finally:
            lock.release()
            if made and not self.info_path.exists():  # nothing was recorded: no empty folder left
                shutil.rmtree(self.root, ignore_errors=True)

    def write_row(self, row: dict[str, Any]) -> None:
        path = self.row_path(str(row["run_id"]))
        try:
            write_json(path, encode_row(row))  # atomic: a full disk leaves no half row
        except OSError as exc:
            raise InputError(
                f"{path}: cannot write the run's row ({exc.strerror or exc}); the finished runs are "
                "kept: free some space and run the same command again to resume"
            ) from None

    def read_rows(self) -> list[ResultRow]:
        """Every finished run's row, by run id.

        Raises:
            InputError: a row file that is not JSON (named).
        """
        if not self.runs_dir.is_dir():
            return []
        return [read_row(p, "a run result") for p in sorted(self.runs_dir.glob("*.json"))]

    def finished_ids(self, *, include_failed: bool = True) -> set[str]:
        """Run ids that have a row (those that failed too, unless `include_failed` is False)."""
        # a not-applicable run is done: running it again would give the same answer
        done = ("ok", STATUS_NOT_APPLICABLE)
        return {str(r.get("run_id")) for r in self.read_rows() if include_failed or r.get("status") in done}


def check_out_path(root: Path) -> None:
    """Refuse a sweep folder that is a file or lies under one (mkdir would raise a raw OSError).

    Raises:
        InputError: naming the file in the way.
    """
    root = Path(root)
    p = file_in_the_way(root)
    if p is not None:
        what = "is a file" if p == root else f"lies under {p}, which is a file"
        raise InputError(f"--out {root}: {what}, not a folder; choose another --out")


def _diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> str:
    """The keys whose values differ, as "a.b: old -> new" text."""
    parts = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            sub = _diff(a, b, f"{prefix}{key}.")
            if sub:
                parts.append(sub)
        elif a != b:
            parts.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return "; ".join(parts)
