"""Request and response models of the HTTP API, shared by the server and ``service.client``.

Units: pixels for image quantities (origin at the centre of the top-left pixel, ``x`` right, ``y``
down), millimetres for translations, milliseconds for timings. Poses map model to camera
coordinates in the OpenCV camera frame: ``X_c = R @ X_m + t_mm``.

The server validates requests against these models strictly (``strict=True`` at its boundary,
:mod:`service.routes.inputs`): a number is a finite JSON number within its range, an integer a JSON integer
(``true`` and ``2.0`` are not integers), unknown fields are refused.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue

from service.geometry import CORNER_ORDER
from service.metadata import ModelMetadata

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[float], Field(min_length=4, max_length=4)]
Matrix3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]
Corners2D = Annotated[list[Vec2], Field(min_length=8, max_length=8)]
ObjectName = Annotated[str, Field(min_length=1, max_length=64)]
Quality = Literal["fast", "default"]
"""A request's pipeline: ``fast``, the paper's single pass; ``default``, the service's configured pipeline."""

MAX_FOCAL_PX = 1e6
MAX_COORD_PX = 1 << 20
MAX_DISTORTION = 1e3
MAX_OBJECTS = 32

CAMERA_EXAMPLE: dict[str, JsonValue] = {"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899}
REGION_EXAMPLE: dict[str, JsonValue] = {"x": 240, "y": 160, "w": 160, "h": 160}


class Camera(BaseModel):
    """Pinhole intrinsics in pixels and, optionally, OpenCV's lens distortion coefficients (all 0: none).

    With distortion the image is undistorted before anything else and the pose is in the undistorted camera's
    frame (the physical camera's); ``corners_2d`` and ``region`` are pixels of the image as sent.
    """

    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [CAMERA_EXAMPLE]}
    )

    fx: float = Field(ge=1, le=MAX_FOCAL_PX, description="focal length along x, px")
    fy: float = Field(ge=1, le=MAX_FOCAL_PX, description="focal length along y, px")
    cx: float = Field(ge=-MAX_COORD_PX, le=MAX_COORD_PX, description="principal point x, px")
    cy: float = Field(ge=-MAX_COORD_PX, le=MAX_COORD_PX, description="principal point y, px")
    k1: float = Field(default=0.0, ge=-MAX_DISTORTION, le=MAX_DISTORTION, description="radial distortion r^2")
    k2: float = Field(default=0.0, ge=-MAX_DISTORTION, le=MAX_DISTORTION, description="radial distortion r^4")
    p1: float = Field(default=0.0, ge=-MAX_DISTORTION, le=MAX_DISTORTION, description="tangential distortion")
    p2: float = Field(default=0.0, ge=-MAX_DISTORTION, le=MAX_DISTORTION, description="tangential distortion")
    k3: float = Field(default=0.0, ge=-MAX_DISTORTION, le=MAX_DISTORTION, description="radial distortion r^6")


class Region(BaseModel):
    """An axis-aligned image rectangle: top-left corner ``(x, y)`` and size ``w x h``, px."""

    model_config = ConfigDict(frozen=True, extra="forbid", json_schema_extra={"examples": [REGION_EXAMPLE]})

    x: int = Field(ge=-MAX_COORD_PX, le=MAX_COORD_PX)
    y: int = Field(ge=-MAX_COORD_PX, le=MAX_COORD_PX)
    w: int = Field(gt=0, le=MAX_COORD_PX)
    h: int = Field(gt=0, le=MAX_COORD_PX)


