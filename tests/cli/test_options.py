"""cli/options.py: the one --set grammar, capture resolution and the progress printer."""

from __future__ import annotations

from pathlib import Path

import pytest

from repbench.cli.options import group_sets, resolve_captures
from repbench.cli.progress import ProgressPrinter, result_text
from repbench.core.errors import InputError
from repbench.core.registry import Registry


@pytest.fixture
def registry() -> Registry:
    import _harness_plugins as hp

    from repbench.core.registry import load_registry

    return load_registry(extra_plugins=[hp], entry_points=False)


def test_set_grammar_with_and_without_the_plugin(registry: Registry) -> None:
    one = group_sets(["scale=2", "ball_map.scale=3"], ["ball_map"], registry, "run")
    assert one == {"ball_map": {"scale": "3"}}
    both = group_sets(["ball_map.scale=2"], ["ball_map", "crash_map"], registry, "sweep")
    assert both == {"ball_map": {"scale": "2"}, "crash_map": {}}


@pytest.mark.parametrize(
    ("texts", "message"),
    [
        (["scale=2"], "name the plugin (plugin.param=value) when the run has several"),
        (["ball_map.=2"], "expected plugin.param=value"),
        ([".scale=2"], "expected plugin.param=value"),
        (["scale"], "expected plugin.param=value"),
        (["hang_map.x=1"], "plugin 'hang_map' is not in this run (ball_map, crash_map)"),
        (["nope.x=1"], "unknown plugin 'nope'; available:"),
    ],
)
def test_set_grammar_rejects(registry: Registry, texts: list[str], message: str) -> None:
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        group_sets(texts, ["ball_map", "crash_map"], registry, "run")


def test_captures_or_object_not_both(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not both"):
        resolve_captures(tmp_path, "r2d2.urdf")
    with pytest.raises(InputError, match="no such file or folder"):
        resolve_captures(tmp_path / "absent", None)
    assert resolve_captures(tmp_path, None) == tmp_path.resolve()


def test_result_lines_of_a_run_and_a_sweep() -> None:
    run_ok = {"name": "ball_map", "status": "ok", "psnr": 21.234, "child_wall_s": 3.04}
    assert result_text(run_ok) == "ball_map: ok, PSNR 21.23 (3.0 s)"
    failed = {"name": "hang_map", "status": "failed", "error": "timeout: killed", "child_wall_s": 5.0}
    assert result_text(failed) == "hang_map: FAILED: timeout: killed (5.0 s)"
    collapsed = {"name": "t", "run_id": "b=1", "status": "ok", "sweep_status": "collapsed", "psnr": 3.0}
    assert result_text(collapsed) == "b=1: collapsed, PSNR 3.00 (- s)"


def test_the_printer_off_a_terminal_prints_results_only(capsys: pytest.CaptureFixture[str]) -> None:
    printer = ProgressPrinter("rd")
    printer.tty = False
    printer("plugin", {"name": "ball_map", "index": 1, "total": 2})
    printer("stage", {"name": "ball_map", "stage": "build", "elapsed_s": 1.0})
    printer("row", {"row": {"name": "ball_map", "status": "ok"}, "done": 1, "total": 2})
    printer("start", {"folder": "F", "todo": ["a"], "skipped": ["b"]})
    assert capsys.readouterr().err.splitlines() == [
        "rd: [1/2] ball_map: ok (- s)",
        "rd: sweep folder F: 1 run(s) to do, 1 already finished (skipped)",
    ]


def test_the_printer_on_a_terminal_keeps_one_live_line(capsys: pytest.CaptureFixture[str]) -> None:
    printer = ProgressPrinter()
    printer.tty = True
    printer("plugin", {"name": "ball_map", "index": 2, "total": 3})
    printer("stage", {"name": "ball_map", "stage": "build", "elapsed_s": 4.2})
    # one line rewritten in place, no newline (click drops the clear-line code off a real terminal)
    assert capsys.readouterr().err == "\r[2/3] ball_map: starting\r[2/3] ball_map: build (4 s)"
