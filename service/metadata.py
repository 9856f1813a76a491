"""What an exported model says about itself: the contract between ``training.export`` and ``service.model``.

Every field is stored in the ONNX file's ``metadata_props`` under ``patchpose.<field>`` as JSON, so
the file alone tells the runtime how to cut, normalise and interpret patches. Nothing about a model
is repeated in the service's settings.

``family`` says what the network computes (files written before the field existed are patch models):

* ``"patch-heatmap"``: f(θ), one ``patch_size`` patch -> 8 heatmaps ``(8, H, W)`` relative to the patch
  centre, ``heatmap_scale_px`` image px per cell (:mod:`service.pipeline`);
* ``"holistic-heatmap"`` (the CPM baseline): the whole region, resized to ``input_size`` px -> 8 heatmaps
  ``(8, H, W)`` tiling that input, ``heatmap_scale_px`` *input* px per cell, ``sigma_px`` in input px;
* ``"holistic-corners"`` (the BB8 baseline): the resized region -> ``(16,)``, the 8 corners in normalised
  region coordinates (``training.baselines.runtime``); it has no heatmap, so its heatmap fields hold the
  degenerate grid of one cell covering the input (``1 x 1``, ``heatmap_scale_px == input_size``) and
  ``sigma_px`` is not used.

Holistic models set ``input_size`` (equal to ``patch_size``, the side of the network's square input, so
every reader of ``patch_size`` sees the input it feeds) and ``region_size_px`` is the side of the square
image region that is resized to it.

``rescale`` (patch models, optional, written by ``patchpose calibrate``): the scale normalisation of
:mod:`service.pipeline.rescale`, the apparent distance the estimator re-presents the object at, the number of
such passes and the network's relative ``|t|`` bias there, measured on held-out renders.

``corner_noise`` (patch models, optional, written by ``patchpose calibrate``): the median error of the corner
peaks by depth rank, which weights the corners in the pose's final refinement (:mod:`service.corner_noise`).
"""

from __future__ import annotations

import json
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from service.geometry import CORNER_ORDER, K_from_intrinsics

FORMAT = "patchpose-onnx/1"
PREFIX = "patchpose."

Family = Literal["patch-heatmap", "holistic-corners", "holistic-heatmap"]
HOLISTIC_FAMILIES: tuple[Family, ...] = ("holistic-corners", "holistic-heatmap")


class MetadataError(ValueError):
    """An ONNX file's metadata is missing or inconsistent."""


class CameraIntrinsics(BaseModel):
    """Pinhole intrinsics in pixels, with the image size they belong to."""

    model_config = ConfigDict(frozen=True)

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width: int | None = Field(default=None, gt=0)
    height: int | None = Field(default=None, gt=0)

    def K(self) -> NDArray[np.float64]:
        return K_from_intrinsics(self.fx, self.fy, self.cx, self.cy)


class RescaleCalibration(BaseModel):
    """How the estimator rescales a first pose's image for this network (:mod:`service.pipeline.rescale`)."""

    model_config = ConfigDict(frozen=True)

    distance_mm: float = Field(gt=0, description="apparent |t_m2c| the rescaled passes show the object at")
    passes: int = Field(ge=1, le=4, description="rescaled passes after the first pose")
    depth_bias: float = Field(
        gt=-0.5, lt=0.5, description="median of |t_est| / |t_gt| - 1 after the passes; divided out of t"
    )
    max_zoom: float = Field(default=2.0, ge=1.0, description="the zoom factor is clipped to [1/max_zoom, max_zoom]")
    measured_on: str = Field(description="dataset and split the bias was measured on")
    n_images: int = Field(gt=0, description="poses the median was taken over")
    aggregation: str = Field(
        default="mean", description="heatmap aggregation rule it was measured with (files before this field: mean)"
    )


