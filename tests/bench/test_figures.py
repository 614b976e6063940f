"""The size-against-quality panels' log axis: short tick labels that never overprint."""

from __future__ import annotations

import itertools

import pytest

from repbench.bench.report.figures import pyplot, style_size_axes


@pytest.mark.parametrize(("lo", "hi"), [(0.33, 0.42), (0.28, 0.48), (0.12, 0.9), (1e-3, 30.0)])
def test_size_axis_labels_are_decimal_and_do_not_overlap(lo: float, hi: float) -> None:
    plt = pyplot()
    # one panel of the run report's Pareto figure (6 inches wide, `report.figure_pareto`)
    fig, ax = plt.subplots(figsize=(6.0, 4.2), layout="constrained")
    try:
        ax.scatter([lo, hi], [1.0, 2.0])
        style_size_axes(ax, "quality")
        ax.margins(x=0.2)
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        ticks = [*ax.xaxis.get_major_ticks(), *ax.xaxis.get_minor_ticks()]
        labels = [t.label1 for t in ticks if t.label1.get_visible() and t.label1.get_text()]
        left, right = ax.get_xlim()
        shown = [lab for lab in labels if left <= lab.get_position()[0] <= right]
        assert len(shown) >= 2, [lab.get_text() for lab in shown]  # the axis still reads
        for lab in shown:
            text = lab.get_text()
            assert "10^" not in text and float(text) == pytest.approx(lab.get_position()[0]), text
        boxes = sorted((lab.get_window_extent(renderer) for lab in shown), key=lambda b: b.x0)
        for a, b in itertools.pairwise(boxes):
            assert a.x1 <= b.x0, "tick labels overprint"
    finally:
        plt.close(fig)
