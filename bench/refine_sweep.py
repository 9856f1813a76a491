"""The silhouette refinement (``service/refine.py``) replayed on the poses of ``patchpose eval`` runs, per setting.

For every pose of ``RUN/results.csv`` matched to the first ground-truth instance of its object in its frame, the
pose is refined on the frame's image as the estimator refines it (:func:`service.refine.refine_pose`: the
translation, with ``rotation`` then the rotation and the translation again), once per ``--set`` of
``RefineConfig`` overrides (``name=value,name=value``; ``default`` for none). Prints per run and setting the
AD{D|I} < 10 % rate (ADI for symmetric objects) before and after, per visible fraction (unoccluded >= 0.99,
0.6-0.99, < 0.6), the 2D < 5 px rate before and after (all poses), the median relative error of ``|t|`` after
(absolute and signed) and the median milliseconds per refinement. The
service's defaults were chosen with it on the selection renders (``docs/benchmark.md``)::

    python bench/refine_sweep.py --dataset data/box --split valsel --runs runs/mean_valsel_box \\
        --set exclusion_px=0 --set default --set exclusion_px=1.5
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from service.parts import face_parts
from service.ply import read_ply_mesh
from service.refine import RefineConfig, refine_pose
from training.bop import BopDataset
from training.evaluate import RESULTS_FILE, model_points, symmetry_transforms
from training.metrics import adi_or_add, proj_2d_error_sym
from training.symmetry import object_symmetry

ADD_THRESHOLD = 0.1
"""AD{D|I} threshold, fraction of the object's diameter."""
PROJ_THRESHOLD_PX = 5.0
"""2D reprojection error threshold, px."""
MAX_MODEL_POINTS = 2000
VISIBILITY_BINS: tuple[tuple[str, float, float], ...] = (
    ("unoccluded", 0.99, 1.01),
    ("visible 0.6-0.99", 0.6, 0.99),
    ("visible < 0.6", 0.0, 0.6),
)


@dataclass(frozen=True)
class Replay:
    """Per matched pose (N,): the visible fraction, AD{D|I} and the 2D error below their thresholds before and after
    the refinement, the relative error of ``|t|`` after, and the refinement's seconds."""

    visib: NDArray[np.float64]
    ok_before: NDArray[np.bool_]
    ok_after: NDArray[np.bool_]
    proj_before: NDArray[np.bool_]
    proj_after: NDArray[np.bool_]
    relative_after: NDArray[np.float64]
    seconds: NDArray[np.float64]

    def row(self) -> dict[str, str]:
        out = {"n": str(len(self.visib))}
        for label, lo, hi in VISIBILITY_BINS:
            sel = (self.visib >= lo) & (self.visib < hi)
            out[label] = f"{self.ok_before[sel].mean():.3f} → {self.ok_after[sel].mean():.3f}" if sel.any() else "-"
        out["all"] = f"{self.ok_before.mean():.3f} → {self.ok_after.mean():.3f}"
        out["2D < 5 px"] = f"{self.proj_before.mean():.3f} → {self.proj_after.mean():.3f}"
        out["median abs error of abs(t)"] = f"{100 * np.median(np.abs(self.relative_after)):.2f} %"
        out["signed"] = f"{100 * np.median(self.relative_after):+.2f} %"
        out["ms"] = f"{1e3 * np.median(self.seconds):.0f}"
        return out


def parse_setting(text: str) -> RefineConfig:
    """``name=value,...`` (values as Python literals, tuples included) -> the default ``RefineConfig`` with those
    fields replaced."""
    if text == "default":
        return RefineConfig()
    fields = {}
    for item in re.split(r",\s*(?=\w+\s*=)", text):  # commas inside a value (a tuple) stay
        name, _, value = item.partition("=")
        fields[name.strip()] = ast.literal_eval(value.strip())
    return dataclasses.replace(RefineConfig(), **fields)


def replay(results_csv: Path, dataset: BopDataset, config: RefineConfig) -> Replay:
    """The run's matched poses refined with ``config`` (see the module docstring)."""
    frames = {(f.scene_id, f.im_id): f for f in dataset.frames()}
    meshes, labels, points, transforms = {}, {}, {}, {}
    visib: list[float] = []
    before: list[bool] = []
    after: list[bool] = []
    proj_before: list[bool] = []
    proj_after: list[bool] = []
    relative: list[float] = []
    seconds: list[float] = []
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
            labels[obj_id] = face_parts(meshes[obj_id]) if config.parts else None  # once per object, as the service
            points[obj_id] = model_points(dataset.model_path(obj_id), MAX_MODEL_POINTS)
            transforms[obj_id] = symmetry_transforms(dataset, obj_id)
        info = dataset.models_info[obj_id]
        symmetric = object_symmetry(info).kind != "none"
        R = np.array([float(v) for v in row["R"].split()]).reshape(3, 3)
        t = np.array([float(v) for v in row["t"].split()])
        image = dataset.rgb(frame)
        t0 = time.perf_counter()  # the refinement alone, not reading the frame
        R_refined, t_refined = refine_pose(image, meshes[obj_id], frame.K, R, t, config, labels[obj_id])
        seconds.append(time.perf_counter() - t0)
        limit = ADD_THRESHOLD * info.diameter_mm
        visib.append(gt.visib_fract)
        gt_pose = (gt.R_m2c, gt.t_m2c, points[obj_id])
        before.append(adi_or_add(symmetric, R, t, *gt_pose) < limit)
        after.append(adi_or_add(symmetric, R_refined, t_refined, *gt_pose) < limit)
        for out, (R_e, t_e) in ((proj_before, (R, t)), (proj_after, (R_refined, t_refined))):
            out.append(proj_2d_error_sym(R_e, t_e, *gt_pose, frame.K, transforms[obj_id]) < PROJ_THRESHOLD_PX)
        relative.append(float(np.linalg.norm(t_refined) / np.linalg.norm(gt.t_m2c) - 1.0))
    if not visib:
        raise ValueError(f"{results_csv}: no pose matches the ground truth of {dataset.root}")
    return Replay(
        visib=np.asarray(visib),
        ok_before=np.asarray(before, dtype=bool),
        ok_after=np.asarray(after, dtype=bool),
        proj_before=np.asarray(proj_before, dtype=bool),
        proj_after=np.asarray(proj_after, dtype=bool),
        relative_after=np.asarray(relative),
        seconds=np.asarray(seconds),
    )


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
