"""Where a model's 2D error comes from: its corner peaks split into a shift, a scale and a residual.

On the ground-truth regions of held-out renders, the 8 corner points a pose was solved with (the heatmap peaks,
``PoseResult.corners_2d``) are compared with the true projected corners ``x_i`` (of the ground-truth pose
equivalent under the object's symmetries that is closest to the estimate, as ``patchpose eval`` measures 2D).
The least-squares fit ``p_i ~ c + d + s (x_i - c)`` (``c`` the true corners' centroid) splits each image's peak
errors into

- a **shift** ``d`` (px): the whole box displaced,
- a **scale** ``s - 1``: the box too big or too small about its centre (what a depth error looks like; the
  rescaled pass, ``service/rescale.py``, targets its bias),
- a **residual** (px, mean over the corners): what no shift and scale explain, the box's shape wrong,

and prints their quartiles beside the pose's 2D reprojection error, for the single pass, the rescaled pass and
(for a model with a corner noise calibration, ``service/corner_noise.py``) the rescaled pass with the corners
weighted by it; then each configuration's median corner error at each depth rank under the true pose (0 = the
corner farthest from the camera), the error that calibration measures::

    python bench/corner_errors.py --dataset data/box_test --split test --models models --objects box --limit 60

A model whose scale term dominates needs a better scale (rescaling, calibration); one whose residual dominates
needs more precise heatmaps.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.corner_noise import median_error_by_rank
from service.model import MODEL_FILE, OnnxModel
from service.pipeline.config import PAPER
from service.pipeline.estimator import PoseEstimator
from training.bop import BopDataset
from training.eval.run import gt_region_poses
from training.eval.scoring import corner_match, model_points, symmetry_transforms
from training.metrics import proj_2d_error

QUANTILES = (25, 50, 75)

PASSES = {
    "single": PAPER,
    "rescaled": replace(PAPER, rescale=True),
    "rescaled, weighted": replace(PAPER, rescale=True, weighted_pnp=True),
}
"""The estimator configurations measured, by label (each where the model carries what it needs)."""


@dataclass(frozen=True)
class CornerFit:
    """One image's corner errors: ``shift`` (2,) px, relative ``scale`` error, mean ``residual`` px."""

    shift: NDArray[np.float64]
    scale: float
    residual: float


def similarity_fit(corners_est: ArrayLike, corners_gt: ArrayLike) -> CornerFit:
    """Least-squares ``corners_est ~ c + shift + (1 + scale) (corners_gt - c)``, ``c`` the centroid of ``corners_gt``.

    Args:
        corners_est: (N, 2) px, the estimated corner points.
        corners_gt: (N, 2) px, the true projected corners (not all at one point).
    """
    est = np.asarray(corners_est, dtype=np.float64)
    gt = np.asarray(corners_gt, dtype=np.float64)
    c = gt.mean(axis=0)
    g = gt - c
    e = est - c
    shift = e.mean(axis=0)  # the centred g sums to zero, so shift and scale decouple
    s = float(((e - shift) * g).sum() / (g * g).sum())
    residual = e - shift - s * g
    return CornerFit(shift=shift, scale=s - 1.0, residual=float(np.linalg.norm(residual, axis=1).mean()))


@dataclass(frozen=True)
class Row:
    """One pose: its 2D error, its corner fit, its 8 corner errors (px) and their depth ranks under the true pose."""

    proj_2d_px: float
    fit: CornerFit
    corner_px: NDArray[np.float64]
    ranks: NDArray[np.int64]


def measure(estimator: PoseEstimator, dataset: BopDataset, limit: int | None, seed: int = 0) -> tuple[list[Row], int]:
    """:func:`similarity_fit` and the 2D error of each visible instance's pose (GT region); and the failures."""
    meta = estimator.meta
    corners_3d = meta.corners_3d()
    pts = model_points(dataset.model_path(meta.obj_id), 2000)
    symmetries = symmetry_transforms(dataset, meta.obj_id)
    rows: list[Row] = []
    failures = 0
    for frame, inst, p in gt_region_poses(estimator, dataset, seed=seed, limit=limit):
        if p is None:
            failures += 1
            continue
        m = corner_match(p, inst, corners_3d, pts, frame.K, symmetries)
        e2d = proj_2d_error(p.R_m2c, p.t_m2c, m.R_gt, m.t_gt, pts, frame.K)
        rows.append(Row(e2d, similarity_fit(p.corners_2d, m.gt_2d), m.error_px, m.ranks))
    return rows, failures


def summary_line(label: str, rows: Sequence[Row], failures: int) -> str:
    """A Markdown row: 2D < 5 px, then the quartiles of the 2D error, |shift|, scale - 1 and the residual."""
    cols = {
        "2D error (px)": [r.proj_2d_px for r in rows],
        "|shift| (px)": [float(np.linalg.norm(r.fit.shift)) for r in rows],
        "scale - 1 (%)": [100 * r.fit.scale for r in rows],
        "residual (px)": [r.fit.residual for r in rows],
    }
    n = len(rows) + failures
    ok = sum(r.proj_2d_px < 5.0 for r in rows) / n if n else float("nan")
    cells = [" / ".join(f"{q:.1f}" for q in np.percentile(v, QUANTILES)) if v else "-" for v in cols.values()]
    return f"| {label} | {n} | {ok:.2f} | " + " | ".join(cells) + " |"


def rank_line(label: str, rows: Sequence[Row]) -> str:
    """A Markdown row: the median corner error (px) at each depth rank, farthest first (``-`` without poses)."""
    if not rows:
        return f"| {label} | " + " | ".join("-" * 8) + " |"
    medians = median_error_by_rank([r.corner_px for r in rows], [r.ranks for r in rows])
    return f"| {label} | " + " | ".join(f"{m:.1f}" for m in medians) + " |"


RANK_HEADER = (
    "| model, pass | rank 0 (farthest) | 1 | 2 | 3 | 4 | 5 | 6 | 7 (nearest) |\n"
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)

HEADER = (
    "| model, pass | instances | 2D < 5 px | 2D error (px) | |shift| (px) | scale - 1 (%) | residual (px) |\n"
    "|---|---:|---:|---:|---:|---:|---:|"
)


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--models", type=Path, required=True)
    p.add_argument("--objects", nargs="+", required=True, help="model directory names under --models")
    p.add_argument("--limit", type=int, default=None, help="first N frames")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(list(argv))
    dataset = BopDataset(args.dataset, args.split)
    print(f"quartiles (25 / 50 / 75 %) per image, ground-truth region, {args.dataset} {args.split}\n")
    print(HEADER)
    by_rank: list[str] = []
    for name in args.objects:
        model = OnnxModel.load(args.models / name / MODEL_FILE)
        for label, wanted in PASSES.items():
            config = wanted.for_model(model.meta)
            if config != wanted:
                continue  # a model without the calibration a pass needs
            rows, failures = measure(PoseEstimator(model.meta, model.predict, config), dataset, args.limit, args.seed)
            print(summary_line(f"{name}, {label}", rows, failures))
            by_rank.append(rank_line(f"{name}, {label}", rows))
    print("\nmedian corner error (px) by depth rank under the true pose\n")
    print(RANK_HEADER)
    print("\n".join(by_rank))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
