"""The virtual camera: an image resampled so that it is seen with another focal length.

For a pinhole camera a change of intrinsics is an exact image warp: the pixel ``p`` of a camera ``K`` and the
pixel ``p' = S p`` of the camera ``S K`` see the same ray, for any invertible affine ``S`` of the image plane.
A network trained at one focal length ``(fx_m, fy_m)`` sees an object at the apparent size it learnt when the
image of another camera ``K`` is resized by ``(fx_m / fx, fy_m / fy)`` (:func:`virtual_view`): the view's camera
``K_v = S K`` has (up to the rounding of the view's size, below 0.5 px over the frame) the model's focal
length. A pose solved with ``K_v`` in the view is the pose in the original camera frame: ``R`` and ``t`` do not
change; image points map back with ``S^-1`` (:func:`service.zoom.map_points`).

Pixel convention: OpenCV's, pixel centres on integers; ``S`` is :func:`service.zoom.resize_matrix`'s. Units: px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.zoom import resize_matrix


@dataclass(frozen=True)
class View:
    """An image as a camera sees it: ``image`` (H, W, 3) uint8, its intrinsics ``K`` (3, 3) px and the pixel map
    ``S`` (3, 3) from the original image's pixels to ``image``'s (the identity for the original itself)."""

    image: NDArray[np.uint8]
    K: NDArray[np.float64]
    S: NDArray[np.float64]

    @property
    def resampled(self) -> bool:
        return not np.array_equal(self.S, np.eye(3))


def focal_scale(K: ArrayLike, focal_xy: tuple[float, float]) -> tuple[float, float]:
    """The resize ``(sx, sy) = (fx_m / fx, fy_m / fy)`` that shows what the camera ``K`` (3, 3) sees with the focal
    length ``focal_xy = (fx_m, fy_m)`` px."""
    M = np.asarray(K, dtype=np.float64).reshape(3, 3)
    return focal_xy[0] / float(M[0, 0]), focal_xy[1] / float(M[1, 1])


def virtual_view(image_rgb: NDArray[np.uint8], K: ArrayLike, focal_xy: tuple[float, float]) -> View:
    """``image_rgb`` (H, W, 3) uint8 of the camera ``K`` resized into the camera of focal length ``focal_xy`` px.

    The whole frame is resized by :func:`focal_scale` (``INTER_AREA`` where both axes shrink, no aliasing, else
    ``INTER_LINEAR``); the view is ``round(W sx) x round(H sy)`` px, at least 1 x 1. ``ValueError`` for a
    non-positive or non-finite scale.
    """
    sx, sy = focal_scale(K, focal_xy)
    if not (math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
        raise ValueError(f"cannot resize by ({sx}, {sy})")
    H, W = image_rgb.shape[:2]
    size = (max(1, round(W * sx)), max(1, round(H * sy)))
    interp = cv2.INTER_AREA if sx <= 1 and sy <= 1 else cv2.INTER_LINEAR
    view = np.asarray(cv2.resize(image_rgb, size, interpolation=interp), dtype=np.uint8)
    S = resize_matrix((W, H), size)
    return View(view, S @ np.asarray(K, dtype=np.float64).reshape(3, 3), S)