class CornerNoise(BaseModel):
    """How far the network's corner peaks land from the true corners, by depth rank (:mod:`service.corner_noise`)."""

    model_config = ConfigDict(frozen=True)

    median_error_px: tuple[float, ...] = Field(
        min_length=8,
        max_length=8,
        description="median peak-to-true-corner distance (px) of the corner at each depth rank, farthest first",
    )
    measured_on: str = Field(description="dataset and split the errors were measured on")
    n_poses: int = Field(gt=0, description="poses the medians were taken over")
    aggregation: str = Field(
        default="mean", description="heatmap aggregation rule it was measured with (files before this field: mean)"
    )

    @field_validator("median_error_px")
    @classmethod
    def _positive(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(np.isfinite(e) and e > 0 for e in v):
            raise ValueError(f"median errors must be positive and finite, got {v}")
        return v


class ModelMetadata(BaseModel):
    """Self-description of one object's network (a patch-heatmap network or a holistic baseline: ``family``)."""

    model_config = ConfigDict(frozen=True)

    format: Literal["patchpose-onnx/1"] = "patchpose-onnx/1"
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    version: str = "1"
    obj_id: int = Field(ge=0, description="BOP object id")
    architecture: str = Field(description="network preset / family that produced the weights")
    family: Family = Field(default="patch-heatmap", description="what the network computes (module docstring)")
    input_size: int | None = Field(
        default=None, gt=0, description="holistic models: side (px) of the network input the region is resized to"
    )
    input_name: str = "patches"
    output_name: str = "heatmaps"
    patch_size: int = Field(gt=0)
    colour_order: Literal["RGB"] = "RGB"
    input_layout: Literal["NCHW"] = "NCHW"
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    heatmap_height: int = Field(gt=0)
    heatmap_width: int = Field(gt=0)
    heatmap_scale_px: int = Field(gt=0, description="image pixels per heatmap cell (holistic: input pixels)")
    heatmap_units: Literal["probability per cell"] = "probability per cell"
    sigma_px: float = Field(gt=0)
    num_corners: Literal[8] = 8
    corner_order: str = CORNER_ORDER
    corners_3d_mm: tuple[tuple[float, float, float], ...] = Field(min_length=8, max_length=8)
    diameter_mm: float = Field(gt=0)
    units: Literal["mm"] = "mm"
    symmetry: Literal["none", "continuous", "discrete"] = "none"
    symmetries_continuous: tuple[dict[str, tuple[float, ...]], ...] = ()
    symmetries_discrete: tuple[tuple[float, ...], ...] = ()
    camera: CameraIntrinsics = Field(description="intrinsics of the training renders: the default camera")
    region_size_px: int = Field(gt=0, description="side of the square region sampled around a detection")
    mesh_file: str | None = Field(default=None, description="mesh beside the ONNX file (PLY, mm)")
    rescale: RescaleCalibration | None = Field(default=None, description="scale normalisation (module docstring)")
    corner_noise: CornerNoise | None = Field(default=None, description="corner noise by depth rank (module docstring)")

    @field_validator("corner_order")
    @classmethod
    def _same_corner_order(cls, v: str) -> str:
        if v != CORNER_ORDER:
            raise ValueError(f"model uses an unknown corner order: {v!r}")
        return v

    @model_validator(mode="after")
    def _family_geometry(self) -> ModelMetadata:
        if self.family != "patch-heatmap" and (self.rescale is not None or self.corner_noise is not None):
            raise ValueError("rescale and corner_noise are a patch-heatmap model's fields")
        if self.family == "patch-heatmap":
            if self.input_size is not None:
                raise ValueError("input_size is a holistic model's field; patch-heatmap models have patch_size")
            return self
        if self.input_size != self.patch_size:
            raise ValueError(f"a {self.family} model needs input_size equal to patch_size, got {self.input_size}")
        cover = (self.heatmap_height * self.heatmap_scale_px, self.heatmap_width * self.heatmap_scale_px)
        if cover != (self.input_size, self.input_size):
            raise ValueError(f"the heatmap grid covers {cover} px, not the {self.input_size} px input")
        if self.family == "holistic-corners" and (self.heatmap_height, self.heatmap_width) != (1, 1):
            raise ValueError("a holistic-corners model has no heatmap: its grid must be the single 1 x 1 cell")
        return self

    @property
    def output_shape(self) -> tuple[int, ...]:
        """Shape of the network's output for one input: ``(16,)`` for holistic-corners, else ``(8, H, W)``."""
        if self.family == "holistic-corners":
            return (2 * self.num_corners,)
        return (self.num_corners, self.heatmap_height, self.heatmap_width)

    def corners_3d(self) -> NDArray[np.float64]:
        """The 8 box corners (8, 3) in mm, model frame, fixed order."""
        return np.asarray(self.corners_3d_mm, dtype=np.float64)

    def to_props(self) -> dict[str, str]:
        """``metadata_props`` entries: ``patchpose.<field>`` -> JSON."""
        return {PREFIX + k: json.dumps(v) for k, v in self.model_dump(mode="json").items()}

    @classmethod
    def from_props(cls, props: dict[str, str]) -> ModelMetadata:
        """Parse ``metadata_props``; raises :class:`MetadataError` when incomplete or invalid."""
        fields = {k[len(PREFIX) :]: v for k, v in props.items() if k.startswith(PREFIX)}
        if not fields:
            raise MetadataError("the ONNX file carries no patchpose metadata")
        try:
            return cls.model_validate({k: json.loads(v) for k, v in fields.items()})
        except (json.JSONDecodeError, ValidationError) as exc:
            raise MetadataError(f"invalid patchpose metadata: {exc}") from exc
