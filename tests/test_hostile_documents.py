"""A generated hostile corpus, by kind of value, through every reader of a document repbench
reads (a capture's transforms.json, a scene file, a noise file, a run folder's run.json and
rows): each input gives InputError naming the file, never another exception, within a time
bound, with what it allocates bounded (RLIMIT_DATA in one child process for the whole corpus),
and nothing written into the input folders."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from repbench.core.captures import CaptureSet
from repbench.datasets.formats import save_captures

CHILD = Path(__file__).with_name("_read_child.py")
MEMORY_LIMIT = 1 << 30  # what one input may allocate above the libraries' footprint
SECONDS = 10.0  # per input: a FIFO or a quadratic parse must not hang the reader
MARK = "123456789"

# the kinds of value, as raw JSON text to put where a number, a string or a list goes
NUMBER_KINDS = {
    "int_5000_digits": "7" * 5000,
    "int_10e400": "1" + "0" * 400,
    "float_1e400": "1e400",
    "neg_infinity": "-Infinity",
    "nan": "NaN",
    "string": '"7"',
    "bool": "true",
    "null": "null",
    "deep_900": "[" * 900 + "]" * 900,
}
STRING_KINDS = {"nul": '"a\\u0000b"', "list": '["a"]', "number": "5", "deep_900": "[" * 900 + "]" * 900}


def _capture_docs(folder: Path) -> dict[str, str]:
    doc = (folder / "transforms.json").read_text()
    base = json.loads(doc)
    out = {}
    for field in ("fl_x", "w", "cx"):
        d = dict(base, **{field: int(MARK)})
        out.update({f"{field}_{k}": json.dumps(d).replace(MARK, v) for k, v in NUMBER_KINDS.items()})
    d = json.loads(doc)
    d["frames"][0]["file_path"] = MARK
    out.update({f"file_path_{k}": json.dumps(d).replace(f'"{MARK}"', v) for k, v in STRING_KINDS.items()})
    return out


SPHERE = '{"shape": "sphere", "radius": %s, "position": [0, 0, 0.2]}'
SCENE_DOCS = {f"radius_{k}": '{"bodies": [%s]}' % (SPHERE % v) for k, v in NUMBER_KINDS.items()}
SCENE_DOCS |= {f"source_{k}": f'{{"bodies": [{{"source": {v}}}]}}' for k, v in STRING_KINDS.items()}
NOISE_DOCS = {f"scale_{k}": f'{{"preset": "kinect", "scale": {v}}}' for k, v in NUMBER_KINDS.items()}
NOISE_DOCS |= {f"preset_{k}": f'{{"preset": {v}}}' for k, v in STRING_KINDS.items()}
ROW = '{"name": "p", "status": "ok", "size_bytes": %s}'
RUN_DOCS = {f"size_bytes_{k}": ROW % v for k, v in NUMBER_KINDS.items() if k != "null"}
RUN_DOCS |= {f"name_{k}": f'{{"name": {v}, "status": "ok"}}' for k, v in STRING_KINDS.items()}


def _corpus(root: Path, box: CaptureSet) -> list[tuple[str, Path]]:
    cases: list[tuple[str, Path]] = []
    template = save_captures(box, root / "template")
    for name, text in _capture_docs(template).items():
        folder = root / "captures" / name
        folder.mkdir(parents=True)
        for sub in template.iterdir():  # the images once, linked: the corpus stays small
            (folder / sub.name).symlink_to(sub.resolve()) if sub.name != "transforms.json" else None
        (folder / "transforms.json").write_text(text)
        cases.append(("captures", folder))
    for kind, docs, suffix in (("scene", SCENE_DOCS, ".json"), ("noise", NOISE_DOCS, ".json")):
        for name, text in docs.items():
            path = root / kind / f"{name}{suffix}"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            cases.append((kind, path))
    for name, text in RUN_DOCS.items():
        folder = root / "run" / name
        (folder / "results").mkdir(parents=True)
        (folder / "run.json").write_text("{}")
        (folder / "results" / "p.json").write_text(text)
        cases.append(("run", folder))
    fifo = root / "noise" / "fifo.json"  # a FIFO must not hang the reader
    os.mkfifo(fifo)
    cases.append(("noise", fifo))
    return cases


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.slow
def test_every_reader_refuses_every_kind_by_name(tmp_path: Path, box_captures: CaptureSet) -> None:
    cases = _corpus(tmp_path, box_captures)
    before = _tree(tmp_path)
    args = [f"{kind}={path}" for kind, path in cases]
    done = subprocess.run(
        [sys.executable, str(CHILD), str(MEMORY_LIMIT), *args],
        capture_output=True,
        text=True,
        timeout=SECONDS * 6 + 120,
        check=False,
    )
    lines = {}
    for line in done.stdout.splitlines():
        path, status, seconds, message = line.split("\t", 3)
        lines[path] = (status, float(seconds), ast.literal_eval(message))
    missing = [str(p) for _, p in cases if str(p) not in lines]
    assert not missing, f"no result (child exit {done.returncode}): {missing[:3]}; {done.stderr[-800:]}"
    bad = [(Path(p).name, s, m[:200]) for p, (s, _, m) in lines.items() if s != "input_error"]
    assert not bad, bad
    slow = [(Path(p).name, t) for p, (_, t, _) in lines.items() if t > SECONDS]
    assert not slow, slow
    unnamed = [p for p, (_, _, m) in lines.items() if Path(p).name not in m and "transforms.json" not in m]
    assert not unnamed, unnamed[:3]
    assert _tree(tmp_path) == before  # nothing written beside the inputs
    assert len(cases) > 60


def test_the_corpus_has_every_kind_for_every_reader(tmp_path: Path, box_captures: CaptureSet) -> None:
    kinds: dict[str, Callable[[str], bool]] = {k: (lambda name, k=k: name.endswith(k)) for k in NUMBER_KINDS}
    by_reader: dict[str, set[str]] = {}
    for reader, path in _corpus(tmp_path, box_captures):
        by_reader.setdefault(reader, set()).add(path.stem)
    for reader, names in by_reader.items():
        for kind, has in kinds.items():
            if reader == "run" and kind == "null":
                continue  # a null measurement is legal in a row (not measured)
            assert any(has(n) for n in names), (reader, kind)
