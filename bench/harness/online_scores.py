"""Anytime quality of an online map: what a checkpoint of `bench.streaming.feed` measures.

At a checkpoint the map has seen only the frames integrated so far, so its geometry is scored
twice: against the ground-truth surface those frames could see ("fscore_seen", the fair
figure for a map that is still growing) and against everything the whole path sees
("fscore", the same reference as a batch row). Held-out PSNR uses a fixed subset of the test
views, and the distance error a fixed set of query points, so checkpoints compare with each
other.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core import metrics
from repbench.core.captures import CaptureSet
from repbench.core.representation import Distance, HasSurface, Renderable
from repbench.core.visibility import visible_mask


@dataclass(frozen=True)
class CheckpointOptions:
    """What a checkpoint measures and how much of it.

    Attributes:
        test_views: at most this many test views are rendered (evenly spaced over the split).
        surface_points: points sampled from the map's surface for the F-score.
        gt_points: at most this many ground-truth points as the F-score's reference.
        distance_points: query points of the distance error (0: not measured).
        fscore_fraction: the F-score threshold as a fraction of the ground truth's diagonal.
        seed: fixes every random subset.
    """

    test_views: int = 4
    surface_points: int = 20_000
    gt_points: int = 20_000
    distance_points: int = 20_000
    fscore_fraction: float = 0.01
    seed: int = 0


class SeenSurface:
    """Which ground-truth surface samples the frames integrated so far could see.

    The reference is the capture's visible points (what the whole path sees), at most
    `gt_points` of them; each frame's visibility of them is ray cast once, when first asked
    (`core.visibility`, the capture's own rule, with the ground plane where the capture has one).
    """

    def __init__(self, captures: CaptureSet, gt_points: int, seed: int) -> None:
        gt = captures.ground_truth
        assert gt is not None
        visible = gt.visible_points
        source = visible if visible is not None and len(visible) else gt.surface_points
        ref = np.asarray(source, dtype=np.float64)
        if len(ref) > gt_points:
            ref = ref[np.random.default_rng(seed).choice(len(ref), gt_points, replace=False)]
        self.points: NDArray[np.float64] = ref
        self._captures = captures
        ground = captures.metadata.get("visibility", {}).get("ground_occludes", False)
        self._ground_z = 0.0 if ground else None
        self._masks: dict[int, NDArray[np.bool_]] = {}

    def seen(self, views: Sequence[int]) -> NDArray[np.float64]:
        """(K, 3) the reference points at least one of `views` sees."""
        keep = np.zeros(len(self.points), bool)
        gt = self._captures.ground_truth
        assert gt is not None
        for v in views:
            if v not in self._masks:
                cam = self._captures.cameras[v]
                self._masks[v] = visible_mask(
                    self.points, gt.vertices, gt.faces, [cam], ground_z=self._ground_z
                )
            keep |= self._masks[v]
        return self.points[keep]


class CheckpointScorer:
    """Scores a growing map: `scorer(rep, views_integrated) -> {metric: value}`.

    Keys: "psnr" (mean per-view dB over the chosen test views), "fscore_seen" and "recall_seen"
    (against the surface the integrated frames see; None before any surface is seen),
    "fscore" (against the whole path's visible surface), "distance_mae" (metres, against the
    exact distance), "size_bytes". A capability the map lacks leaves its keys out.
    """

    def __init__(self, captures: CaptureSet, options: CheckpointOptions) -> None:
        self.captures = captures
        self.options = options
        self.views = _spread(captures.test, options.test_views)
        gt = captures.ground_truth
        self.surface = SeenSurface(captures, options.gt_points, options.seed) if gt is not None else None
        self.threshold = options.fscore_fraction * gt.diagonal if gt is not None else math.nan
        self._distance_points: NDArray[np.float64] | None = None
        self._distance_truth: NDArray[np.float64] | None = None

    def with_test_views(self, n: int) -> CheckpointScorer:
        """The same scorer on `n` evenly spaced test views, sharing this one's ray-cast
        visibility and distance references (what was computed for one is not computed again)."""
        other = copy.copy(self)
        other.views = _spread(self.captures.test, n)
        return other

    def __call__(self, rep: Any, views: list[int]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if isinstance(rep, Renderable) and len(self.views):
            out["psnr"] = self._psnr(rep)
        if isinstance(rep, HasSurface) and self.surface is not None:
            out.update(self._geometry(rep, views))
        if isinstance(rep, Distance) and self.surface is not None and self.options.distance_points:
            out["distance_mae"] = self._distance_mae(rep)
        return out

    def _psnr(self, rep: Any) -> float:
        preds, targets = [], []
        for i in self.views.tolist():
            rgb, _depth = rep.render(self.captures.cameras[i])
            preds.append(np.asarray(rgb, np.float32))
            targets.append(self.captures.target_rgb(i))
        return float(np.mean(metrics.psnr_per_view(np.stack(preds), np.stack(targets))))

    def _geometry(self, rep: Any, views: list[int]) -> dict[str, Any]:
        assert self.surface is not None
        pred = np.asarray(rep.surface_points(self.options.surface_points), np.float64).reshape(-1, 3)
        seen = self.surface.seen(views)
        out: dict[str, Any] = {"seen_points": len(seen)}
        if len(pred) == 0:
            # an empty map has no precision to speak of; its recall of anything seen is 0
            out.update(
                fscore=0.0, fscore_seen=0.0 if len(seen) else None, recall_seen=0.0 if len(seen) else None
            )
            return out
        out["fscore"] = metrics.fscore(pred, self.surface.points, self.threshold)["fscore"]
        if len(seen):
            f = metrics.fscore(pred, seen, self.threshold)
            out.update(fscore_seen=f["fscore"], recall_seen=f["recall"])
        else:
            out.update(fscore_seen=None, recall_seen=None)
        return out

    def _distance_mae(self, rep: Any) -> float | None:
        from repbench.bench.harness.distance import distance_errors, distance_query_points, true_distance

        gt = self.captures.ground_truth
        assert gt is not None
        if self._distance_points is None:
            # seed + 2, as the batch row's distance points
            self._distance_points = distance_query_points(
                gt, self.captures.bounds, self.options.distance_points, self.options.seed + 2
            )
            self._distance_truth = true_distance(gt, self._distance_points)
        assert self._distance_truth is not None
        d = np.asarray(rep.distance(self._distance_points), np.float64)
        mae: float | None = distance_errors(d, self._distance_truth)["distance_mae"]
        return mae


def _spread(views: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """At most `n` of `views`, evenly spaced over them (first and last included)."""
    k = min(n, len(views))
    return views[np.linspace(0, len(views) - 1, k).round().astype(int)] if k else views[:0]
