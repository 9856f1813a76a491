"""The silhouette refinement (``service/refine.py``) replayed on the poses of ``patchpose eval`` runs, per setting.

For every pose of ``RUN/results.csv`` matched to the first ground-truth instance of its object in its frame, the
translation is refined on the frame's image with the rotation kept, once per ``--set`` of ``RefineConfig``
overrides (``name=value,name=value``; ``default`` for none). Prints per run and setting the AD{D|I} < 10 % rate
(ADI for symmetric objects) before and after, per visible fraction (unoccluded >= 0.99, 0.6-0.99, < 0.6), the
median relative error of ``|t|`` after (absolute and signed) and the median milliseconds per refinement. The
service's defaults were chosen with it on the selection renders (``docs/benchmark.md``)::

    python bench/refine_sweep.py --dataset data/box --split valsel --runs runs/mean_valsel_box \\
        --set exclusion_px=0 --set default --set exclusion_px=1.5
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from service.ply import read_ply_mesh
from service.refine import RefineConfig, refine_translation
from training.bop import BopDataset
from training.evaluate import RESULTS_FILE, model_points
from training.metrics import adi_or_add
from training.symmetry import object_symmetry

ADD_THRESHOLD = 0.1
"""AD{D|I} threshold, fraction of the object's diameter."""
MAX_MODEL_POINTS = 2000
VISIBILITY_BINS: tuple[tuple[str, float, float], ...] = (
    ("unoccluded", 0.99, 1.01),
    ("visible 0.6-0.99", 0.6, 0.99),
    ("visible < 0.6", 0.0, 0.6),
)


@dataclass(frozen=True)
class Replay:
    """Per matched pose (N,): the visible fraction, AD{D|I} below the threshold before and after the refinement,
    the relative error of ``|t|`` after, and the refinement's seconds."""

    visib: NDArray[np.float64]
    ok_before: NDArray[np.bool_]
    ok_after: NDArray[np.bool_]
    relative_after: NDArray[np.float64]
    seconds: NDArray[np.float64]

    def row(self) -> dict[str, str]:
        out = {"n": str(len(self.visib))}
        for label, lo, hi in VISIBILITY_BINS:
            sel = (self.visib >= lo) & (self.visib < hi)
            out[label] = f"{self.ok_before[sel].mean():.3f} → {self.ok_after[sel].mean():.3f}" if sel.any() else "-"
        out["all"] = f"{self.ok_before.mean():.3f} → {self.ok_after.mean():.3f}"
        out["median abs error of abs(t)"] = f"{100 * np.median(np.abs(self.relative_after)):.2f} %"
        out["signed"] = f"{100 * np.median(self.relative_after):+.2f} %"
        out["ms"] = f"{1e3 * np.median(self.seconds):.0f}"
        return out


def parse_setting(text: str) -> RefineConfig:
    """``name=value,...`` (values as Python literals) -> the default ``RefineConfig`` with those fields replaced."""
    if text == "default":
        return RefineConfig()
    fields = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        fields[name.strip()] = ast.literal_eval(value.strip())
    return dataclasses.replace(RefineConfig(), **fields)


def replay(results_csv: Path, dataset: BopDataset, config: RefineConfig) -> Replay:
    """The run's matched poses refined with ``config`` (see the module docstring)."""
    frames = {(f.scene_id, f.im_id): f for f in dataset.frames()}
    meshes, points = {}, {}
    visib, before, after, relative, seconds = [], [], [], [], []
    with Path(results_csv).open() as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        obj_id = int(row["obj_id"])
        frame = frames.get((int(row["scene_id"]), int(row["im_id"])))
        gts = [] if frame is None else [i for i in frame.instances if i.obj_id == obj_id]
        if frame is None or not gts:
            continue
        gt = gts[0]
        if obj_id not in meshes:
            meshes[obj_id] = read_ply_mesh(dataset.model_path(obj_id))
            points[obj_id] = model_points(dataset.model_path(obj_id), MAX_MODEL_POINTS)
        info = dataset.models_info[obj_id]
        symmetric = object_symmetry(info).kind != "none"
        R = np.array([float(v) for v in row["R"].split()]).reshape(3, 3)
        t = np.array([float(v) for v in row["t"].split()])
        t0 = time.perf_counter()
        t_refined = refine_translation(dataset.rgb(frame), meshes[obj_id], frame.K, R, t, config).t_m2c
        seconds.append(time.perf_counter() - t0)
        limit = ADD_THRESHOLD * info.diameter_mm
        visib.append(gt.visib_fract)
        before.append(adi_or_add(symmetric, R, t, gt.R_m2c, gt.t_m2c, points[obj_id]) < limit)
        after.append(adi_or_add(symmetric, R, t_refined, gt.R_m2c, gt.t_m2c, points[obj_id]) < limit)
        relative.append(float(np.linalg.norm(t_refined) / np.linalg.norm(gt.t_m2c) - 1.0))
    if not visib:
        raise ValueError(f"{results_csv}: no pose matches the ground truth of {dataset.root}")
    return Replay(np.asarray(visib), np.asarray(before), np.asarray(after), np.asarray(relative), np.asarray(seconds))


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="patchpose eval output directories")
    p.add_argument("--set", dest="settings", action="append", default=None, help="RefineConfig overrides")
    args = p.parse_args(list(argv))
    dataset = BopDataset(args.dataset, args.split)
    settings = args.settings or ["default"]
    header = None
    for run in args.runs:
        for text in settings:
            row = {"run": run.name, "setting": text, **replay(run / RESULTS_FILE, dataset, parse_setting(text)).row()}
            if header is None:
                header = list(row)
                print("| " + " | ".join(header) + " |")
                print("|---" * len(header) + "|")
            print("| " + " | ".join(row.values()) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