class PoseOptions(BaseModel):
    """Optional inputs of ``/pose`` and ``/detect`` (multipart fields or JSON body members)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    objects: list[ObjectName] | None = Field(
        default=None, min_length=1, max_length=MAX_OBJECTS, description="object names; default: every loaded model"
    )
    camera: Camera | None = Field(
        default=None,
        description="the camera that took the image; default: each model's training camera, only for an image of "
        "that camera's size",
    )
    region: Region | None = Field(default=None, description="skip detection and estimate in this region")
    num_patches: int | None = Field(default=None, ge=1, lt=2**31, description="patches sampled per region")
    seed: int | None = Field(default=None, ge=0, lt=2**63, description="seed of the patch sampling")
    max_instances: int | None = Field(default=None, ge=1, lt=2**31, description="instances per object at most")
    quality: Quality | None = Field(
        default=None,
        description="fast: the paper's single pass (no rescaled pass, no corner weights, no refinement); "
        "default: the pipeline the service is configured with",
    )


class PoseJSONRequest(PoseOptions):
    """``/pose`` or ``/detect`` as a JSON body: the image as base64 (standard alphabet) plus the options."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [{"image_base64": "iVBORw0KGgoAAAANSUhEUgAA...", "objects": ["ape"], "num_patches": 64}]
        },
    )

    image_base64: str = Field(min_length=1, description="JPEG or PNG bytes, base64-encoded")


class Timings(BaseModel):
    """Where the time went, ms. Stage times are summed over objects; ``total_ms`` is wall clock."""

    decode_ms: float = 0.0
    detect_ms: float = 0.0
    infer_ms: float = 0.0
    accumulate_ms: float = 0.0
    pnp_ms: float = 0.0
    refine_ms: float = 0.0
    total_ms: float = 0.0
    queue_ms: float = Field(default=0.0, description="waiting for admission (part of total_ms)")


class PoseInstance(BaseModel):
    """One object instance found in the image, with its 6-DoF pose."""

    object: str = Field(description="model name")
    score: float = Field(
        description="pose confidence in [0, 1]: agreement of the patches' heatmaps times the rigid consistency "
        "of the pose with its 8 corners"
    )
    R: Matrix3 = Field(description="rotation model->camera, row-major 3x3")
    t_mm: Vec3 = Field(description="translation model->camera, mm")
    quaternion_wxyz: Vec4 = Field(description="R as a unit quaternion, scalar first, w >= 0")
    corners_2d: Corners2D = Field(description=f"the 8 box corners found in the image, px; order: {CORNER_ORDER}")
    region: Region = Field(description="the image region the patches were sampled in")
    inliers: int = Field(ge=0, le=8, description="PnP RANSAC inliers among the 8 corners")
    rescaled: bool = Field(
        default=False,
        description="whether the pose is the rescaled pass's (re-estimated with the object resized to the model's "
        "calibrated distance, PATCHPOSE_RESCALE); false: the single pass, or the rescaled pass found no pose",
    )
    refined: bool = Field(
        default=False,
        description="whether t_mm is the silhouette refinement's (the distance and image position that best separate "
        "the object's colours from the background's, PATCHPOSE_REFINE); false: the patch network's translation",
    )


class PoseResponse(BaseModel):
    """``/pose``: every instance found (possibly none), best first."""

    image_width: int
    image_height: int
    instances: list[PoseInstance]
    timings_ms: Timings


class Detection(BaseModel):
    """A region where an object was detected."""

    object: str
    region: Region = Field(description="square region centred on the detection")
    centre_xy: Vec2 = Field(description="detection centre, px")
    score: float = Field(description="detection score")


class DetectResponse(BaseModel):
    """``/detect``: every detection (possibly none), best first."""

    image_width: int
    image_height: int
    detections: list[Detection]
    timings_ms: Timings


class ModelInfo(BaseModel):
    """A loaded model and the metadata its ONNX file carries."""

    name: str
    metadata: ModelMetadata
    has_mesh: bool


class ModelsResponse(BaseModel):
    models: list[ModelInfo]


class Health(BaseModel):
    """``/health/live`` and ``/health/ready`` when healthy (not ready is a 503 error body)."""

    status: Literal["ok"]
    models: list[str] = Field(default_factory=list, description="models loaded and warmed up")
    failed: dict[str, str] | None = Field(
        default=None, description="models that failed to load (by directory name) and why; absent when none"
    )


class ErrorBody(BaseModel):
    """Every error response: a message, a stable code, sometimes details."""

    model_config = ConfigDict(extra="allow")

    error: str
    code: str
