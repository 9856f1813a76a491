"""How rigidly a pose explains its own 2D corners: the consistency factor of the pose score.

A pose is solved from 8 corner points ``c_k`` (px) found independently in 8 heatmaps. When they are right
they are the projection of one rigid box, so the solved pose projects every corner back onto its point;
when some of them are wrong (an occluder's vote, an ambiguous part) no rigid box fits them all and the
largest residual ``r = max_k |pi(R X_k + t) - c_k|`` grows. Measured relative to the size of the projected
box, so that it means the same near and far:

    consistency = exp(-r / (CONSISTENCY_SCALE * d)),    d = diagonal of the 2D bounding box of pi(R X_k + t)

It is 1 for a perfectly rigid set of corners and ``1/e`` when the worst corner is off by ``CONSISTENCY_SCALE``
of the box's projected diagonal. The pose score is its product with the heatmap agreement
(:class:`service.pipeline.propose.PeakScore`); it ranks poses, it is not a probability.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from service.geometry import project

CONSISTENCY_SCALE = 0.05
"""Worst-corner residual, as a fraction of the projected box diagonal, at which the factor is ``1/e``."""


def max_corner_residual_px(
    corners_3d: ArrayLike, corners_2d: ArrayLike, K: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike
) -> tuple[float, float]:
    """``(r, d)`` px: the largest distance between a corner's 2D point ``corners_2d`` (N, 2) and the pose's
    projection of ``corners_3d`` (N, 3) mm, and the diagonal of the projections' 2D bounding box."""
    proj = project(corners_3d, K, R_m2c, t_m2c)
    pts = np.asarray(corners_2d, dtype=np.float64).reshape(proj.shape)
    r = float(np.linalg.norm(proj - pts, axis=1).max())
    d = float(np.linalg.norm(proj.max(axis=0) - proj.min(axis=0)))
    return r, d


def corner_consistency(
    corners_3d: ArrayLike,
    corners_2d: ArrayLike,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    scale: float = CONSISTENCY_SCALE,
) -> float:
    """The consistency factor in ``(0, 1]`` of the module docstring (0 for a degenerate, point-sized box)."""
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    r, d = max_corner_residual_px(corners_3d, corners_2d, K, R_m2c, t_m2c)
    if not (math.isfinite(r) and math.isfinite(d)) or d <= 0.0:
        return 0.0
    return math.exp(-r / (scale * d))
