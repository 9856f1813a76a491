"""PoseEstimator: image -> regions -> patches -> heatmaps -> poses (the paper's sections 4.2 and 4.3).

The network is any :data:`Predict` callable (``OnnxModel.predict``, a batcher, a test oracle).

``estimate`` runs detection unless a region is given, then for each region: samples
``num_patches`` lattice centres inside it (:mod:`service.sampling`), cuts and normalises the
patches (:mod:`service.patches`), calls ``predict`` once, aggregates the translated heatmaps
(:mod:`service.heatmaps`, rule ``EstimatorConfig.aggregation``), takes the refined per-corner peaks
and solves PnP + RANSAC + refinement (:mod:`service.pnp`). A region whose PnP fails yields no pose.

**Pose rule** (``EstimatorConfig.pose_rule``, one of :data:`POSE_RULES`): ``"global"`` (the paper's
section 4.2, the default) solves PnP on each corner's global maximum; ``"multi"`` (the paper's future
work) keeps up to ``max_hypotheses`` local maxima per corner (:func:`service.hypotheses.local_maxima`)
and returns the better supported of the global-maxima pose and one RANSAC over all hypotheses
(:func:`service.hypotheses.pose_from_hypotheses`). ``PoseResult.corners_2d`` are the 8 points the
returned pose was solved with: the global maxima for ``"global"`` (and for ``"multi"`` when that
candidate wins), else per corner the hypothesis RANSAC kept (nearest the pose's projection), or, for
a corner RANSAC rejected, its hypothesis nearest the projection. ``inliers`` counts corners.

**Sampling** (``EstimatorConfig.sampling``, one of :data:`SAMPLING_RULES`): ``"uniform"`` (the paper)
draws the ``n`` centres uniformly among the region's lattice points; ``"guided"`` (the paper's future
work) spends ``n1 = ceil(n / 2)`` of them uniformly, scores each first-pass patch's evidence of being on
the object (:func:`service.sampling.patch_objectness`: 1 for the uniform "not on the object" map) and
draws the other ``n - n1`` near the best ``guided_keep_fraction`` of them
(:func:`service.sampling.guided_centres`, within half a patch); all ``n`` heatmaps are aggregated. Two
``predict`` calls per region. When no first-pass patch carries evidence (or no lattice point is left
near those that do) there is nothing to be guided by and the second pass is drawn uniformly too:
by definition, not as an error recovery.

**Rescaling** (``EstimatorConfig.rescale``, needs the model's ``ModelMetadata.rescale`` calibration): each
region's first pose is re-estimated ``passes`` times on the image resized so that the object appears at
the calibrated distance (:mod:`service.rescale`); ``n`` more patches per pass, and the calibrated depth
bias is divided out of the final translation (``PoseResult.rescaled``; where a rescaled pass finds no pose
the first pose stands, not rescaled). Given ``centres`` are the first pass's.

**Corner weighting** (``EstimatorConfig.weighted_pnp``, needs the model's ``ModelMetadata.corner_noise``):
every ``"global"`` pose (first and rescaled passes) is refined once more on its RANSAC inliers by weighted
least squares, each corner weighted by the calibrated error of its depth rank under the RANSAC pose
(:mod:`service.corner_noise`), so the hidden far corners count less. ``"multi"`` poses are not reweighted.

**Silhouette refinement** (``EstimatorConfig.refine``, needs the object's mesh, beyond the paper): every final
pose's translation is refined on the image's colours (:mod:`service.refine`): the distance and the image
position that best separate the silhouette's colours from the background's; with ``refine_config.rotation`` the
rotation about the camera's x and y axes after it, then the translation again (otherwise the rotation is kept)
(``PoseResult.refined``; ``corners_2d`` stay the heatmap peaks the pose was solved with). Where the
silhouette cannot be drawn or is too small to refine (:class:`service.silhouette.SilhouetteError`,
:class:`service.refine.TooSmallToRefineError`) the pose stands unrefined, with ``refined`` false. The score is
the unrefined pose's.

**Pose score** (``PoseResult.score`` in ``[0, 1]``): the product of the heatmap agreement
(:class:`PeakScore`) and the pose's rigid consistency with its corners
(:func:`service.confidence.corner_consistency`: ``exp(-r / (0.05 d))``, ``r`` the worst corner's
reprojection residual, ``d`` the projected box diagonal). The agreement is the mean over the 8 corners of
``min(1, m_k / m_ideal)`` where ``m_k`` is the mass of the aggregated (mean) heatmap of corner ``k``
in the ``(2r+1)^2`` window around its peak, ``r = ceil(2 sigma_px / scale_px)`` cells, and
``m_ideal`` the mass a single training target (unit-mass Gaussian of std ``sigma_px``) has in that
window. It is 1 when every patch puts the same Gaussian at the same place, falls with the fraction
of patches that disagree or predict uniform maps (about ``(2r+1)^2 / (h w)`` for all-uniform maps),
so it rises with agreement between patches. ``"multi"`` keeps the global peaks' agreement and takes the
consistency of the pose it returns.

**Detection** (:meth:`PoseEstimator.detect`): the sliding window of ``detect_stride_px`` over the
whole frame goes through ``predict`` in chunks of ``max_patches_per_call``; the corner-summed
heatmaps accumulate into a full-frame canvas and :mod:`service.detection` turns them into region
centres (normalised score: 1 where patches carry no evidence, see that module).

**Timings** (ms, accumulated over one call): ``infer_ms`` cutting + normalising patches and the
``predict`` calls (detection's included); ``detect_ms`` the rest of detection (accumulation, score
map, components); ``accumulate_ms`` the pose stage's aggregation, peaks (and local maxima) and score;
``pnp_ms`` PnP (for ``"multi"``: every candidate solve and the support that picks one); ``refine_ms`` the
silhouette refinement.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.confidence import corner_consistency
from service.corner_noise import noise_weighted_pose
from service.detection import DetectionConfig, coverage_map, detect_centres
from service.geometry import R_to_quat_wxyz, project
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import (
    Peaks,
    accumulate_sum,
    find_peaks,
    gaussian_window_mass,
    get_aggregation,
    peak_mass,
)
from service.hypotheses import CornerHypotheses, check_hypothesis_params, local_maxima, pose_from_hypotheses
from service.metadata import CornerNoise, ModelMetadata, RescaleCalibration
from service.parts import face_parts
from service.patches import extract_patches, normalise
from service.ply import TriangleMesh
from service.pnp import PnPConfig, PnPError, solve_pnp
from service.refine import RefineConfig, TooSmallToRefineError, refine_pose
from service.rescale import debiased_translation, map_points, zoom_factor, zoomed_view
from service.sampling import (
    NoEvidenceError,
    NoLatticePointError,
    guided_centres,
    patch_objectness,
    random_centres,
    sliding_window_centres,
)
from service.silhouette import SilhouetteError

Predict = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""Normalised patches ``(N, 3, P, P)`` float32 -> heatmaps ``(N, 8, H, W)`` float32."""

