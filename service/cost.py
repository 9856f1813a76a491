"""The estimated cost of a request, in network patches, from what is known before any pixel is decoded.

Admission (:mod:`service.admission`) weighs requests by this estimate: the image's size, the objects asked for,
whether detection runs, the patches per region and the configured pipeline of each object's estimator. Per object:

* detection (without a region): one patch per sliding-window position over the frame, as the model's camera
  sees it (the frame resized by the model's focal length over the request's, :mod:`service.pipeline.camera`), at
  each of the detection pyramid's levels (the frame resized by each of ``detect_scales``);
* per region that gets a pose (``max(max_instances, detect_candidates)`` with detection, else one): its patches
  plus :data:`REGION_PATCHES` for aggregating them and PnP, once more per rescaled pass;
* per final pose that is refined: :data:`REFINE_PATCHES`;

plus one unit per :data:`DECODE_PIXELS_PER_UNIT` pixels for decoding the image. Only the ratios matter:
admission converts cost to time with the throughput it measures.
"""

from __future__ import annotations

from dataclasses import dataclass

from service.metadata import ModelMetadata
from service.pipeline.config import PipelineConfig

REGION_PATCHES = 64
"""The weight of aggregating one region's heatmaps and solving its pose, in network patches."""
REFINE_PATCHES = 600
"""The weight of one silhouette refinement, in network patches (docs/reliability.md: how it was chosen)."""
DECODE_PIXELS_PER_UNIT = 4096


@dataclass(frozen=True)
class CostQuery:
    """What a request asks of each object: detection or a given region, patches and instances (``None``: the
    pipeline's)."""

    detection: bool
    num_patches: int | None = None
    max_instances: int | None = None
    focal_px: tuple[float, float] | None = None
    """The request's focal lengths ``(fx, fy)`` px; ``None``: the model's own."""


def windows(width: int, height: int, stride_px: int, scale_px: int) -> int:
    """Sliding-window positions over a ``width x height`` frame (those of
    :func:`service.sampling.sliding_window_centres`, counted without making them)."""
    start = min(round(stride_px / 2 / scale_px) * scale_px, (min(width, height) - 1) // scale_px * scale_px)
    return -(-(width - start) // stride_px) * -(-(height - start) // stride_px)


def model_frame(meta: ModelMetadata, width: int, height: int, focal_px: tuple[float, float] | None) -> tuple[int, int]:
    """The size of a ``width x height`` frame of focal lengths ``focal_px`` (``None``: the model's) in the model's
    camera (:mod:`service.pipeline.camera`)."""
    if focal_px is None:
        return width, height
    return max(1, round(width * meta.camera.fx / focal_px[0])), max(1, round(height * meta.camera.fy / focal_px[1]))


def pyramid_windows(config: PipelineConfig, width: int, height: int, scale_px: int) -> int:
    """Sliding-window positions over every level of the detection pyramid of a ``width x height`` frame."""
    return sum(
        windows(max(1, round(width * s)), max(1, round(height * s)), config.detect_stride_px, scale_px)
        for s in config.detect_scales
    )


def object_cost(config: PipelineConfig, meta: ModelMetadata, width: int, height: int, q: CostQuery) -> int:
    """The cost of one object's share of a request on a ``width x height`` image."""
    n = config.num_patches if q.num_patches is None else q.num_patches
    wanted = config.max_instances if q.max_instances is None else q.max_instances
    regions = max(wanted, config.detect_candidates) if q.detection else 1
    finals = wanted if q.detection else 1
    passes = 1 + (meta.rescale.passes if config.rescale and meta.rescale is not None else 0)
    width, height = model_frame(meta, width, height, q.focal_px)  # the frame the detection runs on
    cost = pyramid_windows(config, width, height, meta.heatmap_scale_px) if q.detection else 0
    cost += regions * (n + REGION_PATCHES) + finals * (passes - 1) * (n + REGION_PATCHES)
    if config.refine:
        cost += finals * REFINE_PATCHES
    return cost


def request_cost(objects: list[tuple[PipelineConfig, ModelMetadata]], width: int, height: int, q: CostQuery) -> int:
    """The cost of a request over ``objects`` (each estimator's configuration and its model's metadata)."""
    decode = -(-width * height // DECODE_PIXELS_PER_UNIT)
    return decode + sum(object_cost(config, meta, width, height, q) for config, meta in objects)


def detect_cost(
    objects: list[tuple[PipelineConfig, ModelMetadata]],
    width: int,
    height: int,
    focal_px: tuple[float, float] | None = None,
) -> int:
    """The cost of a ``/detect`` request: decoding and each object's sliding window over its pyramid, on the frame
    as the model's camera sees it (``focal_px``: the request's ``(fx, fy)``; ``None``: the model's own)."""
    decode = -(-width * height // DECODE_PIXELS_PER_UNIT)
    return decode + sum(
        pyramid_windows(config, *model_frame(meta, width, height, focal_px), meta.heatmap_scale_px)
        for config, meta in objects
    )
