"""Score calibration: how well the pose score (``PoseResult.score`` in [0, 1]) predicts correctness.

Correctness is :func:`training.eval.stats.summarise`'s: ``proj_2d_5px`` (2D < 5 px) and ``add_adi_10pct``
(AD{D|I} < 10 % of the diameter).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from training import metrics
from training.eval.scoring import InstanceResult

CALIBRATION_THRESHOLDS: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""Score thresholds ``s`` of :func:`calibration`: coverage and accuracy of the poses with ``score >= s``."""
SCORE_BIN_EDGES: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
"""Edges of the reliability bins of :func:`calibration`: ``[0, 0.1), ..., [0.9, 1.0]`` (the last one closed)."""


def roc_auc(
    scores: Sequence[float] | NDArray[np.float64], positive: Sequence[bool] | NDArray[np.bool_]
) -> float | None:
    """ROC AUC of ``scores`` (N,) for the labels ``positive`` (N,): the probability that a random positive scores
    above a random negative, ties counting half (Mann-Whitney ``U / (n_pos n_neg)`` with mid-ranks).

    1.0: every positive above every negative; 0.0: the reverse; 0.5: constant scores. ``None`` when either
    class is empty.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    pos = np.asarray(positive, dtype=bool).reshape(-1)
    if s.shape != pos.shape:
        raise ValueError(f"{s.size} scores for {pos.size} labels")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite")
    n_pos = int(pos.sum())
    n_neg = pos.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return None
    _, inverse, counts = np.unique(s, return_inverse=True, return_counts=True)
    mid_ranks = np.cumsum(counts) - (counts - 1) / 2.0  # 1-based mean rank of each distinct score
    u = float(mid_ranks[inverse.reshape(-1)][pos].sum()) - n_pos * (n_pos + 1) / 2.0
    return u / (n_pos * n_neg)


def _correct(results: Sequence[InstanceResult]) -> dict[str, NDArray[np.bool_]]:
    """Per instance (N,), whether it counts towards :func:`training.eval.stats.summarise`'s ``proj_2d_5px`` and
    ``add_adi_10pct``: :func:`training.metrics.accuracy` of its own error, with summarise's errors and thresholds,
    is 1."""
    rules = {
        "proj_2d_5px": ([r.proj_2d_px for r in results], metrics.PROJ_2D_THRESHOLD_PX),
        "add_adi_10pct": ([r.add_or_adi_mm / r.diameter_mm for r in results], metrics.ADD_THRESHOLD_DIAMETER),
    }
    return {
        key: np.array([metrics.accuracy([e], threshold) == 1.0 for e in errors], dtype=bool)
        for key, (errors, threshold) in rules.items()
    }


def _rates(correct: dict[str, NDArray[np.bool_]], members: NDArray[np.bool_]) -> dict[str, float | None]:
    """The rates of ``correct`` among ``members`` (N,) bool; ``None`` when there are none."""
    return {key: float(c[members].mean()) if members.any() else None for key, c in correct.items()}


def calibration(
    results: Sequence[InstanceResult],
    thresholds: Sequence[float] = CALIBRATION_THRESHOLDS,
    bin_edges: Sequence[float] = SCORE_BIN_EDGES,
) -> dict[str, Any] | None:
    """How well the pose score (``PoseResult.score`` in [0, 1]) predicts correctness; ``None`` without any pose.

    Correctness is :func:`training.eval.stats.summarise`'s: ``proj_2d_5px`` (2D < 5 px) and ``add_adi_10pct``
    (AD{D|I} < 10 % of the diameter). Keys:

    * ``n_instances``, ``n_poses``;
    * ``roc_auc_proj_2d_5px``: :func:`roc_auc` of the scores vs 2D-5px correctness over the posed instances
      (``None`` when all or none are correct);
    * ``thresholds``: per score threshold ``s`` (``min_score``), the ``n_poses`` with ``score >= s``, their
      ``coverage`` (fraction of all ``n_instances``) and the rates among them (``None`` when there are none);
    * ``bins``: reliability table, per score bin ``[min_score, max_score)`` (the last one closed) its
      ``n_poses``, ``mean_score`` and rates (``None`` for an empty bin).
    """
    scores = np.array([r.pose.score for r in results if r.pose is not None], dtype=np.float64)
    if scores.size == 0:
        return None
    if not np.all((scores >= 0.0) & (scores <= 1.0)):
        raise ValueError(f"pose scores must lie in [0, 1], got {scores[(scores < 0.0) | ~(scores <= 1.0)][:5]}")
    edges = np.asarray(bin_edges, dtype=np.float64)
    if edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin edges must be increasing, at least two, got {list(bin_edges)}")
    correct = _correct([r for r in results if r.pose is not None])
    n = len(results)
    rows: list[dict[str, Any]] = []
    for s in thresholds:
        above = scores >= s
        rows.append({"min_score": float(s), "n_poses": int(above.sum()), "coverage": int(above.sum()) / n})
        rows[-1] |= _rates(correct, above)
    bins: list[dict[str, Any]] = []
    last = edges.size - 2
    for k, (lo, hi) in enumerate(itertools.pairwise(edges.tolist())):
        inside = (scores >= lo) & ((scores < hi) | ((k == last) & (scores <= hi)))
        mean_score = float(scores[inside].mean()) if inside.any() else None
        bins.append({"min_score": lo, "max_score": hi, "n_poses": int(inside.sum()), "mean_score": mean_score})
        bins[-1] |= _rates(correct, inside)
    return {
        "n_instances": n,
        "n_poses": int(scores.size),
        "roc_auc_proj_2d_5px": roc_auc(scores, correct["proj_2d_5px"]),
        "thresholds": rows,
        "bins": bins,
    }
