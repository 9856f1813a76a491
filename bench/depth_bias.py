"""The relative depth error of ``patchpose eval`` runs against the true distance: table and scatter plot.

For every pose of a run's ``results.csv`` matched to its ground truth (first instance of the object in the
frame) the error ``|t_est| / |t_gt| - 1``; per run the median, the quartiles, the correlation with the true
``|t_gt|`` and the median per distance bin, and a scatter of the error against the distance, a panel per
run label::

    python bench/depth_bias.py --dataset data/can_test --split test --runs runs/eval_can_test runs/eval_rs_can_test \
        --labels "single pass" rescaled --out docs/benchmark/depth_bias_can.png

It is the diagnosis behind the rescaled pass (``service/rescale.py``): a single pass of the bundled models
overestimates ``|t|`` more the nearer the object is.

Beside each run's AD{D|I} < 10 % rate (ADI for symmetric objects, over the matched poses) it prints the rate the
same poses would reach with their translation rescaled to the true distance (``t * |t_gt| / |t_est|``: the same
rotation and viewing ray): what is left of the 3D error once the distance is right. For the bundled models it is
0.94-0.99 on their unoccluded test renders (against 0.11-0.48 as estimated): their AD{D|I} misses are distance errors.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from training.bop import BopDataset
from training.eval.results_csv import RESULTS_FILE
from training.eval.scoring import model_points
from training.metrics import adi_or_add, relative_depth_error
from training.symmetry import object_symmetry

ADD_THRESHOLD = 0.1
"""AD{D|I} threshold, fraction of the object's diameter."""
MAX_MODEL_POINTS = 2000

BIN_EDGES_MM = (0.0, 650.0, 760.0, 870.0, 1e9)


@dataclass(frozen=True)
class DepthErrors:
    """True distances ``|t_gt|`` (N,) mm and relative errors ``|t_est| / |t_gt| - 1`` (N,) of one run, and whether
    each pose's AD{D|I} is below ``ADD_THRESHOLD`` of the diameter (N,) as estimated and with ``|t|`` made true."""

    distance_mm: NDArray[np.float64]
    relative: NDArray[np.float64]
    add_ok: NDArray[np.bool_]
    add_ok_true_distance: NDArray[np.bool_]

    def summary(self) -> dict[str, float]:
        q25, q50, q75 = np.percentile(self.relative, [25, 50, 75])
        out = {"n": float(len(self.relative)), "median": float(q50), "p25": float(q25), "p75": float(q75)}
        out["median_abs"] = float(np.median(np.abs(self.relative)))
        out["add_rate"] = float(self.add_ok.mean())
        out["add_rate_true_distance"] = float(self.add_ok_true_distance.mean())
        out["corr_with_distance"] = float(np.corrcoef(self.relative, self.distance_mm)[0, 1])
        for lo, hi in itertools.pairwise(BIN_EDGES_MM):
            sel = (self.distance_mm >= lo) & (self.distance_mm < hi)
            out[f"median_{lo:.0f}_{min(hi, 9999):.0f}"] = float(np.median(self.relative[sel])) if sel.any() else np.nan
        return out


def depth_errors(results_csv: Path, dataset: BopDataset) -> DepthErrors:
    """The run's poses matched to the first ground-truth instance of their object in their frame."""
    truth = {
        (f.scene_id, f.im_id, inst.obj_id): inst
        for f in dataset.frames()
        for inst in reversed(f.instances)  # reversed: the first instance of an object wins
    }
    points: dict[int, NDArray[np.float64]] = {}
    dist, rel, ok, ok_true = [], [], [], []
    with Path(results_csv).open() as fh:
        for row in csv.DictReader(fh):
            obj_id = int(row["obj_id"])
            gt = truth.get((int(row["scene_id"]), int(row["im_id"]), obj_id))
            if gt is None:
                continue
            if obj_id not in points:
                points[obj_id] = model_points(dataset.model_path(obj_id), MAX_MODEL_POINTS)
            info = dataset.models_info[obj_id]
            symmetric = object_symmetry(info).kind != "none"  # as the exported metadata's symmetry says
            R = np.array([float(v) for v in row["R"].split()]).reshape(3, 3)
            t = np.array([float(v) for v in row["t"].split()])
            limit = ADD_THRESHOLD * info.diameter_mm
            t_true = t * (np.linalg.norm(gt.t_m2c) / np.linalg.norm(t))
            dist.append(float(np.linalg.norm(gt.t_m2c)))
            rel.append(relative_depth_error(t, gt.t_m2c))
            ok.append(adi_or_add(symmetric, R, t, gt.R_m2c, gt.t_m2c, points[obj_id]) < limit)
            ok_true.append(adi_or_add(symmetric, R, t_true, gt.R_m2c, gt.t_m2c, points[obj_id]) < limit)
    if not rel:
        raise ValueError(f"{results_csv}: no pose matches the ground truth of {dataset.root}")
    return DepthErrors(np.asarray(dist), np.asarray(rel), np.asarray(ok), np.asarray(ok_true))


def plot(runs: Sequence[tuple[str, DepthErrors]], out_png: Path) -> Path:
    fig = Figure(figsize=(4.2 * len(runs), 3.4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(runs), sharey=True, squeeze=False)[0]
    for ax, (label, e) in zip(axes, runs, strict=True):
        ax.scatter(e.distance_mm, 100 * e.relative, s=8, alpha=0.6)
        ax.axhline(0.0, color="k", lw=0.8)
        s = e.summary()
        ax.set_title(f"{label}: median {100 * s['median']:+.1f} %, r = {s['corr_with_distance']:.2f}", fontsize=9)
        ax.set_xlabel("true distance |t| (mm)")
    axes[0].set_ylabel("|t_est| / |t_gt| - 1 (%)")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    return out_png


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="patchpose eval output directories")
    p.add_argument("--labels", nargs="+", default=None)
    p.add_argument("--out", type=Path, default=None, help="scatter plot PNG")
    args = p.parse_args(list(argv))
    labels = args.labels or [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        print("depth_bias: give one label per run", file=sys.stderr)
        return 2
    dataset = BopDataset(args.dataset, args.split)
    runs = [(label, depth_errors(run / RESULTS_FILE, dataset)) for label, run in zip(labels, args.runs, strict=True)]
    keys = list(runs[0][1].summary())
    print("| run | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for label, e in runs:
        print(f"| {label} | " + " | ".join(f"{v:.3f}" for v in e.summary().values()) + " |")
    if args.out is not None:
        print(f"wrote {plot(runs, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
