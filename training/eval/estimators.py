"""The estimators under evaluation: :class:`EvalModel` and how ``patchpose eval`` loads them.

For every model ``models/<name>/model.onnx`` a :class:`service.pipeline.estimator.PoseEstimator` is built on
:meth:`service.model.OnnxModel.predict`, exactly as the service does; a holistic baseline gets a
:class:`training.baselines.runtime.HolisticEstimator` (:func:`load_models`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from service.metadata import ModelMetadata
from service.model import ModelLoadError, OnnxModel, find_model_files
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import CalibrationMismatchError, Components, PoseEstimator
from service.pipeline.timing import Timings, recording, stage
from service.pipeline.types import Estimator, PoseResult, Region
from training.baselines.runtime import Detector, HolisticEstimator, HolisticEstimatorConfig, pose_estimator_detector
from training.eval.errors import EvaluationError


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
    """Whether ``estimator`` refines its poses on the object's silhouette (``PipelineConfig.refine``)."""

    @property
    def symmetric(self) -> bool:
        return self.meta.symmetry != "none"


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
        cap = self.max_instances if max_instances is None else max_instances
        with recording() as total:
            with stage("detect"):
                regions = list(self.detector(image_rgb))[:cap]
            poses: list[PoseResult] = []
            for reg in regions:
                found, t = self.estimator.estimate(image_rgb, K, reg, num_patches, seed, 1)
                poses += found
                total.add(t)
        return poses, total


def patch_estimator(model: EvalModel) -> PoseEstimator:
    """The model's estimator as the service's :class:`PoseEstimator` (what patch-sampling ablations need)."""
    est = model.estimator.estimator if isinstance(model.estimator, DetectedBy) else model.estimator
    if not isinstance(est, PoseEstimator):
        raise EvaluationError(
            f"model {model.meta.name!r}: mask sampling needs a PoseEstimator, got {type(est).__name__}"
        )
    return est


def load_models(
    models_dir: Path,
    names: Sequence[str],
    config: PipelineConfig,
    detector_models_dir: Path | None = None,
    components: Components = Components(),
) -> list[EvalModel]:
    """The service's estimators for ``models_dir/<name>/model.onnx`` (all of them when ``names`` is empty).

    A patch network gets a :class:`PoseEstimator`; a holistic baseline (metadata ``family`` ``holistic-*``) a
    :class:`training.baselines.runtime.HolisticEstimator` whose detector, for detection in the loop, is the detection
    pass of the patch network of the same object in ``detector_models_dir`` (:func:`patch_detector`).
    Without ``detector_models_dir`` a baseline has no detector and needs ``EvalConfig.gt_region``; with it a
    patch network, too, poses in that detector's regions (:class:`DetectedBy`), so that methods compared on
    a split share one detection. Patch networks run ``components`` (default: the service's).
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
        return [eval_model(m, config, None, components) for m in loaded]
    detectors = [OnnxModel.load(p) for p in find_model_files(detector_models_dir)]
    return [
        eval_model(m, config, patch_detector(detectors, m.meta.obj_id, config, detector_models_dir), components)
        for m in loaded
    ]


def eval_model(
    model: OnnxModel,
    config: PipelineConfig,
    detector: Detector | None = None,
    components: Components = Components(),
) -> EvalModel:
    """``model`` with the estimator its metadata's ``family`` calls for, detecting with ``detector`` when given
    (see :func:`load_models`)."""
    if model.meta.family == "patch-heatmap":
        own_config = config.for_model(model.meta)
        try:
            mesh = model.load_mesh() if own_config.refine else None
            own = PoseEstimator(model.meta, model.predict, own_config, mesh, components)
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


def patch_detector(models: Sequence[OnnxModel], obj_id: int, config: PipelineConfig, models_dir: Path) -> Detector:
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
