"""What an exported model says about itself: the contract between ``training.export`` and ``service.model``.

Every field is stored in the ONNX file's ``metadata_props`` under ``patchpose.<field>`` as JSON, so
the file alone tells the runtime how to cut, normalise and interpret patches. Nothing about a model
is repeated in the service's settings.
"""

from __future__ import annotations

import json
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from service.geometry import CORNER_ORDER, K_from_intrinsics

FORMAT = "patchpose-onnx/1"
PREFIX = "patchpose."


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


class ModelMetadata(BaseModel):
    """Self-description of one object's patch-heatmap network."""

    model_config = ConfigDict(frozen=True)

    format: Literal["patchpose-onnx/1"] = "patchpose-onnx/1"
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    version: str = "1"
    obj_id: int = Field(ge=0, description="BOP object id")
    architecture: str = Field(description="network preset / family that produced the weights")
    input_name: str = "patches"
    output_name: str = "heatmaps"
    patch_size: int = Field(gt=0)
    colour_order: Literal["RGB"] = "RGB"
    input_layout: Literal["NCHW"] = "NCHW"
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    heatmap_height: int = Field(gt=0)
    heatmap_width: int = Field(gt=0)
    heatmap_scale_px: int = Field(gt=0, description="image pixels per heatmap cell")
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

    @field_validator("corner_order")
    @classmethod
    def _same_corner_order(cls, v: str) -> str:
        if v != CORNER_ORDER:
            raise ValueError(f"model uses an unknown corner order: {v!r}")
        return v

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
