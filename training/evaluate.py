"""``patchpose eval``: run the service's estimator on a BOP split and score it.

For every model ``models/<name>/model.onnx`` a :class:`service.estimator.PoseEstimator` is built on
:meth:`service.model.OnnxModel.predict`, exactly as the service does, and run on every frame of the split
that shows the model's object (``meta.obj_id``), with the frame's ``K`` and detection in the loop (or, for
ablations, the ground-truth region). Errors come from :mod:`training.metrics` with the model points of the
dataset's ``models/obj_XXXXXX.ply`` (not the ONNX metadata) and the dataset's diameter; the 3D metric is
ADI for a model whose metadata ``symmetry`` is not ``"none"``, ADD otherwise.

Unit of evaluation: one ground-truth instance. With detection in the loop the estimator is asked for as
many poses as the frame has instances of the object (one in LineMOD, LM-O, YCB-V) and the poses are
matched to instances greedily, best score first, each to the free instance with the smallest AD{D|I}
error; an instance left without a pose is a failure (infinite error) at every threshold.

Outputs in ``OUT_DIR``:

* ``results.csv``: BOP results format, one row per returned pose, ``scene_id,im_id,obj_id,score,R,t,time``
  with ``R`` as 9 space-separated row-major values, ``t`` as 3 space-separated values in mm and ``time``
  the wall time in seconds of the estimator call for that object in that image (``-1`` when unknown).
* ``metrics.json``: per object and overall (pooled over instances), the summary of :func:`summarise` and
  the same broken down by occlusion (``1 - visib_fract``) bins :data:`OCCLUSION_BINS`. Rates are fractions
  in [0, 1]; mean / median errors are over the instances that received a pose. Under ``calibration`` (per
  object and overall; ``None`` without any pose) how well the pose score predicts correctness
  (:func:`calibration`). Under ``environment`` the machine it ran on (:func:`training.environment.describe`:
  library versions, CPU, instruction sets): the poses are deterministic on one machine, not across machines.
* ``curves.json``: accuracy-threshold curves (2D 0-50 px, AD{D|I} 0-0.5 x diameter, ADD-S 0-100 mm), per
  object and overall, and under ``by_occlusion`` the same per occlusion bin (``None`` for an empty bin);
  ``--plots`` draws them (:mod:`training.plots`).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import trimesh
from numpy.typing import NDArray
from tqdm import tqdm

from service.corner_noise import depth_ranks
from service.estimator import (
    POSE_RULES,
    CalibrationMismatchError,
    Estimator,
    EstimatorConfig,
    PoseEstimator,
    PoseResult,
    Region,
    Timings,
)
from service.geometry import project, rotation_angle_deg
from service.heatmaps import AGGREGATION_RULES
from service.holistic import Detector, HolisticEstimator, HolisticEstimatorConfig, pose_estimator_detector
from service.metadata import ModelMetadata
from service.model import ModelLoadError, OnnxModel, find_model_files
from service.refine import RefineConfig, config_with
from service.sampling import NoLatticePointError, mask_centres
from service.settings import Settings
from training import environment, metrics
from training.bop import BopDataset, Frame, GtInstance
from training.symmetry import object_symmetry

RESULTS_FILE = "results.csv"
METRICS_FILE = "metrics.json"
CURVES_FILE = "curves.json"
HEADLINE_RATES = {"proj_2d_5px": "2D < 5 px", "add_adi_10pct": "AD{D|I} < 10 %"}
"""The summary's two accuracy rates (``metrics.json``), with the labels the benchmark tables print."""
PLOT_FILES = ("curves_2d.png", "curves_add.png")
"""What ``--plots`` writes next to ``curves.json``: 2D and AD{D|I} accuracy curves per occlusion bin."""
CALIBRATION_PLOT_FILE = "calibration.png"
"""What ``--plots`` also writes when ``metrics.json`` has calibration: accuracy and coverage vs the pose score."""
RESULTS_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
SAMPLINGS = ("uniform", "mask")
"""Patch sampling of :class:`EvalConfig`: the service's uniform sampling in the region, or the mask oracle."""
TIMING_STAGES = ("detect", "infer", "accumulate", "pnp", "refine")
"""Stages of :class:`service.estimator.Timings` reported in ``timing_ms`` (fields ``<stage>_ms``)."""
IDENTITY = np.eye(4)[None]
"""The symmetry group of an object without symmetries: (1, 4, 4)."""
SYMMETRY_STEPS = 360
"""Angles (1 degree apart) that sample a continuous symmetry for the symmetric 2D error."""


class EvaluationError(RuntimeError):
    """The models and the dataset cannot be evaluated together (unknown object, missing model, ...)."""


@dataclass(frozen=True)
class OcclusionBin:
    """Instances with ``min_visib <= visib_fract < max_visib`` (``max_visib == 1`` includes 1), named by the
    occlusion fraction ``1 - visib_fract``."""

    name: str
    min_visib: float
    max_visib: float

    def contains(self, visib_fract: float) -> bool:
        return self.min_visib <= visib_fract < self.max_visib or (self.max_visib >= 1.0 and visib_fract >= 1.0)


OCCLUSION_BINS: tuple[OcclusionBin, ...] = (
    OcclusionBin("0 %", 0.99, 1.0),
    OcclusionBin("0-20 %", 0.8, 0.99),
    OcclusionBin("20-40 %", 0.6, 0.8),
    OcclusionBin("40-60 %", 0.4, 0.6),
    OcclusionBin("60-80 %", 0.2, 0.4),
    OcclusionBin("80-100 %", 0.0, 0.2),
)
"""Occlusion bins of the breakdown, on ``visib_fract``: the bins 0.8-1.0, 0.6-0.8, ..., 0.0-0.2 named by occlusion,
with the unoccluded instances (``visib_fract >= 0.99``) split off 0.8-1.0 as "0 %". They cover [0, 1] without
overlap."""


