"""The silhouette refinement (``service/refine.py``) replayed on the poses of ``patchpose eval`` runs, per setting.

For every pose of ``RUN/results.csv`` matched to the first ground-truth instance of its object in its frame, the
pose is refined on the frame's image as the estimator refines it (:func:`service.refinement.pose.refine_pose`: the
translation, with ``rotation`` then the rotation and the translation again), once per ``--set`` of
``RefineConfig`` overrides (``name=value,name=value``; ``default`` for none). Prints per run and setting the
AD{D|I} < 10 % rate (ADI for symmetric objects) before and after, per visible fraction (unoccluded >= 0.99,
0.6-0.99, < 0.6), the 2D < 5 px rate before and after (all poses), the median relative error of ``|t|`` after
(absolute and signed), the median rotation error before and after (degrees, to the symmetric equivalent of the truth
nearest in 2D), the fraction of rotations within ``ROTATION_WITHIN_DEG`` before and after, the median milliseconds
per refinement and how many poses it left as they were (as the estimator leaves those whose silhouette is off the
image or too small). The service's defaults were chosen with it on the selection
renders (``docs/benchmark.md``)::

    python bench/refine_sweep.py --dataset data/box --split valsel --runs runs/mean_valsel_box \\
        --set exclusion_px=0 --set default --set exclusion_px=1.5

``--truth-start DEG FRACTION`` asks how far from the truth the refinement may start and still reach it, and
whether it stays at the truth when it starts there: every pose of the run is replaced by its ground truth turned
``DEG`` degrees about a random axis and moved ``FRACTION`` of its distance along its viewing direction, nearer or
farther at random (seeded per frame; ``0 0``: the truth itself). The run then only chooses the frames.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from service.geometry import rotation_angle_deg
from service.parts import face_parts
from service.ply import read_ply_mesh
from service.refinement.config import RefineConfig, TooSmallToRefineError
from service.refinement.pose import refine_pose
from service.silhouette import SilhouetteError
from training.bop import BopDataset
from training.eval.results_csv import RESULTS_FILE
from training.eval.scoring import model_points, symmetry_transforms
from training.metrics import adi_or_add, closest_symmetric_pose, proj_2d_error_sym
from training.research.refine_settings import config_with
from training.symmetry import object_symmetry

ADD_THRESHOLD = 0.1
"""AD{D|I} threshold, fraction of the object's diameter."""
PROJ_THRESHOLD_PX = 5.0
"""2D reprojection error threshold, px."""
ROTATION_WITHIN_DEG = RefineConfig().rotation_range_deg
"""The rotation search's reach (8°): the fraction of poses within it is reported."""
MAX_MODEL_POINTS = 2000
VISIBILITY_BINS: tuple[tuple[str, float, float], ...] = (
    ("unoccluded", 0.99, 1.01),
    ("visible 0.6-0.99", 0.6, 0.99),
    ("visible < 0.6", 0.0, 0.6),
)


@dataclass(frozen=True)
class Replay:
    """Per matched pose (N,): the visible fraction, AD{D|I} and the 2D error below their thresholds before and after
    the refinement, the relative error of ``|t|`` after, the rotation errors (degrees) before and after, the
    refinement's seconds, and how many poses it left as they were (silhouette outside the image or too small, as
    the estimator leaves them)."""

    visib: NDArray[np.float64]
    ok_before: NDArray[np.bool_]
    ok_after: NDArray[np.bool_]
    proj_before: NDArray[np.bool_]
    proj_after: NDArray[np.bool_]
    relative_after: NDArray[np.float64]
    rotation_before_deg: NDArray[np.float64]
    rotation_after_deg: NDArray[np.float64]
    seconds: NDArray[np.float64]
    unrefined: int

    def row(self) -> dict[str, str]:
        out = {"n": str(len(self.visib))}
        for label, lo, hi in VISIBILITY_BINS:
            sel = (self.visib >= lo) & (self.visib < hi)
            out[label] = f"{self.ok_before[sel].mean():.3f} → {self.ok_after[sel].mean():.3f}" if sel.any() else "-"
        out["all"] = f"{self.ok_before.mean():.3f} → {self.ok_after.mean():.3f}"
        out["2D < 5 px"] = f"{self.proj_before.mean():.3f} → {self.proj_after.mean():.3f}"
        out["median abs error of abs(t)"] = f"{100 * np.median(np.abs(self.relative_after)):.2f} %"
        out["signed"] = f"{100 * np.median(self.relative_after):+.2f} %"
        out["median rotation error"] = (
            f"{np.median(self.rotation_before_deg):.1f} → {np.median(self.rotation_after_deg):.1f}°"
        )
        within = f"rotation < {ROTATION_WITHIN_DEG:g}°"
        out[within] = f"{np.mean(self.rotation_before_deg < ROTATION_WITHIN_DEG):.2f} → " + (
            f"{np.mean(self.rotation_after_deg < ROTATION_WITHIN_DEG):.2f}"
        )
        out["ms"] = f"{1e3 * np.median(self.seconds):.0f}"
        out["unrefined"] = str(self.unrefined)
        return out


