"""The translation search warping a signed distance resolved finer than a pixel (measured, not adopted).

The translation search warps the pose's signed distance (:func:`service.refinement.score.signed_distance`), whose
distances are the pixel grid's; interpolating them blurs the boundary, so every hypothesis but the pose itself
scores a little lower than its silhouette drawn there would. :func:`subpixel_signed_distance` resolves the
distance on a grid ``factor`` times finer, smooth across the boundary; :func:`subpixel_distance_field` is the
:data:`service.refinement.score.DistanceField` the pipeline's refinement takes for it
(``patchpose eval --refine-set warp_subpixel=N``).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
from numpy.typing import NDArray

from service.refinement.score import DistanceField, signed_distance


def subpixel_signed_distance(cover: NDArray[np.float32], factor: int) -> NDArray[np.float32]:
    """:func:`signed_distance` resolved below a pixel: ``cover`` (H, W) resized ``factor`` times larger (bilinear, so
    the boundary passes where the coverage crosses one half), its distances (in pixels of ``cover``) averaged back
    over each pixel's ``factor x factor`` block. Unlike :func:`signed_distance` it is smooth across the boundary, so
    that interpolating it (a warp by a fraction of a pixel) gives about the distances of the warped silhouette;
    ``factor`` 1 is :func:`signed_distance` itself."""
    if factor == 1:
        return signed_distance(cover)
    H, W = cover.shape
    fine = cv2.resize(cover, (W * factor, H * factor), interpolation=cv2.INTER_LINEAR)
    inside = (fine > 0.5).astype(np.uint8)
    d_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sd = np.where(inside > 0, d_in - 0.5, 0.5 - d_out).astype(np.float32) / factor
    return np.asarray(cv2.resize(sd, (W, H), interpolation=cv2.INTER_AREA), dtype=np.float32)


def subpixel_distance_field(factor: int) -> DistanceField:
    """The :data:`~service.refinement.score.DistanceField` of :func:`subpixel_signed_distance` at ``factor >= 1``."""
    if factor < 1:
        raise ValueError(f"the subpixel factor must be at least 1, got {factor}")
    return functools.partial(subpixel_signed_distance, factor=factor)
