"""How the SDK's inputs become a request: an image as a file part, a camera, a region and the options as the
multipart text fields ``/pose`` and ``/detect`` read, each checked here with the server's own schemas.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.schemas import Camera, PoseOptions, Quality, Region

ImageInput = str | os.PathLike[str] | bytes | NDArray[np.uint8]
CameraInput = Camera | Mapping[str, float] | NDArray[np.floating] | Sequence[Sequence[float]] | tuple[Any, Any]
"""A :class:`Camera`, an intrinsics mapping (``fx, fy, cx, cy`` px, optionally ``k1, k2, p1, p2, k3``), a 3x3 ``K``
(numpy or nested lists) or a pair ``(K, distortion)`` with OpenCV's ``(k1, k2, p1, p2[, k3])``."""
RegionInput = Region | Mapping[str, int] | tuple[int, int, int, int]


def encode_image(image: ImageInput) -> tuple[str, bytes, str]:
    """``(filename, bytes, content type)`` of a path, encoded bytes or an (H, W, 3) uint8 RGB array (as PNG)."""
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB array, got {image.shape} {image.dtype}")
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
        if not ok:
            raise ValueError("cannot encode the array as PNG")
        return "image.png", buf.tobytes(), "image/png"
    if isinstance(image, bytes):
        kind = "image/png" if image.startswith(b"\x89PNG") else "image/jpeg"
        return ("image.png" if kind == "image/png" else "image.jpg"), image, kind
    path = Path(image)
    kind = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    return path.name, path.read_bytes(), kind


def camera_of(camera: CameraInput) -> Camera:
    """The :class:`Camera` of any :data:`CameraInput`; ``ValueError`` for a ``K`` that is not
    ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (no skew) or a distortion of other than 4 or 5 coefficients, and
    pydantic's ``ValidationError`` for values out of range."""
    if isinstance(camera, Camera):
        return camera
    if isinstance(camera, Mapping):
        return Camera.model_validate(dict(camera))
    K, dist = camera if isinstance(camera, tuple) and len(camera) == 2 else (camera, None)
    M = np.asarray(K, dtype=np.float64)
    if M.shape != (3, 3) or M[0, 1] != 0 or M[1, 0] != 0 or tuple(M[2]) != (0.0, 0.0, 1.0):
        raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {M.tolist()}")
    fields = {"fx": M[0, 0], "fy": M[1, 1], "cx": M[0, 2], "cy": M[1, 2]}
    if dist is not None:
        d = np.asarray(dist, dtype=np.float64).reshape(-1)
        if len(d) not in (4, 5):
            raise ValueError(f"distortion takes OpenCV's 4 or 5 coefficients (k1, k2, p1, p2[, k3]), got {len(d)}")
        fields.update(zip(("k1", "k2", "p1", "p2", "k3"), d, strict=False))
    return Camera.model_validate({k: float(v) for k, v in fields.items()})


def pose_form(
    objects: list[str] | str | None = None,
    *,
    camera: CameraInput | None = None,
    region: RegionInput | None = None,
    num_patches: int | None = None,
    seed: int | None = None,
    max_instances: int | None = None,
    quality: Quality | None = None,
) -> dict[str, str]:
    """The multipart text fields of a request (validated here with the server's schemas)."""
    fields: dict[str, str] = {}
    if objects is not None:
        fields["objects"] = objects if isinstance(objects, str) else ",".join(objects)
    if camera is not None:
        fields["camera"] = camera_of(camera).model_dump_json()
    if region is not None:
        if isinstance(region, tuple):
            r = Region(x=region[0], y=region[1], w=region[2], h=region[3])
        else:
            r = region if isinstance(region, Region) else Region.model_validate(dict(region))
        fields["region"] = r.model_dump_json()
    for key, value in (("num_patches", num_patches), ("seed", seed), ("max_instances", max_instances)):
        if value is not None:
            fields[key] = str(int(value))
    if quality is not None:
        fields["quality"] = PoseOptions(quality=quality).quality or ""
    return fields
