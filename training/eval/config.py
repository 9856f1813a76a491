"""What one ``patchpose eval`` runs: :class:`EvalConfig`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from service.pipeline.config import PAPER, PipelineConfig
from training.research.rules import ResearchRules

SAMPLINGS = ("uniform", "mask")
"""Patch sampling of :class:`EvalConfig`: the service's uniform sampling in the region, or the mask oracle."""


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
    max_model_points: int | None = None
    """The point-based errors' model points: every vertex of the dataset's model (``None``, the BOP toolkit's), or
    a deterministic sample of at most this many (:func:`training.eval.scoring.model_points`)."""
    vsd: bool = True
    """Compute BOP 2019's VSD (and so AR) on the frames with a depth image; ``False`` skips its depth renders."""
    pipeline: PipelineConfig = PAPER
    """The pipeline every patch network runs (``patchpose eval --preset``; less what a model cannot run)."""
    rules: ResearchRules = field(default_factory=ResearchRules)
    """The research rules run instead of the service's (default: none, the service's own)."""
    progress: bool = True
    sensor: tuple[str, ...] = ()
    """Sensor effects (:data:`training.sensor.EFFECTS`) applied to every test image before estimation, with
    parameters drawn per frame from :class:`training.sensor.SensorConfig`'s ranges
    (:func:`training.eval.run.sensor_image`); empty: the images as stored."""
    sensor_seed: int = 0
    """Seed of the sensor effects' draws; each frame's is seeded from ``(sensor_seed, scene_id, im_id)``."""
    sampling: Literal["uniform", "mask"] = "uniform"
    """``"mask"`` (an oracle ablation, needs ``gt_region`` and :class:`service.pipeline.estimator.PoseEstimator`
    models): patch centres uniform on the lattice points of the instance's ground-truth visible mask inside its
    region (:func:`training.research.sampling.mask_centres`) instead of uniform in the region."""
