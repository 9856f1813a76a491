"""PoseEstimator: the pipeline of one model, camera -> detect -> propose -> rescale -> refine, in
:meth:`PoseEstimator.estimate`.

* camera (:mod:`.camera`): the image resampled into the model's own camera where the request's focal length
  differs; every later stage runs there, and the poses' ``corners_2d`` and ``region`` come back in the
  request's pixels (``R``, ``t`` are the same in both);
* detect (:mod:`.detect`), unless a region is given: the ``max(detect_candidates, max_instances)`` best
  detections over the pyramid's levels (``detect_scales``); each detection's first pass runs at its level;
* propose (:mod:`.propose`): per region, patches -> heatmaps -> aggregation -> corner peaks -> PnP; with
  detection the ``max_instances`` poses of highest pose score are kept, best first;
* rescale (:mod:`.rescale`, ``PipelineConfig.rescale``): each pose again at the calibrated apparent distance;
* refine (:mod:`.refine`, ``PipelineConfig.refine``): each pose on the image's colours around its silhouette.

One ``numpy`` generator seeded by the call's ``seed`` drives every random draw (patch centres, RANSAC seeds) in
that order, so a seed gives the same poses on one machine. Each stage records its time (:mod:`.timing`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ParamSpec, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.heatmaps import MEAN, Aggregation
from service.metadata import ModelMetadata
from service.pipeline.camera import ModelCamera
from service.pipeline.config import PAPER, PipelineConfig
from service.pipeline.detect import Detector, pyramid
from service.pipeline.propose import GlobalMaxima, PatchSampler, PoseRuleFactory, Proposer, UniformSampler
from service.pipeline.refine import refiner_for
from service.pipeline.rescale import Rescaler
from service.pipeline.timing import Timings, recording
from service.pipeline.types import Detection, PoseResult, Predict, Region, check_image, request_K, square_region
from service.ply import TriangleMesh
from service.refinement.score import DistanceField, signed_distance
from service.undistort import is_distorted
from service.virtual_camera import View
from service.zoom import map_points

StageArgs = ParamSpec("StageArgs")
StageResult = TypeVar("StageResult")


class CalibrationMismatchError(ValueError):
    """A model's rescale or corner noise calibration was measured with another aggregation rule than the one run."""


@dataclass(frozen=True)
class Components:
    """The pipeline's swappable parts. The service runs these defaults; ``training.research`` holds the others."""

    aggregation: Aggregation = MEAN
    sampler: PatchSampler = field(default_factory=UniformSampler)
    pose_rule: PoseRuleFactory = GlobalMaxima
    distance_field: DistanceField = signed_distance


