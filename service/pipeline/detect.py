"""The detect stage: a sliding window over the whole frame -> a score map -> region centres (paper section 4.3).

The window of ``detect_stride_px`` goes through the network in chunks of ``max_patches_per_call``; the
corner-summed heatmaps accumulate into a full-frame canvas, and :mod:`service.detection` turns them into
region centres, best first (normalised score: 1 where patches carry no evidence). Each centre gets the square
region of the model's ``region_size_px`` around it.

**The pyramid** (``PipelineConfig.detect_scales``). The network learnt objects at the apparent sizes of its
training distances; one nearer than those looks larger. Each scale ``s`` is a level: the frame resized by ``s``
(:func:`pyramid`, a camera ``S K`` with ``S = diag(s, s, 1)`` up to the rounding of the size), where an object
at the distance ``d`` looks as it would at ``d / s``. Every level is searched; a detection keeps its level
(``Detection.scale``), its centre in the frame's pixels and a region of ``region_size_px / s`` frame pixels
(what the level's region covers). The levels' detections are merged best score first (the score is normalised
the same way at every level), a detection whose centre lies within half a region of a better one's dropped: of an
object's detections at several levels the best score's is kept (docs/cameras.md#distances: why not the best pose).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from service.detection import DetectionConfig, coverage_map, detect_centres
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import accumulate_sum
from service.metadata import ModelMetadata
from service.pipeline.config import PipelineConfig
from service.pipeline.propose import network_heatmaps
from service.pipeline.timing import stage
from service.pipeline.types import Detection, Predict, PredictOutputError, check_image, square_region
from service.sampling import sliding_window_centres
from service.virtual_camera import View, virtual_view
from service.zoom import map_points


def pyramid(image_rgb: NDArray[np.uint8], K: NDArray[np.float64], scales: tuple[float, ...]) -> dict[float, View]:
    """The pyramid's levels of ``image_rgb`` (H, W, 3) uint8 seen with ``K`` (3, 3): each scale's view (the image
    resized by it, its camera ``S K`` and ``S``; the image itself for 1.0), in the order of ``scales``."""
    return {
        s: View(image_rgb, K, np.eye(3)) if s == 1.0 else virtual_view(image_rgb, K, (K[0, 0] * s, K[1, 1] * s))
        for s in scales
    }


class Detector:
    """The detect stage of one model: ``meta`` describes the network, ``predict`` runs it."""

    def __init__(self, meta: ModelMetadata, predict: Predict, config: PipelineConfig) -> None:
        self.meta = meta
        self.predict = predict
        self.config = config
        self.grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
        if config.detect_stride_px % self.grid.scale_px:
            raise ValueError(
                f"detect_stride_px {config.detect_stride_px} is not a multiple of the heatmap scale "
                f"{self.grid.scale_px}px"
            )

    def __call__(
        self, image_rgb: NDArray[np.uint8], max_regions: int, levels: Mapping[float, View] | None = None
    ) -> list[Detection]:
        """Detections in ``image_rgb`` (H, W, 3) uint8, best first, at most ``max_regions``, over the pyramid's
        ``levels`` (:func:`pyramid` of the image; default: built here, for ``config.detect_scales``), one per
        object: of the levels' detections of one object the best score's (module docstring)."""
        check_image(image_rgb)
        with stage("detect"):
            if levels is None:
                levels = pyramid(image_rgb, np.eye(3), self.config.detect_scales)
            found = [d for s, view in levels.items() for d in self._level(view, s, max_regions)]
        found.sort(key=lambda d: -d.score)  # stable: the levels' order breaks ties
        kept: list[Detection] = []
        for d in found:
            if all(not _overlaps(d, k) for k in kept):
                kept.append(d)
        return kept[:max_regions]

    def _level(self, view: View, scale: float, max_regions: int) -> list[Detection]:
        """The detections of one pyramid level ``view``, in the frame's pixels."""
        m, cfg = self.meta, self.config
        image = view.image
        H, W = image.shape[:2]
        centres = sliding_window_centres((W, H), cfg.detect_stride_px, self.grid)
        canvas = Canvas.covering(centres, self.grid)
        placement = canvas.placement(centres, self.grid)
        mass = np.zeros(canvas.shape, dtype=np.float32)
        step = cfg.max_patches_per_call
        for start in range(0, len(centres), step):
            with stage("infer"):
                hm = network_heatmaps(m, self.predict, image, centres[start : start + step])
            corner_sum = hm.sum(axis=1, dtype=np.float32)[:, None]
            if not np.isfinite(corner_sum).all():
                raise PredictOutputError("predict returned non-finite heatmaps")
            mass += accumulate_sum(corner_sum, placement[start : start + step], canvas.shape)[0]
        detection = DetectionConfig(
            box_cells=max(1, round(m.region_size_px / self.grid.scale_px)),
            threshold=cfg.detect_threshold,
            sigma_cells=cfg.detect_sigma_cells,
            max_regions=max_regions,
        )
        coverage = coverage_map(placement, self.grid, canvas.shape)
        found = detect_centres(mass, coverage, canvas, self.grid, (W, H), detection, m.num_corners)
        if not found:
            return []
        xy = map_points(np.linalg.inv(view.S), [d.xy for d in found]) if view.resampled else [d.xy for d in found]
        side = max(1, round(m.region_size_px / scale))
        out = []
        for d, (x, y) in zip(found, xy, strict=True):
            centre = (float(x), float(y))
            out.append(Detection(region=square_region(centre, side), centre_xy=centre, score=d.score, scale=scale))
        return out


def _overlaps(a: Detection, b: Detection) -> bool:
    """Whether the centres of ``a`` and ``b`` are within half the larger region of each other (Chebyshev)."""
    reach = max(a.region.w, b.region.w) / 2
    return max(abs(a.centre_xy[0] - b.centre_xy[0]), abs(a.centre_xy[1] - b.centre_xy[1])) < reach