@dataclass(frozen=True)
class EvalConfig:
    """What ``patchpose eval`` runs."""

    split: str = "test"
    objects: tuple[str, ...] = ()
    """Model names to evaluate; empty: every model found."""
    num_patches: int = 64
    seed: int = 0
    """Base seed; each frame's patch sampling is seeded from ``(seed, scene_id, im_id)``."""
    limit: int | None = None
    """Evaluate at most this many frames per object (the first ones in (scene, image) order)."""
    gt_region: bool = False
    """Skip detection and sample patches in the ground-truth region (ablation)."""
    max_model_points: int = 2000
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    progress: bool = True
    sampling: Literal["uniform", "mask"] = "uniform"
    """``"mask"`` (an oracle ablation, needs ``gt_region`` and :class:`PoseEstimator` models): patch centres
    uniform on the lattice points of the instance's ground-truth visible mask inside its region
    (:func:`service.sampling.mask_centres`) instead of uniform in the region."""


@dataclass(frozen=True)
class EvalModel:
    """One object's estimator with the metadata it was built from."""

    meta: ModelMetadata
    estimator: Estimator
    rescaled: bool = False
    """Whether ``estimator`` runs the model's calibrated rescaled pass (``meta.rescale``)."""
    weighted: bool = False
    """Whether ``estimator`` weights the corners by the model's calibrated noise (``meta.corner_noise``)."""
    refined: bool = False
    """Whether ``estimator`` refines translations on the object's silhouette (``EstimatorConfig.refine``)."""

    @property
    def symmetric(self) -> bool:
        return self.meta.symmetry != "none"


@dataclass(frozen=True)
class InstanceResult:
    """The outcome for one ground-truth instance; errors are ``inf`` when it received no pose."""

    model: str
    scene_id: int
    im_id: int
    obj_id: int
    visib_fract: float
    diameter_mm: float
    symmetric: bool
    pose: PoseResult | None
    detected: bool
    proj_2d_px: float
    add_mm: float
    adi_mm: float
    rot_deg: float
    trans_mm: float
    time_s: float | None
    """Wall time of the estimator call that produced the pose; ``None`` when no call was made."""
    timings: Timings | None

    @property
    def add_or_adi_mm(self) -> float:
        """The object's 3D error: ADI when symmetric, ADD otherwise (mm)."""
        return self.adi_mm if self.symmetric else self.add_mm


@dataclass(frozen=True)
class ResultRow:
    """One row of the BOP results file."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    time_s: float


def model_points(ply_path: Path, max_points: int) -> NDArray[np.float64]:
    """Vertices (N, 3) mm of a mesh, subsampled deterministically (seed 0, sorted) to ``N <= max_points``."""
    mesh = trimesh.load(str(ply_path), force="mesh")
    if not isinstance(mesh, trimesh.Trimesh | trimesh.PointCloud):
        raise EvaluationError(f"{ply_path}: not a mesh or point cloud ({type(mesh).__name__})")
    pts = np.asarray(mesh.vertices, dtype=np.float64)
    if len(pts) == 0:
        raise EvaluationError(f"{ply_path}: the mesh has no vertices")
    if len(pts) > max_points:
        idx = np.sort(np.random.default_rng(0).choice(len(pts), size=max_points, replace=False))
        pts = pts[idx]
    return pts


def frame_seed(seed: int, frame: Frame) -> int:
    """A sampling seed for one frame, independent of which other frames are evaluated."""
    return int(np.random.SeedSequence([seed, frame.scene_id, frame.im_id]).generate_state(1)[0])


def is_visible(inst: GtInstance) -> bool:
    """Whether the instance has visible pixels (a non-empty ``bbox_visib``)."""
    return inst.bbox_visib[2] > 0 and inst.bbox_visib[3] > 0


def gt_region(inst: GtInstance, side_px: int) -> Region:
    """The square region of side ``side_px`` centred on the instance's (non-empty) visible bounding box."""
    if not is_visible(inst):
        raise ValueError("an instance without visible pixels has no ground-truth region")
    x, y, w, h = inst.bbox_visib
    return Region(x=round(x + w / 2 - side_px / 2), y=round(y + h / 2 - side_px / 2), w=side_px, h=side_px)


def gt_region_poses(
    estimator: PoseEstimator,
    dataset: BopDataset,
    num_patches: int | None = None,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = False,
) -> Iterator[tuple[Frame, GtInstance, PoseResult | None]]:
    """The estimator's pose (``None`` where it finds none) in the ground-truth region of each visible instance of
    its object in the first ``limit`` frames: the pose stage alone, with the frame's seed (:func:`frame_seed`)."""
    meta = estimator.meta
    for frame in tqdm(dataset.frames()[:limit], desc=meta.name, unit="img", disable=not progress):
        mine = [inst for inst in frame.instances if inst.obj_id == meta.obj_id and is_visible(inst)]
        if not mine:
            continue
        image = dataset.rgb(frame)
        for inst in mine:
            region = gt_region(inst, meta.region_size_px)
            poses, _ = estimator.estimate(
                image, frame.K, region=region, num_patches=num_patches, seed=frame_seed(seed, frame)
            )
            yield frame, inst, poses[0] if poses else None


def symmetry_transforms(dataset: BopDataset, obj_id: int) -> NDArray[np.float64]:
    """The object's symmetry transforms from its ``models_info`` (continuous ones at :data:`SYMMETRY_STEPS`)."""
    return object_symmetry(dataset.models_info[obj_id]).transforms(num_continuous=SYMMETRY_STEPS)