POSE_RULES = ("global", "multi")
"""Names of ``EstimatorConfig.pose_rule`` (see the module docstring)."""

SAMPLING_RULES = ("uniform", "guided")
"""Names of ``EstimatorConfig.sampling`` (see the module docstring)."""


class PredictOutputError(ValueError):
    """``predict`` returned heatmaps of the wrong shape or with non-finite values."""


class CalibrationMismatchError(ValueError):
    """A model's rescale or corner noise calibration was measured with another aggregation rule than the one run."""


@dataclass(frozen=True)
class Region:
    """An image region in pixels: top-left corner ``(x, y)`` and size ``w x h``."""

    x: int
    y: int
    w: int
    h: int


def square_region(centre_xy: ArrayLike, side_px: int) -> Region:
    """The square region of side ``side_px`` centred on (the rounding of) ``centre_xy`` ``(x, y)`` px."""
    cx, cy = (float(v) for v in np.asarray(centre_xy, dtype=np.float64).reshape(2))
    return Region(x=round(cx - side_px / 2), y=round(cy - side_px / 2), w=side_px, h=side_px)


@dataclass(frozen=True)
class Detection:
    """A detected object: the square region (side ``meta.region_size_px``) centred on it, its centre and score."""

    region: Region
    centre_xy: tuple[float, float]
    score: float


