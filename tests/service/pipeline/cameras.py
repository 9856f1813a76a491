"""A render seen through other cameras: exact image warps of a pinhole render (for the bundled-model tests).

For a pinhole camera a change of intrinsics is an image warp, so a render of the training camera ``K`` resampled
by an affine pixel map ``A`` is the same scene through the camera ``A K`` (:func:`through`), and remapped through
OpenCV's distortion model it is the scene through ``K`` with that lens (:func:`distorted`); pixels that no ray of
the render reaches are black.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from service.undistort import undistort_points


@dataclass(frozen=True)
class Through:
    """A render through another camera: its ``image``, intrinsics ``K`` and distortion ``dist`` (or ``None``)."""

    image: NDArray[np.uint8]
    K: NDArray[np.float64]
    dist: NDArray[np.float64] | None = None


def through(
    image: NDArray[np.uint8], K: NDArray[np.float64], scale: float, size: tuple[int, int], shift=(0.0, 0.0)
) -> Through:
    """``image`` of ``K`` through the camera of ``scale`` times its focal length, principal point moved so that the
    frame's centre maps to ``size``'s centre plus ``shift`` px, at ``size`` ``(W, H)``."""
    H, W = image.shape[:2]
    w2, h2 = size
    A = np.array([[scale, 0.0, 0.0], [0.0, scale, 0.0], [0.0, 0.0, 1.0]])
    A[0, 2] = (w2 - 1) / 2 + shift[0] - scale * (W - 1) / 2
    A[1, 2] = (h2 - 1) / 2 + shift[1] - scale * (H - 1) / 2
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    if scale < 1:  # area-average first, then place: warpAffine alone would alias
        small = cv2.resize(image, (round(W * scale), round(H * scale)), interpolation=interp)
        S = np.array(
            [
                [small.shape[1] / W, 0, 0.5 * small.shape[1] / W - 0.5],
                [0, small.shape[0] / H, 0.5 * small.shape[0] / H - 0.5],
                [0, 0, 1],
            ]
        )
        T = A @ np.linalg.inv(S)
        out = cv2.warpAffine(small, T[:2], size, flags=cv2.INTER_LINEAR)
    else:
        out = cv2.warpAffine(image, A[:2], size, flags=interp)
    return Through(np.asarray(out, np.uint8), A @ K)


def distorted(image: NDArray[np.uint8], K: NDArray[np.float64], dist: NDArray[np.float64]) -> Through:
    """``image`` of the pinhole ``K`` as the camera ``K`` with the lens ``dist`` sees it."""
    H, W = image.shape[:2]
    v, u = np.mgrid[0:H, 0:W]
    src = undistort_points(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64), K, dist)
    mx, my = (src[:, i].reshape(H, W).astype(np.float32) for i in range(2))
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return Through(np.asarray(out, np.uint8), K, dist)
