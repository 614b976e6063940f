"""Run folders of the wrong shape (hand-edited or from another tool) through the schema layer
(repbench.bench.run_schema): refused with the file and the field's JSON path, exit 2 from
`repbench report`, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from repbench.bench.results import RunFolder
from repbench.cli.main import main
from repbench.core.errors import InputError

GOOD_ROW = {"name": "point_cloud", "status": "ok", "size_bytes": 1000, "psnr": 25.0, "infinite": []}


def _folder(
    tmp_path: Path, run: dict[str, Any] | None = None, row: Any = GOOD_ROW, raw: str | None = None
) -> Path:
    root = tmp_path / "run"
    (root / "results").mkdir(parents=True)
    (root / "run.json").write_text(
        json.dumps(run if run is not None else {"profile": "smoke", "plugins": []})
    )
    (root / "results" / "point_cloud.json").write_text(raw if raw is not None else json.dumps(row))
    return root


def test_a_good_folder_reads(tmp_path: Path) -> None:
    perfect = {**GOOD_ROW, "psnr": None, "psnr_pooled": None, "infinite": ["psnr", "psnr_pooled"]}
    folder = RunFolder(_folder(tmp_path, row=perfect))
    assert folder.read_run_info()["profile"] == "smoke"
    row = folder.read_rows()[0]
    assert row["psnr"] == row["psnr_pooled"] == float("inf")  # the encoded infinities come back


@pytest.mark.parametrize(
    ("run", "message"),
    [
        ({"plugins": "x"}, r"run\.json: plugins: input should be a valid list \(got 'x'\)"),
        ({"captures": 5}, r"run\.json: captures: input should be a valid dictionary \(got 5\)"),
        ({"plugins": [{"params": {}}]}, r"run\.json: plugins\[0\]\.name: field required"),
        ({"interrupted": "no"}, r"run\.json: interrupted: input should be a valid boolean"),
    ],
)
def test_a_bad_run_json_is_refused_by_field(tmp_path: Path, run: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        RunFolder(_folder(tmp_path, run=run)).read_run_info()


@pytest.mark.parametrize(
    ("row", "raw", "message"),
    [
        ({}, None, r"point_cloud\.json: name: field required \(and 1 more\)"),
        (
            {**GOOD_ROW, "name": None},
            None,
            r"point_cloud\.json: name: input should be a valid string \(got None\)",
        ),
        (
            None,
            '{"name": "p", "status": "ok", "size_bytes": -Infinity}',
            r"size_bytes: input should be a valid integer \(got -inf\)",
        ),
        (
            {**GOOD_ROW, "status": "great"},
            None,
            r"status: input should be 'ok', 'failed' or 'not_applicable'",
        ),
        ({**GOOD_ROW, "fscore": 7}, None, r"fscore: input should be less than or equal to 1"),
        (
            None,
            '{"name": "p", "status": "ok", "build_s": %s}' % ("9" * 5000),
            r"not valid JSON \(number out of range",
        ),
    ],
)
def test_a_bad_row_is_refused_by_field(tmp_path: Path, row: Any, raw: str | None, message: str) -> None:
    with pytest.raises(InputError, match=message):
        RunFolder(_folder(tmp_path, row=row, raw=raw)).read_rows()


def test_report_of_a_bad_folder_exits_2_naming_the_field(tmp_path: Path) -> None:
    root = _folder(tmp_path, row={**GOOD_ROW, "name": None})
    res = CliRunner().invoke(main, ["report", str(root)])
    assert res.exit_code == 2, res.output
    assert "name: input should be a valid string" in res.output and "Traceback" not in res.output
    assert not (root / "report.html").exists()


def test_a_render_whose_header_claims_60000_pixels_is_refused_by_name(tmp_path: Path) -> None:
    import struct
    import zlib

    from repbench.bench.report.run_report import _render_image

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    # a valid PNG signature and header of 60000x60000 RGB, a tiny (wrong) body
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(b"\x00" * 10)) + chunk(b"IEND", b"")
    path = tmp_path / "view_0.png"
    path.write_bytes(png)
    with pytest.raises(
        InputError,
        match=r"view_0\.png: a render larger than the 4096x4096 a capture holds \(Image size \(3600000000 pixels\)",
    ):
        _render_image(path)
    path.write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"view_0\.png: not a readable render"):
        _render_image(path)
