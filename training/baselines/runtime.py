"""The baselines' runtime, HolisticEstimator: image -> region -> one network pass over the region -> 8 corners -> PnP.

The benchmark's baselines (paper section 5.3, "The Effect of Seeing Occlusions During Training"): BB8 [5]
regresses the 8 projected box corners from the whole object region (``family == "holistic-corners"``),
CPM [27] predicts one heatmap per corner over it (``"holistic-heatmap"``). Unlike
:class:`service.pipeline.estimator.PoseEstimator` the network sees the whole region at once, occluders included.
``predict`` is any callable (``OnnxModel.predict``, a test oracle) mapping normalised inputs
``(N, 3, n, n)`` float32 to ``(N, *meta.output_shape)`` float32.

**Region geometry** (the one definition; ``training.baselines.data`` cuts its training inputs with it).
Image coordinates are continuous with pixel centres on integers (as :func:`service.geometry.project`).

* A region is the square of side ``S = meta.region_size_px`` centred on ``c``. A given
  :class:`~service.pipeline.types.Region` ``(x, y, w, h)`` fixes only the centre, ``c = (x + w / 2, y + h / 2)``
  (the convention of the evaluation's ground-truth regions): the network was trained on regions of side ``S``.
* Normalised region coordinates ``uv = 2 (xy - c) / S``: ``(-1, -1)`` and ``(1, 1)`` are the region's
  top-left and bottom-right borders; corners may lie outside ``[-1, 1]``.
* The input (``n = meta.input_size`` px) samples the region: image point ``x`` lands on input point
  ``x_in = (n / S) L (x - c) + (n - 1) / 2`` (:func:`region_affine`; ``L`` a rotation-scale of the training
  augmentation, the identity at run time), so ``uv = (x_in - (n - 1) / 2) / (n / 2)``. :func:`cut_region`
  warps bilinearly at about one sample per image pixel, then box-filters down by an integer factor (no
  aliasing); pixels outside the image are zero.
* Heatmaps (holistic-heatmap): ``h x w`` cells tile the input; cell ``(r, col)`` is centred on
  ``uv = (2 (col + 0.5) / w - 1, 2 (r + 0.5) / h - 1)`` (:func:`normalised_from_cells`).

**Decoding**: a holistic-corners output ``(16,)`` is ``(u0, v0, u1, v1, ...)`` in the corner order of
:mod:`service.geometry`; a holistic-heatmap output ``(8, h, w)`` (probability per cell) gives each
corner's global maximum with the sub-cell fit of :func:`service.heatmaps.find_peaks`.

**Score** (``PoseResult.score`` in ``[0, 1]``): holistic-heatmap as :class:`PoseEstimator`'s, the mean over
corners of ``min(1, m_k / m_ideal)`` (map mass in the ``(2r+1)^2`` window around the peak against a
training target's, ``r = ceil(2 sigma_px / heatmap_scale_px)`` cells); holistic-corners has no confidence
output, its score is the fraction of the 8 corners that PnP keeps as inliers. Both are multiplied by the
pose's rigid consistency with its corners, as for :class:`PoseEstimator`
(:func:`service.pipeline.propose.pose_from_corners`).

**Refinement** (``HolisticEstimatorConfig.refine``, with the object's mesh): each pose is refined on the image
exactly as :class:`PoseEstimator`'s (:class:`service.pipeline.refine.Refiner`), so that methods compared with the
refinement get the same care.

**Timings** (ms): ``detect_ms`` the detector call; ``infer_ms`` cutting, normalising and ``predict``;
``accumulate_ms`` decoding the corners; ``pnp_ms`` PnP; ``refine_ms`` the refinement. A region whose PnP fails
yields no pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.grid import Canvas
from service.heatmaps import Peaks, find_peaks
from service.metadata import HOLISTIC_FAMILIES, ModelMetadata
from service.patches import normalise
from service.pipeline.estimator import PoseEstimator
from service.pipeline.propose import PeakScore, pose_from_corners
from service.pipeline.refine import refiner_for
from service.pipeline.timing import Timings, recording, stage
from service.pipeline.types import PoseResult, PredictOutputError, Region, check_image, request_K, square_region
from service.ply import TriangleMesh
from service.pnp import PnPConfig
from service.refinement.config import RefineConfig
from service.refinement.score import signed_distance

HolisticPredict = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""Normalised regions ``(N, 3, n, n)`` float32 -> outputs ``(N, *meta.output_shape)`` float32."""

Detector = Callable[[NDArray[np.uint8]], list[Region]]
"""An RGB image ``(H, W, 3)`` uint8 -> the regions of the object in it, best first."""


class HolisticError(ValueError):
    """A holistic estimator cannot be built or cannot run on the request."""


class NotHolisticError(HolisticError):
    """The metadata describes a patch-heatmap network (use :class:`service.pipeline.estimator.PoseEstimator`)."""


class NoRegionError(HolisticError):
    """No region was given and the estimator has no detector."""


