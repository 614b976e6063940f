"""bench.online_run: one plugin streamed under both clocks, its series file and batch comparison."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from repbench.bench.harness.online import OnlineOptions, measure_online, not_online
from repbench.bench.report.online import batch_table, figure_curves, latency_table, markdown_section
from repbench.core import registry as _registry
from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError


@pytest.fixture(scope="module")
def path_captures() -> CaptureSet:
    """16 views of 40x30 of a box, stamped 0.1 s apart (a 10 Hz path)."""
    caps = analytic_captures("box", size=0.4, views=16, width=40, height=30)
    caps.timestamps = np.arange(16) * 0.1
    return caps


def test_tsdf_streamed_under_both_clocks_matches_its_batch_map(
    path_captures: CaptureSet, tmp_path: Path
) -> None:
    cls = _registry.load_registry().get("tsdf")
    stages: list[str] = []
    out: dict[str, object] = {}
    rep = measure_online(
        cls,
        cls.Params(),
        path_captures,
        tmp_path,
        OnlineOptions(checkpoint_frames=4, fps=1.0),
        out,
        stages.append,
    )
    assert stages == ["stream fast", "stream realtime", "batch baseline"]
    online = out["online"]
    assert isinstance(online, dict)
    n = len(path_captures.train)
    # at 1 Hz a TSDF keeps up: no frame dropped, the same map as integrating every frame
    assert online["fast"]["frames_kept"] == online["realtime"]["frames_kept"] == n
    assert online["realtime"]["kept_fraction"] == 1.0
    # integrating every train frame is the batch map: no difference in any headline metric
    assert online["delta"] and all(abs(v) < 1e-9 for v in online["delta"].values()), online["delta"]
    series = json.loads((tmp_path / online["series_file"]).read_text())
    assert [c["frames"] for c in series["fast"]["checkpoints"]] == [4, 8, n][
        : len(series["fast"]["checkpoints"])
    ]
    assert len(series["realtime"]["frames"]) == n and series["realtime"]["dropped"] == []
    # the first query after new frames is timed at every checkpoint (tsdf derives its blocks then)
    assert all(c["ready_s"] > 0 for c in series["fast"]["checkpoints"])
    assert online["fast"]["ready_median_s"] > 0
    csv_lines = (tmp_path / online["series_file"]).with_suffix(".csv").read_text().splitlines()
    assert csv_lines[0].startswith("clock,view,arrival_s") and len(csv_lines) == 1 + 2 * n
    assert csv_lines[1].startswith(f"fast,{series['fast']['frames'][0]['view']},")
    assert rep.query(path_captures.bounds.mean(0, keepdims=True)).shape == (1,)
    row = {"name": "tsdf", **out}
    assert latency_table([row])[1][0][:3] == ["tsdf", "fast", f"{n}/{n}"]
    assert batch_table([row])[1][0][0] == "tsdf"
    assert figure_curves(tmp_path, [row], tmp_path / "curves.png") is not None
    assert markdown_section([row])[0] == "## Online mapping"


def test_a_plugin_without_the_capability_says_why() -> None:
    reg = _registry.load_registry()
    assert not_online(reg.get("tsdf")) is None
    reason = not_online(reg.get("tiny_nerf"))
    assert reason is not None and reason.startswith("no online mode")


@pytest.mark.parametrize("clocks", [(), ("fast", "fast"), ("slow",)])
def test_clocks_are_checked(clocks: tuple[str, ...]) -> None:
    with pytest.raises(InputError, match="online clocks"):
        OnlineOptions(clocks=clocks)  # type: ignore[arg-type]
