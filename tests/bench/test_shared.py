"""What the run and sweep reports share: the Markdown table writer, the size-against-quality
figure's units, the JSON-object reader, the --set params and the CUDA check's reasons."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.report import run_report as report
from repbench.bench.report import sweep_report
from repbench.bench.report.tables import Link, markdown_table
from repbench.bench.results import RunFolder, read_json_object
from repbench.bench.sweep_folder import SweepFolder
from repbench.core.errors import InputError


def test_markdown_table_escapes_pipes_and_links() -> None:
    text = markdown_table(["a", "b|c"], [["x|y", Link("map file", "maps/a b.ply")], ["two\nlines", "-"]])
    assert text.splitlines() == [
        "| a | b\\|c |",
        "|---|---|",
        "| x\\|y | [map file](maps/a%20b.ply) |",
        "| two lines | - |",
    ]


def _panels(monkeypatch: pytest.MonkeyPatch, module: Any) -> list[dict[str, Any]]:
    """Record each axes' labels and plotted points when `module` saves a figure."""
    seen: list[dict[str, Any]] = []
    real = module.save_figure

    def keep(fig: Any, path: Path) -> Path:
        for ax in fig.axes:
            xs = [x for line in ax.lines for x in line.get_xdata()]
            xs += [x for coll in ax.collections for x, _ in coll.get_offsets()]
            ys = [y for line in ax.lines for y in line.get_ydata()]
            ys += [y for coll in ax.collections for _, y in coll.get_offsets()]
            seen.append({"x": ax.get_xlabel(), "y": ax.get_ylabel(), "xs": xs, "ys": ys})
        return real(fig, path)

    monkeypatch.setattr(module, "save_figure", keep)
    return seen


def test_run_and_sweep_size_quality_figures_share_units(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    row = {
        "name": "m",
        "status": "ok",
        "size_bytes": 2_000_000,
        "psnr": 20.0,
        "chamfer_l1": 0.004,
        "distance_mae": 0.005,
    }
    pareto = _panels(monkeypatch, report)
    assert report.figure_pareto([row], tmp_path / "p.png") is not None
    curves = _panels(monkeypatch, sweep_report)
    assert sweep_report.figure_rate_distortion({"m": [row]}, tmp_path / "rd.png") is not None
    assert [(p["x"], p["y"]) for p in pareto] == [(p["x"], p["y"]) for p in curves]
    assert [p["y"] for p in curves] == [
        "PSNR, dB (higher is better)",
        "Chamfer-L1, mm (lower is better)",
        "distance MAE, mm (lower is better)",
    ]
    # 2 MB across; 20 dB, 4 mm and 5 mm up, in both
    for panels in (pareto, curves):
        assert [(p["xs"], p["ys"]) for p in panels] == [([2.0], [20.0]), ([2.0], [4.0]), ([2.0], [5.0])]


@pytest.mark.parametrize("text", ["[1, 2]", '"text"', "{not json", ""])
def test_a_sweep_row_that_is_not_an_object_is_named(tmp_path: Path, text: str) -> None:
    folder = SweepFolder(tmp_path)
    folder.runs_dir.mkdir(parents=True)
    bad = folder.runs_dir / "b=1.json"
    bad.write_text(text)
    with pytest.raises(InputError, match=f"{bad}: not a run result"):
        folder.read_rows()


def test_one_reader_for_run_sweep_and_environment_files(tmp_path: Path) -> None:
    (tmp_path / "run.json").write_text(json.dumps({"profile": "quick"}))
    (tmp_path / "environment.json").write_text("[]")
    folder = RunFolder(tmp_path)
    assert folder.read_run_info() == {"profile": "quick"}
    with pytest.raises(
        InputError, match=r"environment.json: not an environment file .expected a JSON object, got list"
    ):
        folder.read_environment()
    assert read_json_object(tmp_path / "absent.json", "a file", missing_ok=True) == {}
    with pytest.raises(InputError, match=r"absent.json: not a file .cannot read"):
        read_json_object(tmp_path / "absent.json", "a file")
    (tmp_path / "sweep.json").write_bytes(b"\xff\xfe")
    with pytest.raises(InputError, match=r"sweep.json: not a sweep file .not UTF-8"):
        SweepFolder(tmp_path).read_info()