@dataclass(frozen=True)
class HolisticEstimatorConfig:
    """Run-time knobs (nothing about the model).

    Attributes:
        max_instances: regions (and so poses) taken from the detector at most.
        pnp: PnP / RANSAC settings.
        refine: refine each pose on the image (module docstring; needs the object's mesh).
        refine_config: the refinement's settings.
    """

    max_instances: int = 1
    pnp: PnPConfig = field(default_factory=PnPConfig)
    refine: bool = False
    refine_config: RefineConfig = field(default_factory=RefineConfig)


def region_centre(region: Region) -> tuple[float, float]:
    """Centre ``(x, y)`` px of a region ``(x, y, w, h)``: ``(x + w / 2, y + h / 2)``."""
    return region.x + region.w / 2, region.y + region.h / 2


def region_affine(
    centre_xy: ArrayLike, side_px: float, size: int, linear: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The ``(2, 3)`` map of image points onto a ``size`` px input: ``x_in = (size / S) L (x - c) + (size - 1) / 2``.

    Args:
        centre_xy: ``(2,)`` region centre ``c`` px.
        side_px: region side ``S`` px.
        size: input side px.
        linear: ``(2, 2)`` rotation-scale ``L`` about the centre (identity when ``None``).
    """
    c = np.asarray(centre_xy, dtype=np.float64).reshape(2)
    L = np.eye(2) if linear is None else np.asarray(linear, dtype=np.float64).reshape(2, 2)
    A = np.empty((2, 3), dtype=np.float64)
    A[:, :2] = (size / side_px) * L
    A[:, 2] = (size - 1) / 2.0 - A[:, :2] @ c
    return A


def cut_region(
    image_rgb: NDArray[np.uint8],
    centre_xy: ArrayLike,
    side_px: float,
    input_size: int,
    linear: ArrayLike | None = None,
) -> NDArray[np.uint8]:
    """The region (``side_px`` square at ``centre_xy``, warped by ``linear``) as an ``(n, n, 3)`` uint8 input.

    Bilinear warp to ``n k`` px (``k = max(1, round(S / n))``, about one sample per image pixel), then a
    ``k x k`` box filter (``cv2.INTER_AREA`` by an integer factor): the geometry of :func:`region_affine`
    with ``size = n`` exactly. Zeros outside the image.
    """
    k = max(1, round(side_px / input_size))
    m = input_size * k
    big = cv2.warpAffine(
        image_rgb,
        region_affine(centre_xy, side_px, m, linear),
        (m, m),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    if k == 1:
        return np.asarray(big, dtype=np.uint8)
    return np.asarray(cv2.resize(big, (input_size, input_size), interpolation=cv2.INTER_AREA), dtype=np.uint8)


def normalised_from_image(xy: ArrayLike, centre_xy: ArrayLike, side_px: float) -> NDArray[np.float64]:
    """Image points ``(..., 2)`` px -> normalised region coordinates ``uv = 2 (xy - c) / S``."""
    return 2.0 * (np.asarray(xy, dtype=np.float64) - np.asarray(centre_xy, dtype=np.float64)) / side_px


def image_from_normalised(uv: ArrayLike, centre_xy: ArrayLike, side_px: float) -> NDArray[np.float64]:
    """Normalised region coordinates ``(..., 2)`` -> image points ``xy = c + uv S / 2`` px."""
    return np.asarray(centre_xy, dtype=np.float64) + np.asarray(uv, dtype=np.float64) * (side_px / 2.0)


def normalised_from_cells(rc: ArrayLike, height: int, width: int) -> NDArray[np.float64]:
    """Fractional heatmap cells ``(..., 2)`` ``(row, col)`` -> ``uv (..., 2)``: cells tile ``[-1, 1]^2``."""
    a = np.asarray(rc, dtype=np.float64)
    return np.stack([2.0 * (a[..., 1] + 0.5) / width - 1.0, 2.0 * (a[..., 0] + 0.5) / height - 1.0], axis=-1)


def cells_from_normalised(uv: ArrayLike, height: int, width: int) -> NDArray[np.float64]:
    """``uv (..., 2)`` -> fractional cells ``(..., 2)`` ``(row, col)``; inverts :func:`normalised_from_cells`."""
    a = np.asarray(uv, dtype=np.float64)
    return np.stack([(a[..., 1] + 1.0) * height / 2.0 - 0.5, (a[..., 0] + 1.0) * width / 2.0 - 0.5], axis=-1)


def corners_from_output(output: NDArray[np.floating]) -> NDArray[np.float64]:
    """A holistic-corners output ``(2K,)`` -> normalised corners ``uv (K, 2)``."""
    return np.asarray(output, dtype=np.float64).reshape(-1, 2)


def heatmap_peaks(maps: NDArray[np.floating]) -> Peaks:
    """Per-corner peaks of a holistic-heatmap output ``(K, h, w)``; ``Peaks.rc`` are fractional cells.

    The corners in normalised region coordinates are ``normalised_from_cells(peaks.rc, h, w)``.
    """
    v = np.asarray(maps)
    return find_peaks(v, Canvas(origin_xy=(0, 0), shape=(v.shape[1], v.shape[2]), scale_px=1))


def pose_estimator_detector(estimator: PoseEstimator, max_regions: int = 8) -> Detector:
    """The detection pass of a patch network (:meth:`PoseEstimator.detect`) as a :data:`Detector`.

    Its regions have the patch model's side; a holistic estimator only takes their centres.
    """

    def detect(image_rgb: NDArray[np.uint8]) -> list[Region]:
        return [d.region for d in estimator.detect(image_rgb, max_regions)]

    return detect


class HolisticEstimator:
    """Pose estimation with one holistic network (``meta`` describes it, ``predict`` runs it).

    ``detector`` finds the regions when :meth:`estimate` gets none (e.g. the detection pass of the same
    object's patch network, :func:`pose_estimator_detector`); without one a region is required.
    """

    def __init__(
        self,
        meta: ModelMetadata,
        predict: HolisticPredict,
        config: HolisticEstimatorConfig = HolisticEstimatorConfig(),
        detector: Detector | None = None,
        mesh: TriangleMesh | None = None,
    ) -> None:
        if meta.family not in HOLISTIC_FAMILIES:
            raise NotHolisticError(f"model {meta.name!r} is a {meta.family} network, not a holistic one")
        if config.max_instances < 0:
            raise ValueError(f"invalid estimator config {config}")
        self._refiner = refiner_for(meta.name, config.refine, config.refine_config, mesh, signed_distance)
        self.meta = meta
        self.predict = predict
        self.config = config
        self.detector = detector
        self.input_size = meta.patch_size  # == meta.input_size (ModelMetadata checks it)
        self._score = PeakScore.of(meta)
        self._K = meta.camera.K()
        self._corners_3d = meta.corners_3d()

    def _inputs(self, image_rgb: NDArray[np.uint8], centres: list[tuple[float, float]]) -> NDArray[np.float32]:
        m = self.meta
        regions = np.stack([cut_region(image_rgb, c, m.region_size_px, self.input_size) for c in centres])
        return normalise(regions, m.mean, m.std)

    def _outputs(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        out = np.asarray(self.predict(x))
        want = (len(x), *self.meta.output_shape)
        if out.shape != want:
            raise PredictOutputError(f"predict returned an output of shape {out.shape}, expected {want}")
        if not np.isfinite(out).all():
            raise PredictOutputError("predict returned non-finite values")
        return out

    def regions(self, image_rgb: NDArray[np.uint8], max_instances: int | None = None) -> list[Region]:
        """The detector's regions in ``image_rgb``, at most ``max_instances``; :class:`NoRegionError` without one."""
        if self.detector is None:
            raise NoRegionError(
                f"holistic model {self.meta.name!r} has no detector: give it a region "
                "(or build it with a detector, e.g. the same object's patch network)"
            )
        cap = self.config.max_instances if max_instances is None else max_instances
        with stage("detect"):
            return list(self.detector(image_rgb))[:cap]

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        """Poses in ``image_rgb`` (H, W, 3) uint8 RGB with intrinsics ``K`` (default: the model's camera).

        The same signature as :meth:`service.pipeline.estimator.PoseEstimator.estimate`; ``num_patches`` does not apply
        (one pass over the whole region) and is ignored. ``region`` fixes the centre of the square region
        (module docstring), otherwise the detector picks up to ``max_instances`` regions. ``seed`` makes
        RANSAC reproducible. Regions whose PnP fails are dropped, so the list may be empty.
        """
        check_image(image_rgb)
        Km = request_K(K, self._K)
        with recording() as timings:
            found = [region] if region is not None else self.regions(image_rgb, max_instances)
            if not found:
                return [], timings
            rng = np.random.default_rng(seed)
            side = self.meta.region_size_px
            centres = [region_centre(r) for r in found]
            with stage("infer"):
                out = self._outputs(self._inputs(image_rgb, centres))
            results = []
            for c, o in zip(centres, out, strict=True):
                with stage("accumulate"):
                    xy, score = self._corners(o, c, side)
                pose = pose_from_corners(self._corners_3d, xy, Km, self.config.pnp, rng, square_region(c, side), score)
                if pose is not None and self._refiner is not None:
                    pose = self._refiner(pose, image_rgb, Km)
                if pose is not None:
                    results.append(pose)
        return results, timings

    def _corners(
        self, output: NDArray[np.float32], centre: tuple[float, float], side: int
    ) -> tuple[NDArray[np.float64], float | None]:
        """The 8 corners ``(8, 2)`` px one output decodes to, and its score (``None`` for holistic-corners)."""
        if self.meta.family == "holistic-heatmap":
            peaks = heatmap_peaks(output)
            uv = normalised_from_cells(peaks.rc, self.meta.heatmap_height, self.meta.heatmap_width)
            return image_from_normalised(uv, centre, side), self._score(output, peaks)
        return image_from_normalised(corners_from_output(output), centre, side), None