@dataclass(frozen=True)
class CornerMatch:
    """A pose's 8 corner points against the instance's ground truth (:func:`corner_match`).

    ``R_gt``, ``t_gt``: the ground-truth pose equivalent under the object's symmetries closest to the estimate
    (the one its 2D error is measured against, :func:`training.metrics.closest_symmetric_pose`); ``gt_2d``
    ``(8, 2)``: the corners projected under it; ``error_px``
    ``(8,)``: each corner point's distance from its projection under that pose; ``ranks`` ``(8,)``: the corners'
    depth ranks under it (:func:`service.corner_noise.depth_ranks`).
    """

    R_gt: NDArray[np.float64]
    t_gt: NDArray[np.float64]
    gt_2d: NDArray[np.float64]
    error_px: NDArray[np.float64]
    ranks: NDArray[np.int64]


def corner_match(
    pose: PoseResult,
    inst: GtInstance,
    corners_3d: NDArray[np.float64],
    pts: NDArray[np.float64],
    K: NDArray[np.float64],
    symmetries: NDArray[np.float64],
) -> CornerMatch:
    """:class:`CornerMatch` of ``pose`` (its ``corners_2d``) and ``inst`` (model points ``pts`` pick the symmetry)."""
    R_gt, t_gt = metrics.closest_symmetric_pose(pose.R_m2c, pose.t_m2c, inst.R_m2c, inst.t_m2c, pts, K, symmetries)
    gt_2d = project(corners_3d, K, R_gt, t_gt)
    error_px = np.linalg.norm(pose.corners_2d - gt_2d, axis=1)
    return CornerMatch(R_gt, t_gt, gt_2d, error_px, depth_ranks(corners_3d, R_gt, t_gt))


def region_contains_object(region: Region, inst: GtInstance) -> bool:
    """Whether the centre of the instance's visible bounding box lies inside ``region`` (never when invisible)."""
    if not is_visible(inst):
        return False
    x, y, w, h = inst.bbox_visib
    cx, cy = x + w / 2, y + h / 2
    return region.x <= cx < region.x + region.w and region.y <= cy < region.y + region.h


def score_instance(
    model: EvalModel,
    frame: Frame,
    inst: GtInstance,
    pose: PoseResult | None,
    pts: NDArray[np.float64],
    diameter_mm: float,
    time_s: float | None,
    timings: Timings | None,
    transforms: NDArray[np.float64] = IDENTITY,
) -> InstanceResult:
    """Errors of ``pose`` (or a failure when ``None``) against ``inst``.

    ``transforms`` (M, 4, 4) are the object's symmetries: the 2D, rotation and translation errors are
    measured against the closest symmetric ground-truth pose (:func:`training.metrics.closest_symmetric_pose`);
    ADD always against the ground truth as written, ADI needs no such care.
    """
    inf = float("inf")
    if pose is None:
        proj = add_e = adi_e = rot = trans = inf
        detected = False
    else:
        args = (pose.R_m2c, pose.t_m2c, inst.R_m2c, inst.t_m2c)
        R_sym, t_sym = metrics.closest_symmetric_pose(*args, pts, frame.K, transforms)
        proj = metrics.proj_2d_error(pose.R_m2c, pose.t_m2c, R_sym, t_sym, pts, frame.K)
        add_e = metrics.add(*args, pts)
        adi_e = metrics.adi(*args, pts)
        rot = rotation_angle_deg(pose.R_m2c, R_sym)
        trans = float(np.linalg.norm(pose.t_m2c - t_sym))
        detected = region_contains_object(pose.region, inst)
    return InstanceResult(
        model=model.meta.name,
        scene_id=frame.scene_id,
        im_id=frame.im_id,
        obj_id=inst.obj_id,
        visib_fract=float(inst.visib_fract),
        diameter_mm=diameter_mm,
        symmetric=model.symmetric,
        pose=pose,
        detected=detected,
        proj_2d_px=proj,
        add_mm=add_e,
        adi_mm=adi_e,
        rot_deg=rot,
        trans_mm=trans,
        time_s=time_s,
        timings=timings,
    )


def match_poses(
    poses: Sequence[PoseResult], instances: Sequence[GtInstance], symmetric: bool, pts: NDArray[np.float64]
) -> list[PoseResult | None]:
    """Assign poses to instances greedily, best score first, each to the free instance of least AD{D|I}.

    Returns one entry per instance: its pose, or ``None`` when none was left for it.
    """
    assigned: list[PoseResult | None] = [None] * len(instances)
    for pose in sorted(poses, key=lambda p: -p.score):
        free = [k for k, a in enumerate(assigned) if a is None]
        if not free:
            break
        errs = [
            metrics.adi_or_add(symmetric, pose.R_m2c, pose.t_m2c, instances[k].R_m2c, instances[k].t_m2c, pts)
            for k in free
        ]
        assigned[free[int(np.argmin(errs))]] = pose
    return assigned


