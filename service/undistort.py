"""Lens distortion: OpenCV's radial-tangential model, removed from an image and applied to points.

Coefficients are ``(k1, k2, p1, p2, k3)`` (:data:`DISTORTION_FIELDS`), OpenCV's order and meaning: a point of
normalised camera coordinates ``(x, y)``, ``r^2 = x^2 + y^2``, is seen at
``x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`` (and the same for ``y`` with ``p1``, ``p2``
swapped), then through ``K``. The undistorted image (:func:`undistort_image`) is the pinhole camera with the same
``K``: a pose estimated in it is in the undistorted camera frame, which is the physical camera's frame (OpenCV
camera frame, mm). :func:`distort_points` takes pixels of the undistorted image to the original's,
:func:`undistort_points` back.

The remap of one camera and image size is built once (``cv2.initUndistortRectifyMap``) and kept in a bounded
least-recently-used cache of :data:`MAP_CACHE_SIZE` maps (one 1920 x 1080 map takes 12 MB).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

DISTORTION_FIELDS = ("k1", "k2", "p1", "p2", "k3")
MAP_CACHE_SIZE = 4
"""Remaps kept (the cameras seen most recently, one per image size)."""
_ITERATIONS = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


def coefficients(dist: ArrayLike) -> NDArray[np.float64]:
    """``dist`` as the (5,) float64 ``(k1, k2, p1, p2, k3)``; 4 coefficients get ``k3 = 0``; ``ValueError`` for
    any other length or a non-finite value."""
    d = np.asarray(dist, dtype=np.float64).reshape(-1)
    if len(d) == 4:
        d = np.append(d, 0.0)
    if len(d) != 5 or not np.isfinite(d).all():
        raise ValueError(f"distortion needs 4 or 5 finite coefficients (k1, k2, p1, p2[, k3]), got {d.tolist()}")
    return d


def is_distorted(dist: ArrayLike | None) -> bool:
    """Whether ``dist`` (or ``None``: no distortion) has a non-zero coefficient."""
    return dist is not None and bool(np.any(coefficients(dist) != 0.0))


def distortion_or_none(dist: ArrayLike | None) -> NDArray[np.float64] | None:
    """``dist`` as :func:`coefficients`, or ``None`` where it has no non-zero coefficient (or is ``None``)."""
    if dist is None:
        return None
    d = coefficients(dist)
    return d if d.any() else None


@functools.lru_cache(maxsize=MAP_CACHE_SIZE)
def _remap(K: tuple[float, ...], dist: tuple[float, ...], size: tuple[int, int]) -> tuple[NDArray, NDArray]:
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    map1, map2 = cv2.initUndistortRectifyMap(Km, np.asarray(dist), None, Km, size, cv2.CV_16SC2)
    map1.setflags(write=False)
    map2.setflags(write=False)
    return map1, map2


def undistort_image(image_rgb: NDArray[np.uint8], K: ArrayLike, dist: ArrayLike) -> NDArray[np.uint8]:
    """``image_rgb`` (H, W, 3) uint8 of the camera ``K`` (3, 3) with distortion ``dist``, as the pinhole camera
    ``K`` sees it (same size; bilinear; pixels whose ray falls outside the original repeat its border)."""
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    H, W = image_rgb.shape[:2]
    map1, map2 = _remap(tuple(Km.ravel().tolist()), tuple(coefficients(dist).tolist()), (W, H))
    out = cv2.remap(image_rgb, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.uint8)


def distort_points(xy: ArrayLike, K: ArrayLike, dist: ArrayLike) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` of the undistorted image -> the same rays' pixels ``(N, 2)`` in the distorted original."""
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    rays = np.column_stack([p, np.ones(len(p))]) @ np.linalg.inv(Km).T
    rays /= rays[:, 2:3]
    out, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), Km, coefficients(dist))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def undistort_points(xy: ArrayLike, K: ArrayLike, dist: ArrayLike) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` of the distorted original -> the same rays' pixels ``(N, 2)`` in the undistorted image
    (OpenCV's iterative inverse, to 1e-10 in normalised coordinates)."""
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(p, Km, coefficients(dist), None, None, Km, _ITERATIONS)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)
