"""A network's corner noise by depth rank, and the pose refined with each corner weighted by it.

The 8 corner peaks of a patch network are not equally good: a corner far from the camera is hidden behind the
object, and a patch can only infer it from the 3D shape it has learnt, so its peak lies further from the true
projected corner than a near one's. PnP's least squares weighs all 8 alike, so the hidden corners pull the pose.

The noise model (:class:`service.metadata.CornerNoise`, written by ``patchpose calibrate``) is the median
error ``e_r`` of the corner at each *depth rank* ``r`` (0 = farthest from the camera, 7 = nearest), measured
on held-out renders. The estimator refines the RANSAC pose once more by weighted least squares
(:func:`service.pnp.weighted_refinement`), each corner with the error scale ``e_r`` of the rank it has under
that RANSAC pose (:func:`corner_sigmas`), i.e. weight ``1 / e_r^2``. Only the ratios of the ``e_r`` matter, so
the scale of the image (the rescaled pass's zoom) does not.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import transform
from service.metadata import CornerNoise
from service.pnp import PnPConfig, PnPResult, weighted_refinement


def depth_ranks(pts_3d: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> NDArray[np.int64]:
    """Each point's rank by camera depth ``z`` under the pose, ``(N,)``: 0 the farthest, ``N - 1`` the nearest.

    Ties keep the points' order (a stable sort), so the ranks are a permutation of ``0..N-1``.
    """
    z = transform(np.asarray(pts_3d, dtype=np.float64).reshape(-1, 3), R_m2c, t_m2c)[:, 2]
    order = np.argsort(-z, kind="stable")
    ranks = np.empty(len(z), dtype=np.int64)
    ranks[order] = np.arange(len(z))
    return ranks


def corner_sigmas(noise: CornerNoise, corners_3d: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> NDArray[np.float64]:
    """The error scale ``(8,)`` px of each corner: ``noise.median_error_px`` at its depth rank under the pose."""
    return np.asarray(noise.median_error_px, dtype=np.float64)[depth_ranks(corners_3d, R_m2c, t_m2c)]


def median_error_by_rank(errors_px: ArrayLike, ranks: ArrayLike) -> NDArray[np.float64]:
    """Median of the corner errors ``(M, N)`` px of ``M`` poses at each depth rank ``(M, N)`` -> ``(N,)``.

    ``ranks[m]`` is a permutation of ``0..N-1`` (:func:`depth_ranks` of pose ``m``); ``ValueError`` otherwise.
    """
    e = np.asarray(errors_px, dtype=np.float64)
    r = np.asarray(ranks, dtype=np.int64)
    if e.ndim != 2 or e.shape != r.shape or len(e) == 0:
        raise ValueError(f"need errors and ranks of one shape (M >= 1, N), got {e.shape} and {r.shape}")
    if not (np.sort(r, axis=1) == np.arange(e.shape[1])).all():
        raise ValueError("each row of ranks must be a permutation of 0..N-1")
    by_rank = np.take_along_axis(e, np.argsort(r, axis=1), axis=1)  # column k: the error of the rank-k corner
    return np.median(by_rank, axis=0)


def noise_weighted_pose(
    noise: CornerNoise,
    corners_3d: ArrayLike,
    corners_2d: ArrayLike,
    K: ArrayLike,
    start: PnPResult,
    config: PnPConfig,
) -> PnPResult:
    """``start`` (a RANSAC pose of the corners) refined with each corner weighted by its rank's error scale.

    Raises :class:`service.pnp.PnPError` like the solver (module docstring).
    """
    sigma = corner_sigmas(noise, corners_3d, start.R_m2c, start.t_m2c)
    return weighted_refinement(corners_3d, corners_2d, K, start, sigma, config)
