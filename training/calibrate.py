"""``patchpose calibrate``: measure a patch network's corner noise and depth bias and store them in its ONNX file.

The rescaled pass (:mod:`service.pipeline.rescale`) shows every object at ``distance_mm`` before its final
pass; there the network's remaining error of ``|t_m2c|`` is, to first order, one relative bias. This
command runs that estimator (with zero bias) on the ground-truth regions of held-out renders (a
validation split, never the test split the model is reported on) and measures, in order:

1. the **corner noise** (:class:`service.metadata.CornerNoise`, :mod:`service.corner_noise`): the median
   distance of the final pass's corner peaks from the true projected corners (of the ground-truth pose
   equivalent under the object's symmetries closest to the estimate), at each depth rank under the
   ground-truth pose, with the corners weighted alike;
2. the **depth bias**: the median over the poses of ``|t_est| / |t_gt| - 1`` with the corners weighted by
   that noise model, as the service runs (:class:`service.metadata.RescaleCalibration`).

Both depend on the heatmap aggregation rule (``--aggregation``, default: the service's); each records the
rule, and an estimator running another rule refuses them.

Both are written into the model's ``metadata_props`` (the rest of the file is unchanged), and the measured
numbers, with the single-pass and the unweighted estimators' for comparison, to ``rescale.json`` beside it.

The default distance is the far end of the model's training range (``config.json``'s
``train.distance_range_mm``): there the pass mostly shrinks images (``INTER_AREA``) rather than enlarging them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from service.corner_noise import median_error_by_rank
from service.heatmaps import MEAN
from service.metadata import CornerNoise, ModelMetadata, RescaleCalibration
from service.model import MODEL_FILE, OnnxModel
from service.pipeline.config import PAPER, PipelineConfig
from service.pipeline.estimator import Components, PoseEstimator
from training.bop import BopDataset
from training.eval.run import gt_region_poses
from training.eval.scoring import corner_match, model_points, symmetry_transforms
from training.export import CONFIG_FILE, write_metadata
from training.metrics import relative_depth_error
from training.research.aggregation import AGGREGATIONS, get_aggregation

REPORT_FILE = "rescale.json"
MAX_DEPTH_BIAS = 0.5
"""The largest ``|depth_bias|`` a calibration stores (:class:`service.metadata.RescaleCalibration`'s bound)."""


class CalibrationError(RuntimeError):
    """The calibration could not be measured (no model, no distance, no pose)."""


MODEL_POINTS = 2000
"""Mesh points of the symmetry search that picks the ground-truth corners (as ``patchpose eval``'s default)."""


@dataclass(frozen=True)
class PoseErrors:
    """The poses' relative ``|t|`` errors ``|t_est| / |t_gt| - 1`` and corner errors, and the regions without one.

    ``corner_px[m]``: the 8 distances (px) of pose ``m``'s corner points from the true projected corners;
    ``ranks[m]``: those corners' depth ranks under the ground-truth pose (:func:`service.corner_noise.depth_ranks`).
    """

    relative: tuple[float, ...]
    corner_px: tuple[tuple[float, ...], ...]
    ranks: tuple[tuple[int, ...], ...]
    failures: int

    def summary(self) -> dict[str, float | int]:
        r = np.asarray(self.relative)
        q10, q25, q50, q75, q90 = np.percentile(r, [10, 25, 50, 75, 90])
        return {
            "n_poses": len(r),
            "failures": self.failures,
            "median": float(q50),
            "p10": float(q10),
            "p25": float(q25),
            "p75": float(q75),
            "p90": float(q90),
            "median_abs": float(np.median(np.abs(r))),
        }


def pose_errors(
    estimator: PoseEstimator, dataset: BopDataset, num_patches: int, seed: int, limit: int | None, progress: bool
) -> PoseErrors:
    """The estimator's :class:`PoseErrors` on the ground-truth regions of the split's visible instances."""
    meta = estimator.meta
    corners_3d = meta.corners_3d()
    pts = model_points(dataset.model_path(meta.obj_id), MODEL_POINTS)
    symmetries = symmetry_transforms(dataset, meta.obj_id)
    rel: list[float] = []
    corner_px: list[tuple[float, ...]] = []
    ranks: list[tuple[int, ...]] = []
    failures = 0
    for frame, inst, pose in gt_region_poses(estimator, dataset, num_patches, seed, limit, progress):
        if pose is None:
            failures += 1
            continue
        rel.append(relative_depth_error(pose.t_m2c, inst.t_m2c))
        match = corner_match(pose, inst, corners_3d, pts, frame.K, symmetries)
        corner_px.append(tuple(float(e) for e in match.error_px))
        ranks.append(tuple(int(r) for r in match.ranks))
    return PoseErrors(relative=tuple(rel), corner_px=tuple(corner_px), ranks=tuple(ranks), failures=failures)


def training_far_distance(model_dir: Path) -> float:
    """The far end of ``train.distance_range_mm`` in ``model_dir/config.json``."""
    path = model_dir / CONFIG_FILE
    if not path.is_file():
        raise CalibrationError(f"{path} not found: give --distance")
    rng = json.loads(path.read_text()).get("train", {}).get("distance_range_mm")
    if not rng:
        raise CalibrationError(f"{path} has no train.distance_range_mm: give --distance")
    return float(rng[1])


def with_calibration(meta: ModelMetadata, rescale: RescaleCalibration, noise: CornerNoise | None) -> ModelMetadata:
    """``meta`` with its ``rescale`` and ``corner_noise`` fields replaced (validated like a loaded file)."""
    update = {"rescale": rescale.model_dump(), "corner_noise": None if noise is None else noise.model_dump()}
    try:
        return ModelMetadata.model_validate({**meta.model_dump(), **update})
    except ValueError as exc:
        raise CalibrationError(f"the measured calibration is not a valid one for {meta.name!r}: {exc}") from exc


def calibrate(
    model_dir: Path,
    dataset_root: Path,
    split: str,
    distance_mm: float | None = None,
    passes: int = 1,
    max_zoom: float = 2.0,
    num_patches: int = 64,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = True,
    aggregation: str = "mean",
) -> dict[str, Any]:
    """Measure and store the calibration of ``model_dir/model.onnx`` (module docstring) for the heatmap
    ``aggregation`` rule; returns the report."""
    path = model_dir / MODEL_FILE
    if not path.is_file():
        raise CalibrationError(f"no {MODEL_FILE} in {model_dir}")
    model = OnnxModel.load(path)
    if model.meta.family != "patch-heatmap":
        raise CalibrationError(f"{path} is a {model.meta.family} model: only patch networks are rescaled")
    distance = training_far_distance(model_dir) if distance_mm is None else distance_mm
    dataset = BopDataset(dataset_root, split)
    measured_on = f"{dataset_root.name}/{split}"
    zero = RescaleCalibration(
        distance_mm=distance,
        passes=passes,
        depth_bias=0.0,
        max_zoom=max_zoom,
        measured_on=measured_on,
        n_images=1,
        aggregation=aggregation,
    )
    unbiased = with_calibration(model.meta, zero, None)

    components = Components(aggregation=get_aggregation(aggregation))

    def errors(meta: ModelMetadata, config: PipelineConfig) -> PoseErrors:
        estimator = PoseEstimator(meta, model.predict, config, components=components)
        return pose_errors(estimator, dataset, num_patches, seed, limit, progress)

    single_pass = PAPER
    single = errors(unbiased, single_pass)
    rescaled = errors(unbiased, replace(single_pass, rescale=True))
    if not rescaled.relative:
        raise CalibrationError(f"no pose on {measured_on}: nothing to calibrate")
    noise = CornerNoise(
        median_error_px=tuple(float(e) for e in median_error_by_rank(rescaled.corner_px, rescaled.ranks)),
        measured_on=measured_on,
        n_poses=len(rescaled.corner_px),
        aggregation=aggregation,
    )
    weighted = errors(with_calibration(model.meta, zero, noise), replace(single_pass, rescale=True, weighted_pnp=True))
    if not weighted.relative:
        raise CalibrationError(f"no pose on {measured_on} with the corners weighted: nothing to calibrate")
    bias = float(np.median(weighted.relative))
    if not abs(bias) < MAX_DEPTH_BIAS:
        raise CalibrationError(
            f"the model is too far off to calibrate: its median distance error on {measured_on} is {100 * bias:+.0f} % "
            f"(the rescaled pass corrects less than ±{100 * MAX_DEPTH_BIAS:.0f} %), so it has not learnt the object: "
            "check its training (the renders' texture, the iterations) before calibrating"
        )
    rescale = zero.model_copy(update={"depth_bias": bias, "n_images": len(weighted.relative)})
    write_metadata(path, with_calibration(model.meta, rescale, noise))
    report: dict[str, Any] = {
        "model": model.meta.name,
        "rescale": rescale.model_dump(),
        "corner_noise": noise.model_dump(),
        "relative_depth_error": {
            "single_pass": single.summary(),
            "rescaled": rescaled.summary(),
            "rescaled_weighted": weighted.summary(),
        },
        "num_patches": num_patches,
        "seed": seed,
    }
    (model_dir / REPORT_FILE).write_text(json.dumps(report, indent=2) + "\n")
    return report


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, required=True, help="model directory (models/NAME)")
    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset root with held-out renders")
    p.add_argument("--split", default="val", help="split to measure on (default: val; never the test split)")
    p.add_argument("--distance", type=float, default=None, help="apparent distance mm (default: far end of training)")
    p.add_argument("--passes", type=int, default=1, help="rescaled passes after the first pose (default: 1)")
    p.add_argument("--max-zoom", type=float, default=2.0, help="zoom factor clipped to [1/Z, Z] (default: 2)")
    p.add_argument("--num-patches", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=None, help="at most N frames")
    default = MEAN.name  # the service's rule, so that it finds its calibration
    p.add_argument(
        "--aggregation",
        default=default,
        choices=sorted(AGGREGATIONS),
        help=f"heatmap aggregation rule to calibrate for (default: the service's, {default})",
    )
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        report = calibrate(
            args.model,
            args.dataset,
            args.split,
            args.distance,
            args.passes,
            args.max_zoom,
            args.num_patches,
            args.seed,
            args.limit,
            not args.no_progress,
            args.aggregation,
        )
    except CalibrationError as exc:
        print(f"patchpose calibrate: {exc}", file=sys.stderr)
        return 2
    err = report["relative_depth_error"]
    print(
        f"{report['model']}: median relative |t| error single pass {err['single_pass']['median']:+.4f}, "
        f"rescaled {err['rescaled']['median']:+.4f}, with weighted corners {err['rescaled_weighted']['median']:+.4f} "
        f"(stored as depth_bias); corner noise by depth rank (px, farthest first) "
        f"{' '.join(f'{e:.1f}' for e in report['corner_noise']['median_error_px'])}; wrote {args.model / MODEL_FILE}"
    )
    return 0