@dataclass(frozen=True)
class PoseResult:
    """One object pose: ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm, the 8 points ``corners_2d`` (8, 2) px solved with."""

    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    corners_2d: NDArray[np.float64]
    score: float
    inliers: int
    region: Region
    rescaled: bool = False
    """Whether the pose is the rescaled pass's (:meth:`PoseEstimator.estimate` with ``EstimatorConfig.rescale``)."""
    refined: bool = False
    """Whether the translation is the silhouette refinement's (``EstimatorConfig.refine``)."""

    @property
    def quat_wxyz(self) -> NDArray[np.float64]:
        """Rotation as a unit quaternion ``(w, x, y, z)``, ``w >= 0``."""
        return R_to_quat_wxyz(self.R_m2c)


@dataclass
class Timings:
    """Milliseconds per stage, accumulated over a call (see the module docstring)."""

    detect_ms: float = 0.0
    infer_ms: float = 0.0
    accumulate_ms: float = 0.0
    pnp_ms: float = 0.0
    refine_ms: float = 0.0

    def add(self, other: Timings) -> None:
        """Accumulate ``other``'s stage times into these (one call made of several)."""
        self.detect_ms += other.detect_ms
        self.infer_ms += other.infer_ms
        self.accumulate_ms += other.accumulate_ms
        self.pnp_ms += other.pnp_ms
        self.refine_ms += other.refine_ms


class Estimator(Protocol):
    """Pose estimation on one image (:class:`PoseEstimator`, ``service.holistic.HolisticEstimator``).

    Poses in ``image_rgb`` (H, W, 3) uint8 RGB with intrinsics ``K`` (default: the model's camera), in
    ``region`` or, without one, in up to ``max_instances`` detected regions; ``seed`` makes sampling and
    RANSAC reproducible; ``num_patches`` overrides the configured patch count (where patches apply).
    """

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]: ...