def evaluate_frame(
    model: EvalModel,
    frame: Frame,
    image_rgb: NDArray[np.uint8],
    pts: NDArray[np.float64],
    diameter_mm: float,
    config: EvalConfig,
    transforms: NDArray[np.float64] = IDENTITY,
    mask_visib: Callable[[int], NDArray[np.bool_]] | None = None,
) -> tuple[list[InstanceResult], list[ResultRow]]:
    """Run ``model`` on one frame and score every instance of its object in it.

    With ``config.gt_region`` each instance gets its own call on its region; an instance without visible
    pixels then has no region and is a failure without a call. ``config.sampling == "mask"`` needs
    ``mask_visib``, which loads the visible mask (H, W) of instance ``k`` of ``frame.instances`` (asked only
    for the visible instances of the model's object); an instance whose mask holds no lattice point inside
    its region is then a failure without a call.
    """
    mine = [k for k, inst in enumerate(frame.instances) if inst.obj_id == model.meta.obj_id]
    instances = [frame.instances[k] for k in mine]
    seed = frame_seed(config.seed, frame)
    oracle = config.sampling == "mask"
    if oracle and config.gt_region and mask_visib is None:
        raise EvaluationError("mask sampling needs the instances' visible masks")
    results: list[InstanceResult] = []
    rows: list[ResultRow] = []
    calls: list[tuple[list[GtInstance], Region | None, int, NDArray[np.int64] | None]] = [
        (instances, None, len(instances), None)
    ]
    if config.gt_region:
        calls = []
        for k in mine:
            inst = frame.instances[k]
            region = gt_region(inst, model.meta.region_size_px) if is_visible(inst) else None
            centres = None
            if region is not None and oracle and mask_visib is not None:
                centres = oracle_centres(model, mask_visib(k), region, config.num_patches, [seed, k])
            if region is None or (oracle and centres is None):
                results.append(score_instance(model, frame, inst, None, pts, diameter_mm, None, None))
            else:
                calls.append(([inst], region, 1, centres))
    for targets, region, max_instances, centres in calls:
        estimate = (
            model.estimator.estimate if centres is None else partial(patch_estimator(model).estimate, centres=centres)
        )
        start = time.perf_counter()
        poses, timings = estimate(
            image_rgb,
            K=frame.K,
            region=region,
            num_patches=config.num_patches,
            seed=seed,
            max_instances=max_instances,
        )
        elapsed = time.perf_counter() - start
        rows += [
            ResultRow(frame.scene_id, frame.im_id, model.meta.obj_id, p.score, p.R_m2c, p.t_m2c, elapsed) for p in poses
        ]
        assigned = match_poses(poses, targets, model.symmetric, pts)
        results += [
            score_instance(model, frame, inst, pose, pts, diameter_mm, elapsed, timings, transforms)
            for inst, pose in zip(targets, assigned, strict=True)
        ]
    return results, rows


def patch_estimator(model: EvalModel) -> PoseEstimator:
    """The model's estimator as the service's :class:`PoseEstimator` (what patch-sampling ablations need)."""
    est = model.estimator.estimator if isinstance(model.estimator, DetectedBy) else model.estimator
    if not isinstance(est, PoseEstimator):
        raise EvaluationError(
            f"model {model.meta.name!r}: mask sampling needs a PoseEstimator, got {type(est).__name__}"
        )
    return est


@dataclass(frozen=True)
class DetectedBy:
    """A patch network's :class:`PoseEstimator` that poses in the regions of another ``detector``.

    What a comparison needs so that every method gets the same detection (the bundled patch network's, as the
    holistic baselines do): a call without a region asks ``detector`` for up to ``max_instances`` regions
    (``max_instances`` of the call overrides it) and estimates in each with the call's ``seed``; a call with
    a region goes straight to ``estimator``.
    """

    estimator: PoseEstimator
    detector: Detector
    max_instances: int

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        if region is not None:
            return self.estimator.estimate(image_rgb, K, region, num_patches, seed, max_instances)
        t0 = time.perf_counter()
        cap = self.max_instances if max_instances is None else max_instances
        regions = list(self.detector(image_rgb))[:cap]
        total = Timings(detect_ms=(time.perf_counter() - t0) * 1e3)
        poses: list[PoseResult] = []
        for reg in regions:
            found, t = self.estimator.estimate(image_rgb, K, reg, num_patches, seed, 1)
            poses += found
            total.add(t)
        return poses, total


def oracle_centres(
    model: EvalModel, mask_visib: NDArray[np.bool_], region: Region, num: int, seed: Sequence[int]
) -> NDArray[np.int64] | None:
    """``num`` patch centres (num, 2) px on the visible mask (H, W) inside ``region``
    (:func:`service.sampling.mask_centres`); ``None`` when no lattice point of the mask lies in the region."""
    box = (
        slice(max(region.y, 0), max(region.y + region.h, 0)),
        slice(max(region.x, 0), max(region.x + region.w, 0)),
    )
    inside = np.zeros_like(mask_visib, dtype=bool)
    inside[box] = mask_visib[box]
    try:
        return mask_centres(inside, num, patch_estimator(model).grid, np.random.default_rng(list(seed)))
    except NoLatticePointError:
        return None