class PoseEstimator:
    """The pipeline of one object's network: ``meta`` describes it, ``predict`` runs it; ``mesh``, the object's,
    is needed by ``config.refine``. ``ValueError`` for a configuration the model cannot run (a missing
    calibration or mesh, a detection stride off the heatmap lattice), :class:`CalibrationMismatchError` for a
    calibration measured with another aggregation rule."""

    def __init__(
        self,
        meta: ModelMetadata,
        predict: Predict,
        config: PipelineConfig = PAPER,
        mesh: TriangleMesh | None = None,
        components: Components = Components(),
    ) -> None:
        self.meta = meta
        self.predict = predict
        self.config = config
        if config.rescale and meta.rescale is None:
            raise ValueError(f"model {meta.name!r} carries no rescale calibration (run patchpose calibrate)")
        if config.weighted_pnp and meta.corner_noise is None:
            raise ValueError(f"model {meta.name!r} carries no corner noise calibration (run patchpose calibrate)")
        rescale = meta.rescale if config.rescale else None
        noise = meta.corner_noise if config.weighted_pnp else None
        for what, cal in (("rescale", rescale), ("corner noise", noise)):
            if cal is not None and cal.aggregation != components.aggregation.name:
                raise CalibrationMismatchError(
                    f"model {meta.name!r}'s {what} calibration was measured with the {cal.aggregation!r} "
                    f"aggregation, not {components.aggregation.name!r}: calibrate it for that rule "
                    f"(patchpose calibrate --aggregation {components.aggregation.name})"
                )
        self.detector = Detector(meta, predict, config)
        rule = components.pose_rule(meta.corners_3d(), config.pnp, noise)
        self.proposer = Proposer(meta, predict, components.aggregation, components.sampler, rule)
        self.rescaler = None if rescale is None else Rescaler(rescale, self.proposer)
        self.refiner = refiner_for(meta.name, config.refine, config.refine_config, mesh, components.distance_field)
        self.camera = ModelCamera(meta, config.camera_tolerance)
        self.grid = self.proposer.grid
        self._K = meta.camera.K()

    def detect(
        self,
        image_rgb: NDArray[np.uint8],
        max_instances: int | None = None,
        K: NDArray[np.float64] | None = None,
        distortion: ArrayLike | None = None,
    ) -> list[Detection]:
        """Detections in ``image_rgb`` (H, W, 3) uint8 seen with ``K`` (3, 3) (default: the model's camera) and lens
        ``distortion`` (as :meth:`estimate`), best first, at most ``max_instances`` (default: the configured number).
        They are found in the model's camera; ``centre_xy`` and ``region`` are pixels of ``image_rgb``."""
        check_image(image_rgb)
        wanted = self.config.max_instances if max_instances is None else max_instances
        seen = self.camera(image_rgb, request_K(K, self._K), distortion)
        view = seen.view
        found = self.detector(view.image, wanted, pyramid(view.image, view.K, self.config.detect_scales))
        return [seen.detection_to_caller(d) for d in found]

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
        sampler: PatchSampler | None = None,
        cancel: Callable[[], None] | None = None,
        distortion: ArrayLike | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        """Poses in ``image_rgb`` (H, W, 3) uint8 RGB with intrinsics ``K`` (3, 3) (default: the model's camera)
        and lens ``distortion`` (OpenCV's ``k1, k2, p1, p2[, k3]``; default none), best first, and the time each
        stage took. The poses are in the undistorted camera's frame; their ``corners_2d`` and ``region`` are
        pixels of ``image_rgb``, and ``region`` is the given one where one is given.

        Detection picks the regions unless ``region`` is given; ``seed`` makes patch sampling and RANSAC
        reproducible; ``num_patches`` and ``max_instances`` override the configured ones. Regions whose PnP fails
        are dropped, so the list may be empty. ``sampler`` replaces the configured patch sampler for the first
        pass (an evaluation seam, e.g. an oracle's centres; it needs ``region`` and the model's own undistorted
        camera, ``ValueError`` otherwise).
        ``cancel`` is called before detection and before each region's pose, rescaled pass and refinement; what it
        raises (a cancelled request's error) ends the call there.
        """
        check_image(image_rgb)
        if sampler is not None and region is None:
            raise ValueError("a first-pass sampler needs the region it samples in")
        K = request_K(K, self._K)
        if sampler is not None and (not self.camera.native(K) or is_distorted(distortion)):
            raise ValueError("a first-pass sampler's centres are pixels of the model's own camera, not of K")
        n = self.config.num_patches if num_patches is None else num_patches
        wanted = self.config.max_instances if max_instances is None else max_instances
        detect, propose = _after(cancel, self.detector), _after(cancel, self.proposer)
        with recording() as timings:
            seen = self.camera(image_rgb, K, distortion)
            view = seen.view
            rng = np.random.default_rng(seed)
            if region is not None:
                found = propose(view.image, view.K, seen.region_in(region), n, rng, sampler)
                firsts = [] if found is None else [(found, 1.0)]
            else:
                levels = pyramid(view.image, view.K, self.config.detect_scales)
                detections = detect(view.image, max(wanted, self.config.detect_candidates), levels)
                side = self.meta.region_size_px
                found_at = [(_first_pass(propose, levels[d.scale], d, side, n, rng), d.scale) for d in detections]
                firsts = [(p, scale) for p, scale in found_at if p is not None]
                # best pose score first; sorted() is stable, so detection order breaks ties
                firsts = sorted(firsts, key=lambda ps: -ps[0].score)[:wanted]
            poses = [p for p, _ in firsts]
            if self.rescaler is not None:
                rescale = _after(cancel, self.rescaler)
                poses = [rescale(view.image, view.K, p, n, rng, level) for p, level in firsts]
            if self.refiner is not None:
                refine = _after(cancel, self.refiner)
                poses = [refine(p, view.image, view.K) for p in poses]
        return [seen.pose_to_caller(p, region) for p in poses], timings


def _first_pass(
    propose: Callable[..., PoseResult | None],
    level: View,
    d: Detection,
    side: int,
    n: int,
    rng: np.random.Generator,
) -> PoseResult | None:
    """The first pass of detection ``d`` in its pyramid ``level`` (``n`` patches in the region of ``side`` px, the
    model's, around its centre there), with ``corners_2d`` in the frame's pixels and ``region`` the detection's."""
    if not level.resampled:
        return propose(level.image, level.K, d.region, n, rng)
    pose = propose(level.image, level.K, square_region(map_points(level.S, [d.centre_xy])[0], side), n, rng)
    if pose is None:
        return None
    return dataclasses.replace(pose, corners_2d=map_points(np.linalg.inv(level.S), pose.corners_2d), region=d.region)


def _after(
    cancel: Callable[[], None] | None, stage: Callable[StageArgs, StageResult]
) -> Callable[StageArgs, StageResult]:
    """``stage`` called after ``cancel()`` (the cancellation hook of :meth:`PoseEstimator.estimate`), if any."""
    if cancel is None:
        return stage

    def call(*args: StageArgs.args, **kwargs: StageArgs.kwargs) -> StageResult:
        cancel()
        return stage(*args, **kwargs)

    return call
