"""The detect stage: a sliding window over the whole frame -> a score map -> region centres (paper section 4.3).

The window of ``detect_stride_px`` goes through the network in chunks of ``max_patches_per_call``; the
corner-summed heatmaps accumulate into a full-frame canvas, and :mod:`service.detection` turns them into
region centres, best first (normalised score: 1 where patches carry no evidence). Each centre gets the square
region of the model's ``region_size_px`` around it.
"""

from __future__ import annotations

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

    def __call__(self, image_rgb: NDArray[np.uint8], max_regions: int) -> list[Detection]:
        """Detections in ``image_rgb`` (H, W, 3) uint8, best first, at most ``max_regions``."""
        check_image(image_rgb)
        m, cfg = self.meta, self.config
        with stage("detect"):
            H, W = image_rgb.shape[:2]
            centres = sliding_window_centres((W, H), cfg.detect_stride_px, self.grid)
            canvas = Canvas.covering(centres, self.grid)
            placement = canvas.placement(centres, self.grid)
            mass = np.zeros(canvas.shape, dtype=np.float32)
            step = cfg.max_patches_per_call
            for start in range(0, len(centres), step):
                with stage("infer"):
                    hm = network_heatmaps(m, self.predict, image_rgb, centres[start : start + step])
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
            return [
                Detection(region=square_region(d.xy, m.region_size_px), centre_xy=d.xy, score=d.score) for d in found
            ]