def _stats(values: Sequence[float]) -> dict[str, float] | None:
    """Mean and median of finite values, ``None`` when there are none."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "median": float(np.median(v))}


def _percentiles(values_ms: Sequence[float]) -> dict[str, float] | None:
    v = np.asarray(values_ms, dtype=np.float64)
    if v.size == 0:
        return None
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {"mean": float(v.mean()), "p50": float(p50), "p90": float(p90), "p99": float(p99)}


def summarise(results: Sequence[InstanceResult]) -> dict[str, Any]:
    """Rates, AUC, error statistics and timing percentiles of a set of instance results.

    Keys: ``n_instances``, ``n_images``, ``n_poses``, ``pose_rate`` (instances that got a pose),
    ``detection_rate`` (instances whose pose's region contains the centre of their visible box),
    ``proj_2d_5px``, ``add_adi_10pct`` (AD{D|I} < 10 % of the diameter), ``auc_adds_10cm``, ``errors``
    (mean / median over posed instances: ``proj_2d_px``, ``add_adi_mm``, ``add_mm``, ``adi_mm``, ``rot_deg``,
    ``trans_mm``) and ``timing_ms`` (mean, p50, p90, p99 over instances of the estimator call that produced
    each: ``total`` wall time and the estimator's ``detect``, ``infer``, ``accumulate``, ``pnp`` stages).
    Rates, errors and timings are ``None`` for an empty set.
    """
    n = len(results)
    posed = [r for r in results if r.pose is not None]
    summary: dict[str, Any] = {
        "n_instances": n,
        "n_images": len({(r.scene_id, r.im_id) for r in results}),
        "n_poses": len(posed),
    }
    if n == 0:
        rates: dict[str, float | None] = dict.fromkeys(
            ("pose_rate", "detection_rate", "proj_2d_5px", "add_adi_10pct", "auc_adds_10cm")
        )
        return {**summary, **rates, "errors": None, "timing_ms": None}
    proj = [r.proj_2d_px for r in results]
    rel_3d = [r.add_or_adi_mm / r.diameter_mm for r in results]
    summary |= {
        "pose_rate": len(posed) / n,
        "detection_rate": sum(r.detected for r in results) / n,
        "proj_2d_5px": metrics.accuracy(proj, metrics.PROJ_2D_THRESHOLD_PX),
        "add_adi_10pct": metrics.accuracy(rel_3d, metrics.ADD_THRESHOLD_DIAMETER),
        "auc_adds_10cm": metrics.auc_adds([r.adi_mm for r in results]),
        "errors": {
            "proj_2d_px": _stats(proj),
            "add_adi_mm": _stats([r.add_or_adi_mm for r in results]),
            "add_mm": _stats([r.add_mm for r in results]),
            "adi_mm": _stats([r.adi_mm for r in results]),
            "rot_deg": _stats([r.rot_deg for r in results]),
            "trans_mm": _stats([r.trans_mm for r in results]),
        },
    }
    timed = [(r.time_s, r.timings) for r in results if r.time_s is not None and r.timings is not None]
    summary["timing_ms"] = {
        "total": _percentiles([1000.0 * t for t, _ in timed]),
        **{stage: _percentiles([getattr(tm, f"{stage}_ms") for _, tm in timed]) for stage in TIMING_STAGES},
    }
    return summary


def breakdown(results: Sequence[InstanceResult], bins: Sequence[OcclusionBin] = OCCLUSION_BINS) -> dict[str, Any]:
    """:func:`summarise` of each occlusion bin, keyed by the bin's name."""
    return {b.name: summarise([r for r in results if b.contains(r.visib_fract)]) for b in bins}


def curves(results: Sequence[InstanceResult]) -> dict[str, Any] | None:
    """Accuracy-threshold curves (for plotting) of a set of instance results; ``None`` when empty."""
    if not results:
        return None
    return {
        "n_instances": len(results),
        "proj_2d": {
            "thresholds_px": metrics.PROJ_2D_CURVE_PX.tolist(),
            "accuracy": metrics.accuracy_curve([r.proj_2d_px for r in results], metrics.PROJ_2D_CURVE_PX).tolist(),
        },
        "add_adi": {
            "thresholds_diameter": metrics.ADD_CURVE_DIAMETER.tolist(),
            "accuracy": metrics.accuracy_curve(
                [r.add_or_adi_mm / r.diameter_mm for r in results], metrics.ADD_CURVE_DIAMETER
            ).tolist(),
        },
        "adds": {
            "thresholds_mm": metrics.ADDS_CURVE_MM.tolist(),
            "accuracy": metrics.accuracy_curve([r.adi_mm for r in results], metrics.ADDS_CURVE_MM).tolist(),
        },
    }


def curves_by_occlusion(
    results: Sequence[InstanceResult], bins: Sequence[OcclusionBin] = OCCLUSION_BINS
) -> dict[str, dict[str, Any] | None]:
    """:func:`curves` of each occlusion bin, keyed by the bin's name (``None`` for an empty bin)."""
    return {b.name: curves([r for r in results if b.contains(r.visib_fract)]) for b in bins}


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
    """Per instance (N,), whether it counts towards :func:`summarise`'s ``proj_2d_5px`` and ``add_adi_10pct``:
    :func:`training.metrics.accuracy` of its own error, with summarise's errors and thresholds, is 1."""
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

    Correctness is :func:`summarise`'s: ``proj_2d_5px`` (2D < 5 px) and ``add_adi_10pct`` (AD{D|I} < 10 % of
    the diameter). Keys:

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


def write_results_csv(rows: Sequence[ResultRow], path: Path) -> None:
    """Write ``rows`` in the BOP results format (see the module docstring)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RESULTS_HEADER)
        for r in rows:
            writer.writerow(
                [
                    r.scene_id,
                    r.im_id,
                    r.obj_id,
                    f"{r.score:.6f}",
                    " ".join(f"{v:.8f}" for v in np.asarray(r.R_m2c).reshape(9)),
                    " ".join(f"{v:.6f}" for v in np.asarray(r.t_m2c).reshape(3)),
                    f"{r.time_s:.6f}" if r.time_s >= 0 else "-1",
                ]
            )


@dataclass
class Evaluation:
    """Everything one evaluation produced."""

    results: list[InstanceResult]
    rows: list[ResultRow]
    metrics: dict[str, Any]
    curves: dict[str, Any]


def evaluate_models(dataset: BopDataset, models: Sequence[EvalModel], config: EvalConfig) -> Evaluation:
    """Run every model on the frames of ``dataset`` that show its object and score the poses."""
    if not models:
        raise EvaluationError("no models to evaluate")
    if config.sampling not in SAMPLINGS:
        raise EvaluationError(f"sampling must be one of {SAMPLINGS}, got {config.sampling!r}")
    if config.sampling == "mask":
        if not config.gt_region:
            raise EvaluationError("mask sampling is an oracle on the ground-truth region: it needs gt_region")
        for m in models:
            patch_estimator(m)
    names = [m.meta.name for m in models]
    if len(set(names)) != len(names):
        raise EvaluationError(f"model names must be unique, got {names}")
    for m in models:
        if m.meta.obj_id not in dataset.models_info:
            raise EvaluationError(f"model {m.meta.name!r}: object {m.meta.obj_id} is not in the dataset's models")
        if not config.gt_region and isinstance(m.estimator, HolisticEstimator) and m.estimator.detector is None:
            raise EvaluationError(
                f"model {m.meta.name!r} is a holistic baseline without a detector: evaluate it with --gt-region, "
                "or load it with a detector_models_dir holding the object's patch network"
            )
    pts = {m.meta.obj_id: model_points(dataset.model_path(m.meta.obj_id), config.max_model_points) for m in models}
    symmetries = {m.meta.name: symmetry_transforms(dataset, m.meta.obj_id) if m.symmetric else IDENTITY for m in models}
    all_frames = dataset.frames()
    frames_of = {
        m.meta.name: [f for f in all_frames if any(i.obj_id == m.meta.obj_id for i in f.instances)][: config.limit]
        for m in models
    }
    todo = sorted({(f.scene_id, f.im_id): f for fs in frames_of.values() for f in fs}.items())
    wanted = {name: {(f.scene_id, f.im_id) for f in fs} for name, fs in frames_of.items()}
    results: list[InstanceResult] = []
    rows: list[ResultRow] = []
    n_posed = n_px5 = 0
    bar = tqdm(todo, desc=f"eval {config.split}", unit="img", disable=not config.progress)
    for key, frame in bar:
        image = dataset.rgb(frame)
        for m in models:
            if key in wanted[m.meta.name]:
                res, rws = evaluate_frame(
                    m,
                    frame,
                    image,
                    pts[m.meta.obj_id],
                    dataset.models_info[m.meta.obj_id].diameter_mm,
                    config,
                    symmetries[m.meta.name],
                    partial(dataset.mask_visib, frame),
                )
                results += res
                rows += rws
                n_posed += sum(r.pose is not None for r in res)
                n_px5 += sum(r.proj_2d_px < metrics.PROJ_2D_THRESHOLD_PX for r in res)
        bar.set_postfix(poses=f"{n_posed}/{len(results)}", px5=f"{n_px5 / max(1, len(results)):.2f}")
    per_object = {}
    per_object_curves = {}
    per_object_occlusion_curves = {}
    for m in models:
        mine = [r for r in results if r.model == m.meta.name]
        per_object[m.meta.name] = {
            "obj_id": m.meta.obj_id,
            "diameter_mm": dataset.models_info[m.meta.obj_id].diameter_mm,
            "symmetric": m.symmetric,
            "metric_3d": "ADI" if m.symmetric else "ADD",
            "rescale": m.meta.rescale.model_dump() if m.rescaled and m.meta.rescale is not None else None,
            "rescaled_poses": sum(r.pose is not None and r.pose.rescaled for r in mine),
            "corner_noise": m.meta.corner_noise.model_dump() if m.weighted and m.meta.corner_noise else None,
            "refined_poses": sum(r.pose is not None and r.pose.refined for r in mine) if m.refined else None,
            "summary": summarise(mine),
            "by_occlusion": breakdown(mine),
            "calibration": calibration(mine),
        }
        per_object_curves[m.meta.name] = curves(mine)
        per_object_occlusion_curves[m.meta.name] = curves_by_occlusion(mine)
    report = {
        "split": config.split,
        "config": {
            "num_patches": config.num_patches,
            "seed": config.seed,
            "limit": config.limit,
            "gt_region": config.gt_region,
            "sampling": config.sampling,
            "max_model_points": config.max_model_points,
            "estimator": asdict(config.estimator),
        },
        "environment": environment.describe(),
        "notes": {
            "rates": "fractions in [0, 1] of ground-truth instances; a missing pose is a failure (infinite error)",
            "proj_2d_5px": "mean 2D reprojection error of the model points < 5 px",
            "add_adi_10pct": "ADD (ADI for symmetric models) < 10 % of the dataset's diameter",
            "auc_adds_10cm": "area under the ADD-S accuracy curve for thresholds 0-100 mm, normalised: perfect = 1.0",
            "errors": "mean / median over the instances that received a pose",
            "timing_ms": "per instance, of the estimator call that produced its pose",
            "calibration": (
                "pose score vs correctness: per min_score s, coverage (poses with score >= s over all instances) "
                "and the rates among them; reliability bins of the score; ROC AUC of score vs 2D-5px correctness"
            ),
        },
        "occlusion_bins": [asdict(b) for b in OCCLUSION_BINS],
        "objects": per_object,
        "overall": {
            "summary": summarise(results),
            "by_occlusion": breakdown(results),
            "calibration": calibration(results),
        },
    }
    return Evaluation(
        results=results,
        rows=rows,
        metrics=report,
        curves={
            "objects": per_object_curves,
            "overall": curves(results),
            "by_occlusion": {
                "objects": per_object_occlusion_curves,
                "overall": curves_by_occlusion(results),
            },
        },
    )


def write_evaluation(evaluation: Evaluation, out_dir: Path) -> None:
    """``results.csv``, ``metrics.json`` and ``curves.json`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_results_csv(evaluation.rows, out / RESULTS_FILE)
    (out / METRICS_FILE).write_text(json.dumps(evaluation.metrics, indent=2, allow_nan=False) + "\n")
    (out / CURVES_FILE).write_text(json.dumps(evaluation.curves, allow_nan=False) + "\n")


def load_models(
    models_dir: Path, names: Sequence[str], config: EstimatorConfig, detector_models_dir: Path | None = None
) -> list[EvalModel]:
    """The service's estimators for ``models_dir/<name>/model.onnx`` (all of them when ``names`` is empty).

    A patch network gets a :class:`PoseEstimator`; a holistic baseline (metadata ``family`` ``holistic-*``) a
    :class:`service.holistic.HolisticEstimator` whose detector, for detection in the loop, is the detection
    pass of the patch network of the same object in ``detector_models_dir`` (:func:`patch_detector`).
    Without ``detector_models_dir`` a baseline has no detector and needs ``EvalConfig.gt_region``; with it a
    patch network, too, poses in that detector's regions (:class:`DetectedBy`), so that methods compared on
    a split share one detection.
    """
    loaded = [OnnxModel.load(p) for p in find_model_files(models_dir)]
    if names:
        by_name = {m.meta.name: m for m in loaded}
        missing = sorted(set(names) - set(by_name))
        if missing:
            raise EvaluationError(f"no model named {missing} in {models_dir} (found {sorted(by_name)})")
        loaded = [by_name[n] for n in names]
    if not loaded:
        raise EvaluationError(f"no models found in {models_dir}")
    if detector_models_dir is None:
        return [eval_model(m, config) for m in loaded]
    detectors = [OnnxModel.load(p) for p in find_model_files(detector_models_dir)]
    return [
        eval_model(m, config, patch_detector(detectors, m.meta.obj_id, config, detector_models_dir)) for m in loaded
    ]


def eval_model(model: OnnxModel, config: EstimatorConfig, detector: Detector | None = None) -> EvalModel:
    """``model`` with the estimator its metadata's ``family`` calls for, detecting with ``detector`` when given
    (see :func:`load_models`)."""
    if model.meta.family == "patch-heatmap":
        own_config = config.for_model(model.meta)
        try:
            mesh = model.load_mesh() if own_config.refine else None
            own = PoseEstimator(model.meta, model.predict, own_config, mesh)
        except CalibrationMismatchError as exc:
            raise EvaluationError(f"{exc}; or evaluate with --no-rescale --no-weighted-pnp") from exc
        except ModelLoadError as exc:
            raise EvaluationError(str(exc)) from exc
        estimator: Estimator = own if detector is None else DetectedBy(own, detector, config.max_instances)
        return EvalModel(
            meta=model.meta,
            estimator=estimator,
            rescaled=own_config.rescale,
            weighted=own_config.weighted_pnp,
            refined=own_config.refine,
        )
    refine = config.for_model(model.meta).refine  # only where the model names a mesh, as for the patch networks
    holistic = HolisticEstimatorConfig(
        max_instances=config.max_instances, pnp=config.pnp, refine=refine, refine_config=config.refine_config
    )
    try:
        mesh = model.load_mesh() if holistic.refine else None
    except ModelLoadError as exc:
        raise EvaluationError(str(exc)) from exc
    estimator = HolisticEstimator(model.meta, model.predict, holistic, detector, mesh)
    return EvalModel(meta=model.meta, estimator=estimator, refined=holistic.refine)


def patch_detector(models: Sequence[OnnxModel], obj_id: int, config: EstimatorConfig, models_dir: Path) -> Detector:
    """The detection pass of the one patch network of ``obj_id`` among ``models`` (those of ``models_dir``, loaded
    once for all the evaluated models), as a holistic detector."""
    patch = [m for m in models if m.meta.obj_id == obj_id and m.meta.family == "patch-heatmap"]
    if len(patch) != 1:
        raise EvaluationError(
            f"detection for object {obj_id} needs exactly one patch network of it in {models_dir}, "
            f"found {[m.meta.name for m in patch]}"
        )
    detection_only = replace(config, rescale=False, weighted_pnp=False, refine=False)  # they act on poses only
    return pose_estimator_detector(PoseEstimator(patch[0].meta, patch[0].predict, detection_only))


def evaluate_split(
    dataset_root: Path,
    models_dir: Path,
    out_dir: Path | None = None,
    config: EvalConfig = EvalConfig(),
    detector_models_dir: Path | None = None,
) -> dict[str, Any]:
    """Evaluate the models of ``models_dir`` on ``dataset_root``'s split; writes the outputs when ``out_dir``.

    ``detector_models_dir``: where holistic baselines find their detector (:func:`load_models`).
    Returns the ``metrics.json`` content.
    """
    models = load_models(models_dir, config.objects, config.estimator, detector_models_dir)
    evaluation = evaluate_models(BopDataset(Path(dataset_root), config.split), models, config)
    if out_dir is not None:
        write_evaluation(evaluation, out_dir)
    return evaluation.metrics


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose eval", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset root")
    p.add_argument("--split", default="test", help="split directory of the dataset (default: test)")
    p.add_argument("--models", type=Path, required=True, help="directory of models/<name>/model.onnx")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--objects", nargs="+", default=[], metavar="NAME", help="model names (comma or space separated)")
    p.add_argument("--num-patches", type=int, default=64, help="patches sampled per region (default: 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=None, help="at most N frames per object")
    p.add_argument("--gt-region", action="store_true", help="skip detection: use the ground-truth region")
    p.add_argument("--max-model-points", type=int, default=2000)
    service = Settings.model_fields  # the service's defaults, so that eval measures what it serves
    p.add_argument(
        "--aggregation",
        default=service["aggregation"].default,
        choices=sorted(AGGREGATION_RULES),
        help="heatmap aggregation rule, as the service runs (default: %(default)s); the rescaled pass and the "
        "weighted corners need a calibration for it (patchpose calibrate --aggregation)",
    )
    p.add_argument(
        "--pose-rule",
        default=EstimatorConfig.pose_rule,
        choices=POSE_RULES,
        help=f"pose from each corner's global maximum, or from its local maxima (default: {EstimatorConfig.pose_rule})",
    )
    p.add_argument(
        "--sampling",
        default="uniform",
        choices=(*SAMPLINGS, "guided"),
        help="patch centres: uniform in the region, guided by a first pass (the estimator's sampling rule), "
        "or the oracle on the visible mask (needs --gt-region)",
    )
    p.add_argument(
        "--detector-models", type=Path, default=None, metavar="DIR",
        help="detect with the object's patch network in DIR: needed by holistic baselines (or --gt-region); "
        "patch networks then share that detection",
    )  # fmt: skip
    p.add_argument(
        "--rescale", action=argparse.BooleanOptionalAction, default=service["rescale"].default,
        help="re-estimate each pose with the object resized to its calibrated distance, for models that carry the "
        "calibration (patchpose calibrate), as the service does (default); --no-rescale: the paper's single pass",
    )  # fmt: skip
    p.add_argument(
        "--weighted-pnp", action=argparse.BooleanOptionalAction, default=service["weighted_pnp"].default,
        help="refine each pose with the corners weighted by the model's calibrated corner noise, for models that "
        "carry it, as the service does (default); --no-weighted-pnp: the corners weigh alike (the paper)",
    )  # fmt: skip
    p.add_argument(
        "--refine", action=argparse.BooleanOptionalAction, default=service["refine"].default,
        help="refine each pose's translation on the object's silhouette (service.refine), for models that ship their "
        "mesh, as the service does (default: %(default)s); --no-refine: the patch network's translation",
    )  # fmt: skip
    p.add_argument(
        "--refine-rotation", action=argparse.BooleanOptionalAction, default=service["refine_rotation"].default,
        help="with --refine, also refine the rotation about the camera's x and y axes on the silhouette, as the "
        "service does with PATCHPOSE_REFINE_ROTATION (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--refine-rotation-rounds", type=int, default=service["refine_rotation_rounds"].default, metavar="N",
        help="with --refine-rotation, rounds of the rotation search, each followed by the translation again, as the "
        "service does with PATCHPOSE_REFINE_ROTATION_ROUNDS (default %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--refine-parts", action=argparse.BooleanOptionalAction, default=service["refine_parts"].default,
        help="with --refine, score the mesh's parts of one colour as regions too (service.parts), as the service "
        "does with PATCHPOSE_REFINE_PARTS (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--refine-set", default="", metavar="NAME=VALUE,...",
        help="with --refine, fields of service.refine.RefineConfig replaced (Python literals; after the flags "
        "above), e.g. warp_subpixel=2,exclusion_px=1.0 (tried, docs/benchmark.md)",
    )  # fmt: skip
    p.add_argument(
        "--detect-candidates", type=int, default=service["detect_candidates"].default, metavar="N",
        help="with detection, the best N detections each get a pose and the highest pose score is kept, as the "
        "service does (default %(default)s); 1: the paper, the best detection score",
    )  # fmt: skip
    p.add_argument("--plots", action="store_true", help=f"also write {' and '.join(PLOT_FILES)} (accuracy curves)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(list(argv))
    if args.refine_rotation_rounds < 1:
        p.error(f"--refine-rotation-rounds must be at least 1, got {args.refine_rotation_rounds}")
    if args.detect_candidates < 1:
        p.error(f"--detect-candidates must be at least 1, got {args.detect_candidates}")
    try:
        args.refine_config = config_with(
            RefineConfig(rotation=args.refine_rotation, rotation_rounds=args.refine_rotation_rounds,
                         parts=args.refine_parts),
            args.refine_set,
        )  # fmt: skip
    except ValueError as exc:
        p.error(f"--refine-set: {exc}")
    return args


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    names = tuple(n for arg in args.objects for n in arg.split(",") if n)
    config = EvalConfig(
        split=args.split,
        objects=names,
        num_patches=args.num_patches,
        seed=args.seed,
        limit=args.limit,
        gt_region=args.gt_region,
        max_model_points=args.max_model_points,
        estimator=EstimatorConfig(
            aggregation=args.aggregation,
            pose_rule=args.pose_rule,
            sampling="guided" if args.sampling == "guided" else "uniform",
            rescale=args.rescale,
            weighted_pnp=args.weighted_pnp,
            refine=args.refine,
            refine_config=args.refine_config,
            detect_candidates=args.detect_candidates,
        ),
        progress=not args.no_progress,
        sampling="uniform" if args.sampling == "guided" else args.sampling,
    )
    try:
        report = evaluate_split(args.dataset, args.models, args.out, config, args.detector_models)
    except EvaluationError as exc:
        print(f"patchpose eval: {exc}", file=sys.stderr)
        return 2
    if args.plots:
        from training.plots import write_eval_plots  # training.plots reads this module's outputs

        write_eval_plots(args.out)
    o = report["overall"]["summary"]
    print(
        f"{o['n_instances']} instances: 2D-5px {o['proj_2d_5px']}, AD{{D|I}}-10% {o['add_adi_10pct']}, "
        f"AUC ADD-S {o['auc_adds_10cm']}; wrote {args.out}"
    )
    return 0
