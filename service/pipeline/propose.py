"""The propose stage: patches in a region -> heatmaps -> aggregation -> corner peaks -> PnP (the paper's section 4.2).

:class:`Proposer` samples ``n`` lattice centres in the region (:class:`UniformSampler`: uniform among the
region's lattice points, the paper), cuts and normalises the patches (:mod:`service.patches`), calls the
network once, aggregates the translated heatmaps (:data:`service.heatmaps.MEAN`), takes the per-corner peaks
(:func:`service.heatmaps.find_peaks`) and hands the :class:`Evidence` to a :class:`PoseRule`
(:class:`GlobalMaxima`: PnP + RANSAC on each corner's global maximum, then, with a corner noise model, one
weighted refinement). A region whose PnP fails yields no pose.

The sampler, the aggregation and the pose rule are seams: the service runs the ones here; the rules measured
and not adopted live in ``training.research`` and plug in through :class:`service.pipeline.estimator.Components`.

**Pose score** (``PoseResult.score`` in ``[0, 1]``): the product of the heatmap agreement (:class:`PeakScore`)
and the pose's rigid consistency with its corners (:func:`service.confidence.corner_consistency`). The agreement
is the mean over the 8 corners of ``min(1, m_k / m_ideal)``, ``m_k`` the mass of the aggregated heatmap of
corner ``k`` in the ``(2r+1)^2`` window around its peak, ``r = ceil(2 sigma_px / scale_px)`` cells, and
``m_ideal`` the mass a single training target (a unit-mass Gaussian of std ``sigma_px``) has in that window:
1 when every patch puts the same Gaussian at the same place, falling with the fraction of patches that
disagree or predict uniform maps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from service.confidence import corner_consistency
from service.corner_noise import noise_weighted_pose
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import Aggregation, Peaks, find_peaks, gaussian_window_mass, peak_mass
from service.metadata import CornerNoise, ModelMetadata
from service.patches import extract_patches, normalise
from service.pipeline.timing import stage
from service.pipeline.types import PoseResult, Predict, PredictOutputError, Region
from service.pnp import PnPConfig, PnPError, solve_pnp
from service.sampling import random_centres


@dataclass(frozen=True)
class PeakScore:
    """The heatmap agreement of the module docstring for ``(8, h, w)`` heatmaps of a model (computed once per model).

    ``radius_cells`` is ``r = ceil(2 sigma_px / heatmap_scale_px)``, ``ideal_mass`` a training target's mass
    in the ``(2r+1)^2`` window; calling it on maps and their peaks gives the mean of ``min(1, m_k / m_ideal)``.
    """

    radius_cells: int
    ideal_mass: float

    @classmethod
    def of(cls, meta: ModelMetadata) -> PeakScore:
        sigma_cells = meta.sigma_px / meta.heatmap_scale_px
        radius = math.ceil(2.0 * sigma_cells)
        return cls(radius, gaussian_window_mass(sigma_cells, radius, max(meta.heatmap_height, meta.heatmap_width)))

    def __call__(self, maps: NDArray[np.float32], peaks: Peaks) -> float:
        mass = peak_mass(maps, peaks, self.radius_cells)
        return float(np.clip(mass / self.ideal_mass, 0.0, 1.0).mean())


@dataclass(frozen=True)
class PatchSource:
    """One image's patches through one network: ``heatmaps(centres (N, 2) px) -> (N, *meta.output_shape)``.

    The heatmaps are checked: :class:`PredictOutputError` for a wrong shape or non-finite values.
    """

    image_rgb: NDArray[np.uint8]
    grid: HeatmapGrid
    patch_size: int
    heatmaps: Callable[[NDArray[np.int64]], NDArray[np.float32]]

    @property
    def image_wh(self) -> tuple[int, int]:
        return self.image_rgb.shape[1], self.image_rgb.shape[0]


def network_heatmaps(
    meta: ModelMetadata, predict: Predict, image_rgb: NDArray[np.uint8], centres: NDArray[np.int64]
) -> NDArray[np.float32]:
    """The network's heatmaps ``(N, *meta.output_shape)`` of the patches at ``centres`` ``(N, 2)`` px, their
    shape checked (:class:`PredictOutputError`)."""
    x = normalise(extract_patches(image_rgb, centres, meta.patch_size), meta.mean, meta.std)
    out = np.asarray(predict(x))
    want = (len(centres), *meta.output_shape)
    if out.shape != want:
        raise PredictOutputError(f"predict returned heatmaps of shape {out.shape}, expected {want}")
    return out


class PatchSampler(Protocol):
    """Centres ``(n, 2)`` px of the patches of one region and their heatmaps (each a ``source.heatmaps`` call)."""

    def __call__(
        self, source: PatchSource, region: Region, n: int, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]: ...


@dataclass(frozen=True)
class UniformSampler:
    """The paper's sampling: ``n`` centres uniform among the lattice points of ``region`` inside the image
    (:func:`service.sampling.random_centres`), one network call."""

    def __call__(
        self, source: PatchSource, region: Region, n: int, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        box = (region.x, region.y, region.w, region.h)
        centres = random_centres(box, source.image_wh, n, source.grid, rng)
        return centres, source.heatmaps(centres)


@dataclass(frozen=True)
class Evidence:
    """What one region's patches say: the aggregated heatmaps ``maps`` (K, R, C) on ``canvas``, their ``peaks``,
    the agreement ``score`` (:class:`PeakScore`) and the ``region`` they were sampled in."""

    maps: NDArray[np.float32]
    canvas: Canvas
    peaks: Peaks
    score: float
    region: Region


class PoseRule(Protocol):
    """A region's :class:`Evidence` -> its pose in the camera ``K`` (3, 3), or ``None`` where PnP fails; draws its
    RANSAC seed(s) from ``rng``."""

    def __call__(self, evidence: Evidence, K: NDArray[np.float64], rng: np.random.Generator) -> PoseResult | None: ...


PoseRuleFactory = Callable[[NDArray[np.float64], PnPConfig, CornerNoise | None], PoseRule]
"""``(corners_3d (8, 3) mm, PnP settings, the corner noise model or None) -> PoseRule`` for one model."""


def pose_from_corners(
    corners_3d: NDArray[np.float64],
    corners_2d: NDArray[np.float64],
    K: NDArray[np.float64],
    pnp: PnPConfig,
    rng: np.random.Generator,
    region: Region,
    score: float | None = None,
    noise: CornerNoise | None = None,
) -> PoseResult | None:
    """PnP + RANSAC (:func:`service.pnp.solve_pnp`) on the 8 corners ``corners_2d`` (8, 2) px of ``region``.

    With a corner ``noise`` model the RANSAC pose is refined with the corners weighted by it
    (:func:`service.corner_noise.noise_weighted_pose`). The RANSAC seed is drawn from ``rng``. ``None`` when PnP
    fails. The pose's score is ``score`` (default: the fraction of the corners PnP keeps as inliers, for a network
    without confidence) times :func:`service.confidence.corner_consistency` of the pose and ``corners_2d``.
    """
    with stage("pnp"):
        try:
            pose = solve_pnp(corners_3d, corners_2d, K, pnp, seed=int(rng.integers(0, 2**31 - 1)))
            if noise is not None:
                pose = noise_weighted_pose(noise, corners_3d, corners_2d, K, pose, pnp)
        except PnPError:
            return None
    base = float(pose.inliers.mean()) if score is None else score
    return PoseResult(
        R_m2c=pose.R_m2c,
        t_m2c=pose.t_m2c,
        corners_2d=corners_2d,
        score=base * corner_consistency(corners_3d, corners_2d, K, pose.R_m2c, pose.t_m2c),
        inliers=int(pose.inliers.sum()),
        region=region,
    )


@dataclass(frozen=True)
class GlobalMaxima:
    """The paper's pose rule: PnP on each corner's global maximum (:func:`pose_from_corners`)."""

    corners_3d: NDArray[np.float64]
    pnp: PnPConfig
    noise: CornerNoise | None = None

    def __call__(self, evidence: Evidence, K: NDArray[np.float64], rng: np.random.Generator) -> PoseResult | None:
        e = evidence
        return pose_from_corners(self.corners_3d, e.peaks.xy, K, self.pnp, rng, e.region, e.score, self.noise)


class Proposer:
    """The propose stage of one model (module docstring): ``meta`` describes the network, ``predict`` runs it."""

    def __init__(
        self,
        meta: ModelMetadata,
        predict: Predict,
        aggregation: Aggregation,
        sampler: PatchSampler,
        pose_rule: PoseRule,
    ) -> None:
        self.meta = meta
        self.predict = predict
        self.grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
        self.aggregation = aggregation
        self.sampler = sampler
        self.pose_rule = pose_rule
        self._score = PeakScore.of(meta)

    def _checked(self, image_rgb: NDArray[np.uint8], centres: NDArray[np.int64]) -> NDArray[np.float32]:
        hm = network_heatmaps(self.meta, self.predict, image_rgb, centres)
        if not np.isfinite(hm).all():
            raise PredictOutputError("predict returned non-finite heatmaps")
        return hm

    def source(self, image_rgb: NDArray[np.uint8]) -> PatchSource:
        """The :class:`PatchSource` of ``image_rgb`` (H, W, 3) uint8 through this model's network."""
        return PatchSource(image_rgb, self.grid, self.meta.patch_size, lambda c: self._checked(image_rgb, c))

    def evidence(
        self,
        image_rgb: NDArray[np.uint8],
        region: Region,
        n: int,
        rng: np.random.Generator,
        sampler: PatchSampler | None = None,
    ) -> Evidence:
        """The :class:`Evidence` of ``n`` patches of ``region`` drawn by ``sampler`` (default: the stage's)."""
        with stage("infer"):
            centres, hm = (sampler or self.sampler)(self.source(image_rgb), region, n, rng)
        with stage("accumulate"):
            canvas = Canvas.covering(centres, self.grid)
            maps = self.aggregation(hm, canvas.placement(centres, self.grid), canvas.shape)
            peaks = find_peaks(maps, canvas)
            score = self._score(maps, peaks)
        return Evidence(maps, canvas, peaks, score, region)

    def __call__(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64],
        region: Region,
        n: int,
        rng: np.random.Generator,
        sampler: PatchSampler | None = None,
    ) -> PoseResult | None:
        """The pose of ``region`` of ``image_rgb`` (H, W, 3) uint8 in the camera ``K`` (3, 3), or ``None``."""
        return self.pose_rule(self.evidence(image_rgb, region, n, rng, sampler), K, rng)
