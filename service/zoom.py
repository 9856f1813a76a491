"""The geometry of the rescaled pass: a window of the image resized, and the camera that sees it.

A 32-px patch sees too little of the object to tell its scale well, and the least-squares network
answers with the *average* of the corner positions it finds plausible: its corner boxes are pulled
toward the sizes it saw most in training, a depth error that mostly depends on the object's apparent size.

Rescaling removes the dependence (:mod:`service.pipeline.rescale`). After a first pose with ``|t| = d``, the
window of the image around the object is resized by ``s = d / distance_mm`` (:func:`zoomed_view`; times the
calibration camera's focal length over the image's, :func:`zoom_factor`): a pinhole
camera ``K`` seeing a cropped and resized image is the camera ``S K`` (``S``: the crop's translation, then
:func:`resize_matrix`), so the object now looks as it would at ``|t| / s ~ distance_mm`` and the pose solved with
``S K`` is directly the pose in the original camera frame. The network then works at one apparent size, where its
remaining bias is one number, ``depth_bias`` (the median relative ``|t|`` error measured on held-out renders by
``patchpose calibrate``), divided out of the translation (:func:`debiased_translation`). Where the first pose was
wrong by a factor ``f`` the rescaled pass sees the object at ``f`` times ``distance_mm``: close to the size it was
calibrated at, not at the size of the first pass.

Pixel convention: OpenCV's, pixel centres at integer coordinates. ``cv2.resize`` to ``(W', H')`` maps
``x' = (x + 0.5) W' / W - 0.5`` (and the same in ``y``), which :func:`resize_matrix` writes as a 3x3
matrix acting on homogeneous pixels, so ``K' = S K``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray


def resize_matrix(image_wh: tuple[int, int], resized_wh: tuple[int, int]) -> NDArray[np.float64]:
    """The 3x3 pixel map ``S`` of ``cv2.resize`` from ``image_wh`` to ``resized_wh`` (module docstring)."""
    (W, H), (W2, H2) = image_wh, resized_wh
    sx, sy = W2 / W, H2 / H
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def zoom_factor(
    t_m2c: ArrayLike, distance_mm: float, max_zoom: float, focal_ratio: float = 1.0, level: float = 1.0
) -> float:
    """``s = focal_ratio |t_m2c| / distance_mm``, the distance ratio clipped to ``[1 / max_zoom, max_zoom]``
    (``max_zoom >= 1``), a range the detection pyramid's ``level`` (``> 0``) widens: to ``level / max_zoom`` below
    for a level under 1, to ``level * max_zoom`` above for one over 1 (the level found the object that much nearer
    or farther than the training distances).

    ``focal_ratio`` is the calibration camera's focal length over the image's (``> 0``): the object's apparent
    size is ``f / |t|``, so an image of another focal length needs that much more zoom to show it as the
    calibration camera did at ``distance_mm``.
    """
    if distance_mm <= 0 or max_zoom < 1 or not focal_ratio > 0 or not level > 0:
        raise ValueError(
            f"need distance_mm > 0, max_zoom >= 1, focal_ratio > 0 and level > 0, got {distance_mm}, {max_zoom}, "
            f"{focal_ratio}, {level}"
        )
    s = float(np.linalg.norm(np.asarray(t_m2c, dtype=np.float64))) / distance_mm
    return focal_ratio * float(np.clip(s, min(level, 1.0) / max_zoom, max(level, 1.0) * max_zoom))


def zoomed_view(
    image_rgb: NDArray[np.uint8], K: ArrayLike, s: float, centre_xy: ArrayLike, half_px: int
) -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]:
    """The window of the image resized by ``s`` that holds ``half_px`` resized pixels around ``centre_xy``.

    Only that part of the image is resized (a crop of the original, ``cv2.resize``), so the cost and the memory
    do not grow with the frame or the zoom.

    Args:
        image_rgb: ``(H, W, 3)`` uint8.
        K: ``(3, 3)`` intrinsics of ``image_rgb``.
        s: scale factor (> 0); ``INTER_AREA`` when shrinking (no aliasing), ``INTER_LINEAR`` when enlarging.
        centre_xy: ``(x, y)`` px of ``image_rgb`` the window is centred on.
        half_px: half the window's side, in resized pixels (the window is clipped to the resized image).

    Returns:
        ``(view, K', S)``: the window, ``K' = S K`` the camera that sees it and ``S`` the pixel map
        (3, 3) from ``image_rgb``'s pixels to the window's.
    """
    if s <= 0 or half_px <= 0:
        raise ValueError(f"need a positive scale factor and window, got {s}, {half_px}")
    H, W = image_rgb.shape[:2]
    cx, cy = np.asarray(centre_xy, dtype=np.float64).reshape(2)
    reach = (half_px + 2) / s  # original pixels, with a margin for the interpolation's support
    x0, x1 = max(0, math.floor(cx - reach)), min(W, math.ceil(cx + reach))
    y0, y1 = max(0, math.floor(cy - reach)), min(H, math.ceil(cy + reach))
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"the window around ({cx:.1f}, {cy:.1f}) lies outside the {W}x{H} image")
    crop = image_rgb[y0:y1, x0:x1]
    size = (max(1, round((x1 - x0) * s)), max(1, round((y1 - y0) * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    view = np.asarray(cv2.resize(crop, size, interpolation=interp), dtype=np.uint8)
    S = resize_matrix((x1 - x0, y1 - y0), size) @ np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    return view, S @ np.asarray(K, dtype=np.float64).reshape(3, 3), S


def map_points(S: ArrayLike, xy: ArrayLike) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` through the affine pixel map ``S`` (3, 3): ``(S @ [x, y, 1])[:2]``.

    ``map_points(np.linalg.inv(S), xy)`` takes pixels of the resized image back to the original's.
    """
    M = np.asarray(S, dtype=np.float64).reshape(3, 3)
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return p @ M[:2, :2].T + M[:2, 2]


def debiased_translation(t_m2c: ArrayLike, depth_bias: float) -> NDArray[np.float64]:
    """``t / (1 + depth_bias)``: the translation with the calibrated relative ``|t|`` bias divided out."""
    if depth_bias <= -1:
        raise ValueError(f"depth_bias must exceed -1, got {depth_bias}")
    return np.asarray(t_m2c, dtype=np.float64).reshape(3) / (1.0 + depth_bias)
