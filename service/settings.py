"""The service's settings, read from ``PATCHPOSE_*`` environment variables (pydantic-settings).

Deployment knobs (where the models are, how to batch, what to accept, how much work to admit, how to drain, who
may call) and which pipeline preset to run
(:data:`service.pipeline.config.PRESETS`); the pipeline fields default to ``None``, "the preset's", so that
:mod:`service.pipeline.config` alone says what the service runs by default. Everything about a model is in
its ONNX file's metadata.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Self

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from service.admission import AdmissionConfig
from service.batching import BatchingConfig
from service.decode import ImageLimits
from service.pipeline.config import Overrides, PipelineConfig, preset

ENV_PREFIX = "PATCHPOSE_"
PRESET = "the pipeline preset's"
MIN_API_KEY_CHARS = 16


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
    max_num_patches: int = Field(default=1024, ge=1, description="largest num_patches a request may ask for")
    max_instances_limit: int = Field(default=16, ge=1, description="largest max_instances a request may ask for")
    max_buffered_body_bytes: int = Field(
        default=128 * 1024 * 1024, ge=1, description="request bodies held in memory at once, all requests; 503 past it"
    )

    request_timeout_s: float = Field(
        default=30.0, gt=0, le=3600, description="deadline of a request; a client may lower it (X-Request-Timeout)"
    )
    max_inflight_requests: int = Field(default=8, ge=1, description="requests computing at once per process")
    max_inflight_cost: int = Field(
        default=10_000, ge=1, description="estimated cost computing at once (network patches, service.cost)"
    )
    max_request_cost: int = Field(default=40_000, ge=1, description="estimated cost of one request at most; 413 past")
    max_queued_requests: int = Field(default=32, ge=0, description="requests waiting for admission at most")
    max_queue_wait_s: float = Field(default=5.0, ge=0, description="estimated wait for admission at most; 503 past")
    initial_throughput: float = Field(
        default=2000.0, gt=0, description="cost per second assumed before the process has measured its own"
    )
    readiness_overload_s: float | None = Field(
        default=None, gt=0, description="/health/ready answers 503 after shedding load this long; None: never"
    )
    ready_requires_all_models: bool = Field(
        default=True, description="/health/ready needs every model; false: at least one (the others reported)"
    )
    drain_timeout_s: float = Field(
        default=20.0, gt=0, description="after SIGTERM, the longest wait for requests in flight before exiting"
    )
    malloc_arena_max: int | None = Field(
        default=2, ge=1, description="glibc malloc arenas (bounds fragmentation across threads); None: glibc's"
    )

    api_keys: Annotated[tuple[SecretStr, ...], NoDecode] = Field(
        default=(), description="bearer tokens, comma-separated; every endpoint but /health/* needs one; (): open"
    )
    rate_limit_per_s: float | None = Field(
        default=None, gt=0, description="requests per second per client (API key, else address); None: no limit"
    )
    rate_limit_burst: int = Field(default=20, ge=1, description="requests a client may make at once")
    docs: bool = Field(default=True, description="serve /docs (self-contained HTML) and /openapi.json")

    pipeline: str = Field(default="default", description="pipeline preset: 'default' (the service's) or 'paper'")
    default_num_patches: int | None = Field(default=None, ge=1, description=f"patches per region; None: {PRESET}")
    default_max_instances: int | None = Field(
        default=None, ge=1, description=f"instances per object when not asked; None: {PRESET}"
    )
    detect_candidates: int | None = Field(
        default=None, ge=1, description=f"detections that each get a pose before the best are kept; None: {PRESET}"
    )
    detect_scales: Annotated[tuple[float, ...] | None, NoDecode] = Field(
        default=None,
        description=f"the detection pyramid's image scales, comma-separated (0.5: objects up to twice nearer than "
        f"trained, 2: twice farther, at four times the detection's cost); None: {PRESET}",
    )
    rescale: bool | None = Field(default=None, description=f"the rescaled pass (calibrated models); None: {PRESET}")
    weighted_pnp: bool | None = Field(
        default=None, description=f"corners weighted by their calibrated noise (calibrated models); None: {PRESET}"
    )
    refine: bool | None = Field(
        default=None, description=f"the silhouette refinement (models with a mesh); None: {PRESET}"
    )
    refine_rotation: bool | None = Field(default=None, description=f"the refinement's rotation search; None: {PRESET}")
    refine_rotation_rounds: int | None = Field(
        default=None, ge=1, description=f"rounds of the rotation search; None: {PRESET}"
    )
    refine_parts: bool | None = Field(
        default=None, description=f"the refinement scores the mesh's parts of one colour; None: {PRESET}"
    )

    @field_validator("pipeline")
    @classmethod
    def _known_preset(cls, v: str) -> str:
        preset(v)
        return v

    @field_validator("detect_scales", mode="before")
    @classmethod
    def _split_scales(cls, v: object) -> object:
        return tuple(x.strip() for x in v.split(",") if x.strip()) if isinstance(v, str) else v

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, v: object) -> object:
        return tuple(k.strip() for k in v.split(",") if k.strip()) if isinstance(v, str) else v

    @field_validator("api_keys")
    @classmethod
    def _long_keys(cls, v: tuple[SecretStr, ...]) -> tuple[SecretStr, ...]:
        if any(len(k.get_secret_value()) < MIN_API_KEY_CHARS for k in v):
            raise ValueError(f"every API key needs at least {MIN_API_KEY_CHARS} characters")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        config = self.pipeline_config()
        if config.num_patches > self.max_num_patches:
            raise ValueError("default_num_patches exceeds max_num_patches")
        if config.max_instances > self.max_instances_limit:
            raise ValueError("default_max_instances exceeds max_instances_limit")
        return self

    def pipeline_config(self) -> PipelineConfig:
        """The preset with the fields set here replacing its own."""
        return Overrides(
            num_patches=self.default_num_patches,
            max_instances=self.default_max_instances,
            detect_candidates=self.detect_candidates,
            detect_scales=self.detect_scales,
            rescale=self.rescale,
            weighted_pnp=self.weighted_pnp,
            refine=self.refine,
            refine_rotation=self.refine_rotation,
            refine_rotation_rounds=self.refine_rotation_rounds,
            refine_parts=self.refine_parts,
        ).apply(preset(self.pipeline))

    def fast_pipeline_config(self) -> PipelineConfig:
        """What a request with ``quality=fast`` runs: the paper's single pass with this service's patch and
        instance counts (no rescaled pass, corner weights or refinement, whatever else is set here)."""
        return Overrides(num_patches=self.default_num_patches, max_instances=self.default_max_instances).apply(
            preset("paper")
        )

    def batching(self) -> BatchingConfig:
        return BatchingConfig(
            max_batch_size=self.max_batch_size,
            max_delay_ms=self.max_delay_ms,
            max_queue_patches=self.max_queue_patches,
        )

    def image_limits(self) -> ImageLimits:
        return ImageLimits(max_bytes=self.max_image_bytes, max_pixels=self.max_image_pixels)

    def admission(self) -> AdmissionConfig:
        return AdmissionConfig(
            max_inflight_requests=self.max_inflight_requests,
            max_inflight_cost=self.max_inflight_cost,
            max_queued_requests=self.max_queued_requests,
            max_queue_wait_s=self.max_queue_wait_s,
            initial_throughput=self.initial_throughput,
            retry_after_s=self.retry_after_s,
        )