def parse_setting(text: str) -> RefineConfig:
    """``name=value,...`` (:func:`training.research.refine_settings.config_with`) -> the default ``RefineConfig``
    with those fields replaced."""
    return config_with(RefineConfig(), text)


@dataclass(frozen=True)
class TruthStart:
    """Starts at the ground truth turned ``rotation_deg`` about a random axis, its distance ``1 +- fraction`` times
    the truth's (module docstring)."""

    rotation_deg: float
    distance_fraction: float

    def label(self) -> str:
        return f"from the truth {self.rotation_deg:g}°, {100 * self.distance_fraction:g} %"

    def pose(
        self, R_gt: NDArray[np.float64], t_gt: NDArray[np.float64], rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The start ``(R (3, 3), t (3,) mm)`` from the truth ``(R_gt, t_gt)``; the axis and sign drawn from ``rng``."""
        axis = rng.normal(size=3)
        turn, _ = cv2.Rodrigues(np.radians(self.rotation_deg) * axis / np.linalg.norm(axis))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        return np.asarray(turn) @ R_gt, (1.0 + sign * self.distance_fraction) * t_gt


def replay(
    results_csv: Path, dataset: BopDataset, config: RefineConfig, truth_start: TruthStart | None = None
) -> Replay:
    """The run's matched poses (or, with ``truth_start``, starts near their truth) refined with ``config`` (see the
    module docstring)."""
    frames = {(f.scene_id, f.im_id): f for f in dataset.frames()}
    meshes, labels, points, transforms = {}, {}, {}, {}
    visib: list[float] = []
    before: list[bool] = []
    after: list[bool] = []
    proj_before: list[bool] = []
    proj_after: list[bool] = []
    relative: list[float] = []
    rotation_before: list[float] = []
    rotation_after: list[float] = []
    seconds: list[float] = []
    unrefined = 0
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
        if truth_start is not None:
            R, t = truth_start.pose(gt.R_m2c, gt.t_m2c, np.random.default_rng((frame.scene_id, frame.im_id)))
        image = dataset.rgb(frame)
        t0 = time.perf_counter()  # the refinement alone, not reading the frame
        try:
            R_refined, t_refined = refine_pose(image, meshes[obj_id], frame.K, R, t, config, labels[obj_id])
        except (SilhouetteError, TooSmallToRefineError):  # the pose stands, as in the estimator
            R_refined, t_refined = R, t
            unrefined += 1
        seconds.append(time.perf_counter() - t0)
        limit = ADD_THRESHOLD * info.diameter_mm
        visib.append(gt.visib_fract)
        gt_pose = (gt.R_m2c, gt.t_m2c, points[obj_id])
        before.append(adi_or_add(symmetric, R, t, *gt_pose) < limit)
        after.append(adi_or_add(symmetric, R_refined, t_refined, *gt_pose) < limit)
        for out, rotation, (R_e, t_e) in (
            (proj_before, rotation_before, (R, t)),
            (proj_after, rotation_after, (R_refined, t_refined)),
        ):
            out.append(proj_2d_error_sym(R_e, t_e, *gt_pose, frame.K, transforms[obj_id]) < PROJ_THRESHOLD_PX)
            R_sym, _ = closest_symmetric_pose(R_e, t_e, *gt_pose, frame.K, transforms[obj_id])
            rotation.append(rotation_angle_deg(R_e, R_sym))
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
        rotation_before_deg=np.asarray(rotation_before),
        rotation_after_deg=np.asarray(rotation_after),
        seconds=np.asarray(seconds),
        unrefined=unrefined,
    )


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="patchpose eval output directories")
    p.add_argument("--set", dest="settings", action="append", default=None, help="RefineConfig overrides")
    p.add_argument(
        "--truth-start", nargs=2, type=float, metavar=("DEG", "FRACTION"), help="start near the truth (docstring)"
    )
    args = p.parse_args(list(argv))
    truth_start = None if args.truth_start is None else TruthStart(*args.truth_start)
    dataset = BopDataset(args.dataset, args.split)
    settings = args.settings or ["default"]
    header = None
    for run in args.runs:
        for text in settings:
            replayed = replay(run / RESULTS_FILE, dataset, parse_setting(text), truth_start)
            start = "" if truth_start is None else f" {truth_start.label()}"
            row = {"run": run.name + start, "setting": text, **replayed.row()}
            if header is None:
                header = list(row)
                print("| " + " | ".join(header) + " |")
                print("|---" * len(header) + "|")
            print("| " + " | ".join(row.values()) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
