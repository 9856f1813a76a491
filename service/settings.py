"""The service's settings, read from ``PATCHPOSE_*`` environment variables (pydantic-settings).

Only deployment knobs live here (where the models are, how to batch, what to accept); everything
about a model is in its ONNX file's metadata.
"""

from __future__ import annotations

from pathlib import Path
from typing import Self

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.batching import BatchingConfig
from service.decode import ImageLimits
from service.heatmaps import UnknownAggregationError, get_aggregation

ENV_PREFIX = "PATCHPOSE_"


class Settings(BaseSettings):
    """Deployment settings; each field ``foo`` is read from ``PATCHPOSE_FOO``."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, frozen=True, extra="ignore")

    models_dir: Path = Field(default=Path("models"), description="directory of <name>/model.onnx files")
    host: str = Field(default="127.0.0.1", description="address uvicorn binds")
    port: int = Field(default=8000, ge=0, le=65535)
    log_level: str = "info"
    intra_op_threads: int | None = Field(default=None, ge=1, description="onnxruntime threads; None: its default")
    warmup_batch_sizes: tuple[int, ...] = Field(default=(1, 64), description="batch sizes run once at start-up")

    max_batch_size: int = Field(default=256, ge=1, description="patches per onnxruntime call")
    max_delay_ms: float = Field(default=2.0, ge=0, description="longest wait for a batch to fill, ms")
    max_queue_patches: int = Field(default=8192, ge=1, description="patches waiting per model before 503")
    retry_after_s: int = Field(default=1, ge=1, description="Retry-After sent with a 503")

    max_image_bytes: int = Field(default=20 * 1024 * 1024, ge=1, description="largest encoded image, bytes")
    max_image_pixels: int = Field(default=4096 * 4096, ge=1, description="largest decoded image, pixels")

    default_num_patches: int = Field(default=64, ge=1, description="patches sampled per region")
    max_num_patches: int = Field(default=1024, ge=1, description="largest num_patches a request may ask for")
    default_max_instances: int = Field(default=1, ge=1, description="instances per object when not asked")
    rescale: bool = Field(
        default=True,
        description="re-estimate each pose at the model's calibrated apparent distance (service.rescale), "
        "for models that carry the calibration (patchpose calibrate); others run the single pass",
    )
    weighted_pnp: bool = Field(
        default=True,
        description="refine each pose with the corners weighted by the model's calibrated corner noise "
        "(service.corner_noise), for models that carry it (patchpose calibrate); others weigh the corners alike",
    )
    refine: bool = Field(
        default=True,
        description="refine each pose's translation on the image's colours around the object's silhouette "
        "(service.refine), for models that ship their mesh; others keep the patch network's translation",
    )
    refine_rotation: bool = Field(
        default=True,
        description="with refine: also refine the rotation about the camera's x and y axes on the silhouette "
        "(service.refine.refine_rotation; ~5x the refinement's time), then the translation again",
    )
    refine_rotation_rounds: int = Field(
        default=2,
        ge=1,
        description="with refine_rotation: rounds of the rotation search, each followed by the translation again "
        "(each starts where the last stopped; service.refine.refine_pose)",
    )
    refine_parts: bool = Field(
        default=True,
        description="with refine: score the mesh's parts of one colour (service.parts: faces, spots, labels) as "
        "regions of their own too, and refine the rotation about the viewing axis as well; meshes without vertex "
        "colours are refined on their outline alone",
    )
    detect_candidates: int = Field(
        default=3,
        ge=1,
        description="detections that each get a pose before the best max_instances by pose score are kept "
        "(1: the paper, the best detection scores)",
    )
    aggregation: str = Field(
        default="mean",
        description="heatmap aggregation rule (service.heatmaps); a model's rescale and corner noise calibrations "
        "must have been measured with it (patchpose calibrate --aggregation)",
    )
    max_instances_limit: int = Field(default=16, ge=1, description="largest max_instances a request may ask for")

    @field_validator("aggregation")
    @classmethod
    def _known_rule(cls, v: str) -> str:
        try:
            get_aggregation(v)
        except UnknownAggregationError as exc:
            raise ValueError(exc.args[0]) from None
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.default_num_patches > self.max_num_patches:
            raise ValueError("default_num_patches exceeds max_num_patches")
        if self.default_max_instances > self.max_instances_limit:
            raise ValueError("default_max_instances exceeds max_instances_limit")
        return self

    def batching(self) -> BatchingConfig:
        return BatchingConfig(
            max_batch_size=self.max_batch_size,
            max_delay_ms=self.max_delay_ms,
            max_queue_patches=self.max_queue_patches,
        )

    def image_limits(self) -> ImageLimits:
        return ImageLimits(max_bytes=self.max_image_bytes, max_pixels=self.max_image_pixels)
