"""The progress printer of `repbench run` and `repbench sweep`, on stderr.

Both bench calls report through one `on_event(kind, data)` callback (`bench.run.Event`,
`bench.sweeps.grid.Event`); this prints it. A plugin's stages are one live line on a terminal (and
nothing when stderr is not one); a finished plugin or run is a line of its own either way:
"[2/5] point_cloud: ok, PSNR 22.64 (3.1 s)".
"""

from __future__ import annotations

import sys
from typing import Any

import click

from repbench.core.metrics import format_metric

_CLEAR = "\r\033[K"  # back to the line's start and clear it (a terminal's live line)


class ProgressPrinter:
    """`on_event` of `run_benchmark` and `run_sweep`: live stage lines and one line per result.

    Args:
        label: put before every line (the plugin of one of several sweeps), "" for none.
    """

    def __init__(self, label: str = "") -> None:
        self.prefix = f"{label}: " if label else ""
        self.tty = sys.stderr.isatty()
        self.position = ""  # "[index/total] " of the plugin building now

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if kind == "plugin":
            self.position = f"[{data['index']}/{data['total']}] "
            self._live(f"{data['name']}: starting")
        elif kind == "stage":
            self._live(f"{data['name']}: {data['stage']} ({data['elapsed_s']:.0f} s)")
        elif kind == "start":
            skipped = len(data["skipped"])
            note = f", {skipped} already finished (skipped)" if skipped else ""
            self._line(f"sweep folder {data['folder']}: {len(data['todo'])} run(s) to do{note}")
        elif kind == "row":
            self._line(f"[{data['done']}/{data['total']}] {result_text(data['row'])}")

    def _live(self, text: str) -> None:
        if self.tty:
            click.echo(f"{_CLEAR}{self.prefix}{self.position}{text}", err=True, nl=False)

    def _line(self, text: str) -> None:
        click.echo(f"{_CLEAR if self.tty else ''}{self.prefix}{text}", err=True)


def result_text(row: dict[str, Any]) -> str:
    """A finished row as "name: status, PSNR dB (seconds)", "name: FAILED: why (seconds)".

    A sweep's row is named by its run id and judged by its sweep status (ok, collapsed,
    diverged, failed); a run's by the plugin and the harness's status.
    """
    name = row.get("run_id") or row.get("name")
    status = row.get("sweep_status") or row.get("status")
    # a sweep run fails exactly when its harness row does (`run_status`)
    what = f"FAILED: {row.get('error')}" if row.get("status") != "ok" else str(status)
    if row.get("status") == "not_applicable":
        what = f"not applicable: {row.get('reason')}"
    psnr = f", PSNR {format_metric(row['psnr'], 2)}" if row.get("psnr") is not None else ""
    return f"{name}: {what}{psnr} ({format_metric(row.get('child_wall_s'), 1)} s)"
