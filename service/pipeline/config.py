"""The one place that says what the pipeline runs: :class:`PipelineConfig` and its named presets.

* ``"paper"`` (:data:`PAPER`): the paper's single pass (sections 4.2, 4.3): the best detection, 64 uniform
  patches, the mean of their heatmaps, each corner's global maximum, PnP + RANSAC.
* ``"default"`` (:data:`DEFAULT`): what the service runs: the three best detections each get a pose and the
  best pose score wins, the rescaled pass at the model's calibrated distance, the corners weighted by their
  calibrated noise, and the silhouette refinement with the mesh's parts of one colour and two rounds of its
  rotation search.

The service's settings (:mod:`service.settings`), ``patchpose eval``, ``patchpose calibrate`` and the
benchmarks all start from a preset and change only what they name (:class:`Overrides`). Nothing about a model
is here: that is in its ONNX metadata (:meth:`PipelineConfig.for_model` drops what a model cannot run).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from service.metadata import ModelMetadata
from service.pnp import PnPConfig
from service.refinement.config import RefineConfig


@dataclass(frozen=True)
class PipelineConfig:
    """Run-time knobs of the pipeline (nothing about the model).

    Attributes:
        num_patches: patches sampled per region (``>= 1``).
        max_instances: regions (and so poses) per image at most (``>= 0``).
        detect_stride_px: sliding-window stride for detection (a multiple of the model's heatmap scale).
        detect_threshold: on the smoothed normalised detection score (1 = no evidence, :mod:`service.detection`).
        detect_sigma_cells: Gaussian smoothing of the detection score, in heatmap cells.
        detect_scales: the detection pyramid's levels, each an image scale (``> 0``; 1 the frame as it is, 0.5 half
            its size: objects up to twice nearer than the training distances), searched in this order
            (:mod:`service.pipeline.detect`); a detection's first pass runs at its level.
        detect_candidates: with detection, the best ``max(detect_candidates, max_instances)`` detections each get
            a first-pass pose and the ``max_instances`` poses of highest pose score are kept, best first
            (``>= 1``; 1 with one instance: the paper, the detection of highest detection score).
        max_patches_per_call: largest batch handed to the network during detection (``>= 1``).
        pnp: PnP / RANSAC settings.
        rescale: re-estimate each pose with the object resized to the model's calibrated apparent distance
            (:mod:`service.pipeline.rescale`; needs the model's ``rescale`` calibration).
        weighted_pnp: refine each pose with the corners weighted by the model's calibrated corner noise
            (:mod:`service.corner_noise`; needs the model's ``corner_noise`` calibration).
        refine: refine each final pose on the image's colours (:mod:`service.pipeline.refine`; needs the mesh).
        refine_config: the silhouette search.
        camera_tolerance: a request's camera whose focal lengths are within this relative difference of the
            model's is used as it is; any other is resampled into the model's (:mod:`service.pipeline.camera`).
    """

    num_patches: int = 64
    max_instances: int = 1
    detect_stride_px: int = 16
    detect_threshold: float = 1.08
    detect_sigma_cells: float = 2.0
    detect_scales: tuple[float, ...] = (1.0,)
    detect_candidates: int = 1
    max_patches_per_call: int = 256
    pnp: PnPConfig = field(default_factory=PnPConfig)
    rescale: bool = False
    weighted_pnp: bool = False
    refine: bool = False
    refine_config: RefineConfig = field(default_factory=RefineConfig)
    camera_tolerance: float = 0.01

    def __post_init__(self) -> None:
        if self.num_patches <= 0 or self.max_patches_per_call <= 0 or self.max_instances < 0:
            raise ValueError(f"invalid pipeline config {self}")
        if self.detect_candidates < 1 or self.detect_stride_px <= 0 or not self.camera_tolerance >= 0:
            raise ValueError(f"invalid pipeline config {self}")
        scales = self.detect_scales
        if not scales or len(set(scales)) != len(scales) or not all(0 < s < float("inf") for s in scales):
            raise ValueError(f"detect_scales must be distinct positive finite scales, got {scales}")

    def for_model(self, meta: ModelMetadata) -> PipelineConfig:
        """This configuration for ``meta``'s network: ``rescale`` and ``weighted_pnp`` kept only where the model
        carries their calibrations, ``refine`` only where it names a mesh."""
        return dataclasses.replace(
            self,
            rescale=self.rescale and meta.rescale is not None,
            weighted_pnp=self.weighted_pnp and meta.corner_noise is not None,
            refine=self.refine and meta.mesh_file is not None,
        )


PAPER = PipelineConfig()
"""The paper's single pass (module docstring)."""

DEFAULT = PipelineConfig(
    detect_candidates=3,
    rescale=True,
    weighted_pnp=True,
    refine=True,
    refine_config=RefineConfig(rotation=True, rotation_rounds=2, parts=True),
)
"""What the service runs (module docstring)."""

PRESETS: Mapping[str, PipelineConfig] = MappingProxyType({"paper": PAPER, "default": DEFAULT})
"""The presets by name."""


def preset(name: str) -> PipelineConfig:
    """The preset called ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown pipeline preset {name!r}; known: {sorted(PRESETS)}") from None


@dataclass(frozen=True)
class Overrides:
    """Changes to a preset; ``None`` keeps the preset's value (the service's settings and the CLIs' flags)."""

    num_patches: int | None = None
    max_instances: int | None = None
    detect_candidates: int | None = None
    detect_scales: tuple[float, ...] | None = None
    rescale: bool | None = None
    weighted_pnp: bool | None = None
    refine: bool | None = None
    refine_rotation: bool | None = None
    refine_rotation_rounds: int | None = None
    refine_parts: bool | None = None

    def apply(self, base: PipelineConfig) -> PipelineConfig:
        """``base`` with every field given here replaced (``ValueError`` where the result is invalid)."""
        refine_fields = {"refine_rotation": "rotation", "refine_rotation_rounds": "rotation_rounds"}
        refine_fields["refine_parts"] = "parts"
        given = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        refine = {refine_fields[k]: given.pop(k) for k in list(given) if k in refine_fields}
        if refine:
            given["refine_config"] = dataclasses.replace(base.refine_config, **refine)
        return dataclasses.replace(base, **given)