@dataclass(frozen=True)
class PeakScore:
    """The pose score of the module docstring for ``(8, h, w)`` heatmaps of a model (computed once per model).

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


def request_K(K: ArrayLike | None, default: NDArray[np.float64]) -> NDArray[np.float64]:
    """A request's intrinsics ``K`` as a (3, 3) float64 array, or ``default`` (the model's camera) without one."""
    return default if K is None else np.asarray(K, dtype=np.float64).reshape(3, 3)


@dataclass(frozen=True)
class EstimatorConfig:
    """Run-time knobs of the estimator (nothing about the model: that is in its metadata).

    Attributes:
        num_patches: patches sampled per region.
        detect_stride_px: sliding-window stride for detection (a multiple of the heatmap scale).
        detect_threshold: on the smoothed normalised detection score (1 = no evidence).
        detect_sigma_cells: Gaussian smoothing of the detection score, in heatmap cells.
        max_instances: regions (and so poses) per image at most.
        aggregation: name of a registered aggregation rule (``service.heatmaps.AGGREGATION_RULES``); the model's
            rescale and corner noise calibrations, where used, must have been measured with it.
        max_patches_per_call: largest batch handed to ``predict`` during detection.
        pnp: PnP / RANSAC settings.
        pose_rule: ``"global"`` (each corner's global maximum) or ``"multi"`` (local maxima), see the
            module docstring.
        sampling: ``"uniform"`` or ``"guided"`` patch centres, see the module docstring.
        guided_keep_fraction: ``"guided"``: the fraction of first-pass patches (best evidence first) whose
            neighbourhoods the second pass samples, in ``(0, 1]``.
        max_hypotheses: ``"multi"``: local maxima kept per corner at most (``>= 1``; 1 is ``"global"``).
        hypothesis_min_ratio: ``"multi"``: a local maximum must reach this fraction of its corner's global
            maximum (in ``[0, 1]``).
        hypothesis_nms_cells: ``"multi"``: a local maximum dominates the window of this radius in heatmap
            cells (Chebyshev, ``>= 1``), so a corner's hypotheses lie more than this apart.
        rescale: re-estimate each pose with the object resized to the model's calibrated apparent distance
            (``ModelMetadata.rescale``, :mod:`service.rescale`); the model must carry that calibration
            (:meth:`for_model` turns it off for one that does not, as the service and ``patchpose eval`` do).
        weighted_pnp: refine each ``"global"`` pose with the corners weighted by the model's calibrated corner
            noise (``ModelMetadata.corner_noise``, :mod:`service.corner_noise`); the model must carry it
            (:meth:`for_model` turns it off for one that does not).
        refine: refine each final pose's translation on the image's colours (:mod:`service.refine`); needs the
            object's mesh (:meth:`for_model` turns it off for a model without one).
        refine_config: the silhouette search.
        detect_candidates: with detection, the best ``max(detect_candidates, max_instances)`` detections each get a
            first-pass pose, and the ``max_instances`` poses of highest pose score are kept, best first (``>= 1``;
            1 with one instance: the paper, the detection of highest detection score). Background clutter can
            outscore the object in detection, but its heatmaps do not agree on corners, so its pose score stays
            near 0.
    """

    num_patches: int = 64
    detect_stride_px: int = 16
    detect_threshold: float = 1.08
    detect_sigma_cells: float = 2.0
    max_instances: int = 1
    aggregation: str = "mean"
    max_patches_per_call: int = 256
    pnp: PnPConfig = field(default_factory=PnPConfig)
    pose_rule: str = "global"
    sampling: str = "uniform"
    guided_keep_fraction: float = 0.5
    max_hypotheses: int = 3
    hypothesis_min_ratio: float = 0.3
    hypothesis_nms_cells: int = 2
    rescale: bool = False
    weighted_pnp: bool = False
    refine: bool = False
    refine_config: RefineConfig = field(default_factory=RefineConfig)
    detect_candidates: int = 1

    def for_model(self, meta: ModelMetadata) -> EstimatorConfig:
        """This configuration for ``meta``'s network: ``rescale`` and ``weighted_pnp`` kept only where the model
        carries their calibrations, ``refine`` only where it names a mesh."""
        return dataclasses.replace(
            self,
            rescale=self.rescale and meta.rescale is not None,
            weighted_pnp=self.weighted_pnp and meta.corner_noise is not None,
            refine=self.refine and meta.mesh_file is not None,
        )


@dataclass(frozen=True)
class Refiner:
    """The silhouette refinement of one object's poses (:func:`service.refine.refine_pose`): its ``mesh``, the
    ``config`` and the mesh's parts (``face_labels``, found once per model by :meth:`of`). Every estimator family
    refines with it alike."""

    mesh: TriangleMesh
    config: RefineConfig
    face_labels: NDArray[np.int64] | None

    @classmethod
    def of(cls, mesh: TriangleMesh, config: RefineConfig) -> Refiner:
        return cls(mesh, config, face_parts(mesh) if config.parts else None)

    def __call__(
        self, pose: PoseResult, image_rgb: NDArray[np.uint8], K: NDArray[np.float64], timings: Timings
    ) -> PoseResult:
        """``pose`` with its rotation and translation refined on the image (``refined`` set), its time added to
        ``timings.refine_ms``; ``pose`` itself where its silhouette cannot be drawn or is too small (module
        docstring)."""
        tr = time.perf_counter()
        try:
            R, t = refine_pose(image_rgb, self.mesh, K, pose.R_m2c, pose.t_m2c, self.config, self.face_labels)
        except (SilhouetteError, TooSmallToRefineError):
            return pose
        finally:
            timings.refine_ms += (time.perf_counter() - tr) * 1e3
        return dataclasses.replace(pose, R_m2c=R, t_m2c=t, refined=True)


def refiner_for(name: str, refine: bool, config: RefineConfig, mesh: TriangleMesh | None) -> Refiner | None:
    """The :class:`Refiner` of model ``name`` where ``refine`` is asked for (``ValueError`` without its ``mesh``),
    else ``None``."""
    if not refine:
        return None
    if mesh is None:
        raise ValueError(f"refining model {name!r}'s poses needs the object's mesh")
    return Refiner.of(mesh, config)


class PoseEstimator:
    """Pose estimation for one object's network (``meta`` describes it, ``predict`` runs it; ``mesh``, the
    object's, is needed by ``config.refine``)."""

    def __init__(
        self,
        meta: ModelMetadata,
        predict: Predict,
        config: EstimatorConfig = EstimatorConfig(),
        mesh: TriangleMesh | None = None,
    ) -> None:
        if (
            config.num_patches <= 0
            or config.max_patches_per_call <= 0
            or config.max_instances < 0
            or config.detect_candidates < 1
        ):
            raise ValueError(f"invalid estimator config {config}")
        self.meta = meta
        self.predict = predict
        self.config = config
        self.grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
        if config.detect_stride_px <= 0 or config.detect_stride_px % self.grid.scale_px:
            raise ValueError(
                f"detect_stride_px {config.detect_stride_px} is not a multiple of the heatmap scale "
                f"{self.grid.scale_px}px"
            )
        self._aggregate = get_aggregation(config.aggregation)
        if config.pose_rule not in POSE_RULES:
            raise ValueError(f"unknown pose rule {config.pose_rule!r}; known: {list(POSE_RULES)}")
        if config.sampling not in SAMPLING_RULES:
            raise ValueError(f"unknown sampling rule {config.sampling!r}; known: {list(SAMPLING_RULES)}")
        if not 0.0 < config.guided_keep_fraction <= 1.0:
            raise ValueError(f"guided_keep_fraction must lie in (0, 1], got {config.guided_keep_fraction}")
        check_hypothesis_params(config.max_hypotheses, config.hypothesis_min_ratio, config.hypothesis_nms_cells)
        if config.rescale and meta.rescale is None:
            raise ValueError(f"model {meta.name!r} carries no rescale calibration (run patchpose calibrate)")
        self._rescale = meta.rescale if config.rescale else None
        if config.weighted_pnp and meta.corner_noise is None:
            raise ValueError(f"model {meta.name!r} carries no corner noise calibration (run patchpose calibrate)")
        self._noise = meta.corner_noise if config.weighted_pnp else None
        for what, cal in (("rescale", self._rescale), ("corner noise", self._noise)):
            if cal is not None and cal.aggregation != config.aggregation:
                raise CalibrationMismatchError(
                    f"model {meta.name!r}'s {what} calibration was measured with the {cal.aggregation!r} "
                    f"aggregation, not {config.aggregation!r}: calibrate it for that rule "
                    f"(patchpose calibrate --aggregation {config.aggregation})"
                )
        self._refiner = refiner_for(meta.name, config.refine, config.refine_config, mesh)
        self._score = PeakScore.of(meta)
        self._K = meta.camera.K()
        self._corners_3d = meta.corners_3d()

    def _heatmaps(self, image_rgb: NDArray[np.uint8], centres: NDArray[np.int64]) -> NDArray[np.float32]:
        m = self.meta
        x = normalise(extract_patches(image_rgb, centres, m.patch_size), m.mean, m.std)
        out = np.asarray(self.predict(x))
        want = (len(centres), *m.output_shape)
        if out.shape != want:
            raise PredictOutputError(f"predict returned heatmaps of shape {out.shape}, expected {want}")
        return out

    def detect(
        self, image_rgb: NDArray[np.uint8], max_instances: int | None = None, timings: Timings | None = None
    ) -> list[Detection]:
        """Detections in ``image_rgb`` (H, W, 3) uint8, best first, at most ``max_instances``."""
        check_image(image_rgb)
        t = timings if timings is not None else Timings()
        t0 = time.perf_counter()
        infer = 0.0
        m = self.meta
        H, W = image_rgb.shape[:2]
        centres = sliding_window_centres((W, H), self.config.detect_stride_px, self.grid)
        canvas = Canvas.covering(centres, self.grid)
        placement = canvas.placement(centres, self.grid)
        mass = np.zeros(canvas.shape, dtype=np.float32)
        step = self.config.max_patches_per_call
        for start in range(0, len(centres), step):
            ti = time.perf_counter()
            hm = self._heatmaps(image_rgb, centres[start : start + step])
            infer += time.perf_counter() - ti
            corner_sum = hm.sum(axis=1, dtype=np.float32)[:, None]
            if not np.isfinite(corner_sum).all():
                raise PredictOutputError("predict returned non-finite heatmaps")
            mass += accumulate_sum(corner_sum, placement[start : start + step], canvas.shape)[0]
        cfg = DetectionConfig(
            box_cells=max(1, round(m.region_size_px / self.grid.scale_px)),
            threshold=self.config.detect_threshold,
            sigma_cells=self.config.detect_sigma_cells,
            max_regions=self.config.max_instances if max_instances is None else max_instances,
        )
        coverage = coverage_map(placement, self.grid, canvas.shape)
        found = detect_centres(mass, coverage, canvas, self.grid, (W, H), cfg, m.num_corners)
        out = [Detection(region=square_region(d.xy, m.region_size_px), centre_xy=d.xy, score=d.score) for d in found]
        t.infer_ms += infer * 1e3
        t.detect_ms += (time.perf_counter() - t0 - infer) * 1e3
        return out

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
        centres: NDArray[np.int64] | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        """Poses in ``image_rgb`` (H, W, 3) uint8 RGB with intrinsics ``K`` (default: the model's camera).

        Detection picks the regions unless ``region`` is given (its best ``config.detect_candidates`` get a
        pose each, and the poses of highest pose score are kept, best first); ``seed`` makes patch sampling (and
        RANSAC) reproducible. Regions whose PnP fails are dropped, so the list may be empty.
        ``centres`` (N, 2) ``(x, y)`` px, lattice points inside the image, replace the ``num_patches``
        random centres in ``region`` (which it needs, to label the pose): a seam for sampling ablations
        such as :func:`service.sampling.mask_centres`.
        """
        check_image(image_rgb)
        H, W = image_rgb.shape[:2]
        given = None if centres is None else self._check_centres(centres, region, (W, H))
        timings = Timings()
        Km = request_K(K, self._K)
        n = self.config.num_patches if num_patches is None else num_patches
        wanted = self.config.max_instances if max_instances is None else max_instances
        if region is not None:
            regions = [region]
        else:
            candidates = max(wanted, self.config.detect_candidates)
            regions = [d.region for d in self.detect(image_rgb, max_instances=candidates, timings=timings)]
        rng = np.random.default_rng(seed)
        poses = (self._pose_in_region(image_rgb, Km, reg, n, rng, timings, given) for reg in regions)
        first = [p for p in poses if p is not None]
        if region is None:  # best pose score first; sorted() is stable, so detection order breaks ties
            first = sorted(first, key=lambda p: -p.score)[:wanted]
        if self._rescale is not None:
            first = [self._rescaled(self._rescale, image_rgb, Km, p, n, rng, timings) for p in first]
        if self._refiner is None:
            return first, timings
        return [self._refiner(p, image_rgb, Km, timings) for p in first], timings

    def _pose_in_region(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64],
        reg: Region,
        n: int,
        rng: np.random.Generator,
        timings: Timings,
        given: NDArray[np.int64] | None = None,
    ) -> PoseResult | None:
        """One pass: patches in ``reg`` (``given`` centres or ``n`` sampled), aggregation, peaks, PnP with ``K``."""
        ti = time.perf_counter()
        if given is not None:
            patch_centres, hm = given, self._checked_heatmaps(image_rgb, given)
        else:
            patch_centres, hm = self._sample(image_rgb, reg, n, rng)
        timings.infer_ms += (time.perf_counter() - ti) * 1e3

        ta = time.perf_counter()
        canvas = Canvas.covering(patch_centres, self.grid)
        agg = self._aggregate(hm, canvas.placement(patch_centres, self.grid), canvas.shape)
        peaks = find_peaks(agg, canvas)
        score = self._score(agg, peaks)
        hyps = None if self.config.pose_rule == "global" else self._hypotheses(agg, canvas)
        timings.accumulate_ms += (time.perf_counter() - ta) * 1e3

        if hyps is None:
            return pose_from_corners(
                self._corners_3d, peaks.xy, K, self.config.pnp, rng, timings, reg, score, self._noise
            )
        return self._pose_from_hypotheses(hyps, agg, canvas, K, rng, timings, reg, score)

    def _rescaled(
        self,
        cal: RescaleCalibration,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64],
        first: PoseResult,
        n: int,
        rng: np.random.Generator,
        timings: Timings,
    ) -> PoseResult:
        """The rescaled passes of ``cal`` after ``first`` (:mod:`service.rescale`); ``first`` if one's PnP fails.

        Each pass resizes the window of the original image around the last pose's projected origin (clipped
        to the first region) by that pose's zoom factor, samples ``n`` patches in the region of the model's
        ``region_size_px`` around the origin's image there, and solves with the window's camera, which gives
        the pose in the original camera frame. The final translation has the calibrated bias divided out; ``corners_2d``
        are mapped back to the original image, ``region`` is the first pass's (the detection's). When a
        rescaled pass finds no pose (PnP fails on its corners) the first pass's pose stands, with
        ``rescaled`` false: the client sees which pass answered.
        """
        pose, S = first, np.eye(3)
        r = first.region
        H, W = image_rgb.shape[:2]
        lo = (max(r.x, 0), max(r.y, 0))
        hi = (min(r.x + r.w, W) - 1, min(r.y + r.h, H) - 1)
        side = self.meta.region_size_px
        for _ in range(cal.passes):
            ti = time.perf_counter()
            zoom = zoom_factor(pose.t_m2c, cal.distance_mm, cal.max_zoom)
            centre = np.clip(project(np.zeros((1, 3)), K, pose.R_m2c, pose.t_m2c)[0], lo, hi)
            view, K_view, S = zoomed_view(image_rgb, K, zoom, centre, (side + self.meta.patch_size) // 2)
            timings.infer_ms += (time.perf_counter() - ti) * 1e3
            reg = square_region(map_points(S, centre)[0], side)
            found = self._pose_in_region(view, K_view, reg, n, rng, timings)
            if found is None:
                return first
            pose = found
        return dataclasses.replace(
            pose,
            t_m2c=debiased_translation(pose.t_m2c, cal.depth_bias),
            corners_2d=map_points(np.linalg.inv(S), pose.corners_2d),
            region=first.region,
            rescaled=True,
        )

    def _checked_heatmaps(self, image_rgb: NDArray[np.uint8], centres: NDArray[np.int64]) -> NDArray[np.float32]:
        hm = self._heatmaps(image_rgb, centres)
        if not np.isfinite(hm).all():
            raise PredictOutputError("predict returned non-finite heatmaps")
        return hm

    def _sample(
        self, image_rgb: NDArray[np.uint8], reg: Region, n: int, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """``n`` patch centres ``(n, 2)`` in ``reg`` by the configured sampling rule, and their heatmaps."""
        H, W = image_rgb.shape[:2]
        box = (reg.x, reg.y, reg.w, reg.h)
        if self.config.sampling == "uniform" or n < 2:
            c = random_centres(box, (W, H), n, self.grid, rng)
            return c, self._checked_heatmaps(image_rgb, c)
        n1 = (n + 1) // 2
        c1 = random_centres(box, (W, H), n1, self.grid, rng)
        hm1 = self._checked_heatmaps(image_rgb, c1)
        try:
            c2 = guided_centres(
                c1,
                patch_objectness(hm1),
                box,
                (W, H),
                n - n1,
                self.grid,
                rng,
                keep_fraction=self.config.guided_keep_fraction,
                radius_px=self.meta.patch_size // 2,
            )
        except (NoEvidenceError, NoLatticePointError):
            c2 = random_centres(box, (W, H), n - n1, self.grid, rng)
        hm2 = self._checked_heatmaps(image_rgb, c2)
        return np.concatenate([c1, c2]), np.concatenate([hm1, hm2])

    def _hypotheses(self, agg: NDArray[np.float32], canvas: Canvas) -> CornerHypotheses:
        c = self.config
        return local_maxima(agg, canvas, c.max_hypotheses, c.hypothesis_min_ratio, c.hypothesis_nms_cells)

    def _pose_from_hypotheses(
        self,
        hyps: CornerHypotheses,
        agg: NDArray[np.float32],
        canvas: Canvas,
        K: NDArray[np.float64],
        rng: np.random.Generator,
        timings: Timings,
        region: Region,
        score: float,
    ) -> PoseResult | None:
        """The ``"multi"`` rule's pose (module docstring); draws one RANSAC seed from ``rng`` as ``"global"`` does."""
        tp = time.perf_counter()
        seed = int(rng.integers(0, 2**31 - 1))
        try:
            chosen = pose_from_hypotheses(self._corners_3d, hyps, agg, canvas, K, self.config.pnp, seed=seed)
        except PnPError:
            chosen = None
        timings.pnp_ms += (time.perf_counter() - tp) * 1e3
        if chosen is None:
            return None
        consistency = corner_consistency(
            self._corners_3d, chosen.corners_2d, K, chosen.result.R_m2c, chosen.result.t_m2c
        )
        return PoseResult(
            R_m2c=chosen.result.R_m2c,
            t_m2c=chosen.result.t_m2c,
            corners_2d=chosen.corners_2d,
            score=score * consistency,
            inliers=int(chosen.result.inliers.sum()),
            region=region,
        )

    def _check_centres(
        self, centres: NDArray[np.int64], region: Region | None, image_wh: tuple[int, int]
    ) -> NDArray[np.int64]:
        """The given patch centres as int64; rejects any not (N >= 1, 2) lattice points in the image, or no region."""
        if region is None:
            raise ValueError("given patch centres need a region")
        c = np.asarray(centres)
        if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
            raise ValueError(f"expected patch centres of shape (N >= 1, 2), got {c.shape}")
        W, H = image_wh
        if not np.array_equal(self.grid.snap(c), c):
            raise ValueError(f"patch centres must be multiples of the heatmap scale {self.grid.scale_px}px")
        if (c < 0).any() or (c[:, 0] >= W).any() or (c[:, 1] >= H).any():
            raise ValueError(f"patch centres must lie inside the {W}x{H} image")
        return c.astype(np.int64)


def pose_from_corners(
    corners_3d: NDArray[np.float64],
    corners_2d: NDArray[np.float64],
    K: NDArray[np.float64],
    pnp: PnPConfig,
    rng: np.random.Generator,
    timings: Timings,
    region: Region,
    score: float | None = None,
    noise: CornerNoise | None = None,
) -> PoseResult | None:
    """PnP + RANSAC (:func:`service.pnp.solve_pnp`) on the 8 corners ``corners_2d`` (8, 2) px of ``region``.

    With a corner ``noise`` model the RANSAC pose is refined with the corners weighted by it
    (:func:`service.corner_noise.noise_weighted_pose`).
    The RANSAC seed is drawn from ``rng``; the time goes to ``timings.pnp_ms``. ``None`` when PnP fails.
    The pose's score is ``score`` (default: the fraction of the corners PnP keeps as inliers, for a network
    without confidence) times :func:`service.confidence.corner_consistency` of the pose and ``corners_2d``.
    """
    tp = time.perf_counter()
    try:
        pose = solve_pnp(corners_3d, corners_2d, K, pnp, seed=int(rng.integers(0, 2**31 - 1)))
        if noise is not None:
            pose = noise_weighted_pose(noise, corners_3d, corners_2d, K, pose, pnp)
    except PnPError:
        pose = None
    timings.pnp_ms += (time.perf_counter() - tp) * 1e3
    if pose is None:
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


def check_image(image_rgb: NDArray[np.uint8]) -> None:
    """Reject anything but an ``(H, W, 3)`` uint8 RGB image (``ValueError``)."""
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image_rgb.shape} {image_rgb.dtype}")
