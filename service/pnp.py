"""Pose from 2D-3D corner correspondences: ``cv2.solvePnPRansac`` then Levenberg-Marquardt refinement.

RANSAC (EPnP on minimal subsets of 5, OpenCV's kernel for more than 4 points) rejects grossly wrong
corners; the pose is then re-estimated on the inliers and refined with ``cv2.solvePnPRefineLM``.
Every OpenCV success flag is checked and failures raise a subclass of :class:`PnPError`:

* :class:`NoSolutionError`: RANSAC reports no pose (or no inlier set);
* :class:`TooFewInliersError`: fewer inliers than ``PnPConfig.min_inliers``;
* :class:`InvalidPoseError`: a non-finite pose, or a box corner at or behind the camera plane
  (``z <= PnPConfig.min_depth_mm``);
* :class:`NonFiniteInputError`: non-finite 2D or 3D points.

No lens distortion (the project's camera model is a pinhole ``K``). The input checks
(:func:`checked_correspondences`) and the checks and refinement of a RANSAC output
(:func:`refined_ransac_pose`) are shared with solvers of other correspondence sets
(``training.research.hypotheses``). :func:`weighted_refinement` refines a pose by weighted least squares, for points
whose noise differs (:mod:`service.corner_noise`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project, transform

WEIGHTED_ITERATIONS = 20
"""Levenberg-Marquardt iterations of :func:`weighted_refinement` at most."""

LM_TRIES = 8
"""Damping increases (x10 each) tried per iteration before :func:`weighted_refinement` stops."""


class PnPError(RuntimeError):
    """The correspondences do not yield a usable pose."""


class NoSolutionError(PnPError):
    """RANSAC found no pose."""


class TooFewInliersError(PnPError):
    """RANSAC's consensus set is smaller than required."""


class InvalidPoseError(PnPError):
    """The pose is non-finite or puts the object at or behind the camera."""


class NonFiniteInputError(PnPError):
    """The 2D or 3D points contain NaN or infinity."""


@dataclass(frozen=True)
class PnPConfig:
    """RANSAC and validity settings.

    Attributes:
        reprojection_error_px: RANSAC inlier threshold in pixels (OpenCV's default 8).
        confidence: RANSAC confidence.
        iterations: maximum RANSAC iterations.
        min_inliers: fewest inliers accepted (of the 8 corners).
        min_depth_mm: every box corner must lie further than this in front of the camera.
        min_extent_px: the inliers' image points must spread over more than this (the larger side of their
            bounding box): points (nearly) at one pixel are "solved" by any pose that puts the object far enough
            away, which is no answer.
    """

    reprojection_error_px: float = 8.0
    confidence: float = 0.999
    iterations: int = 200
    min_inliers: int = 5
    min_depth_mm: float = 1.0
    min_extent_px: float = 2.0


@dataclass(frozen=True)
class PnPResult:
    """A pose from PnP.

    Attributes:
        R_m2c: ``(3, 3)`` rotation model -> camera.
        t_m2c: ``(3,)`` translation, mm.
        inliers: ``(N,)`` bool, the RANSAC consensus set used for refinement.
        reprojection_error_px: mean reprojection error over the inliers after refinement, px.
    """

    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    reprojection_error_px: float


def solve_pnp(
    pts_3d: ArrayLike, pts_2d: ArrayLike, K: ArrayLike, config: PnPConfig = PnPConfig(), seed: int = 0
) -> PnPResult:
    """Pose from model points ``(N, 3)`` mm and their image points ``(N, 2)`` px with intrinsics ``K`` (3, 3).

    ``seed`` seeds OpenCV's RNG, which drives RANSAC's sampling, so a call is reproducible.
    Raises a :class:`PnPError` subclass on failure (see the module docstring); ``ValueError`` on bad shapes.
    """
    obj, img, Km = checked_correspondences(pts_3d, pts_2d, K, config)
    return ransac_pose(obj, img, Km, config, cv2.SOLVEPNP_ITERATIVE, seed)


def ransac_pose(
    obj: NDArray[np.float64],
    img: NDArray[np.float64],
    K: NDArray[np.float64],
    config: PnPConfig,
    flags: int,
    seed: int,
    point_ids: NDArray[np.int64] | None = None,
) -> PnPResult:
    """``cv2.solvePnPRansac`` (minimal solver ``flags``, OpenCV's RNG seeded with ``seed``) on checked
    correspondences (:func:`checked_correspondences`), then :func:`refined_ransac_pose`."""
    cv2.setRNGSeed(seed)
    ransac = cv2.solvePnPRansac(
        obj,
        img,
        K,
        None,
        iterationsCount=config.iterations,
        reprojectionError=config.reprojection_error_px,
        confidence=config.confidence,
        flags=flags,
    )
    return refined_ransac_pose(obj, img, K, ransac, config, point_ids)


def checked_correspondences(
    pts_3d: ArrayLike, pts_2d: ArrayLike, K: ArrayLike, config: PnPConfig
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`solve_pnp`'s input checks: contiguous float64 ``(N, 3)``, ``(N, 2)`` points and ``K`` ``(3, 3)``.

    ``ValueError`` on mismatched counts; :class:`TooFewInliersError` for fewer than
    ``max(config.min_inliers, 4)`` correspondences; :class:`NonFiniteInputError` on NaN or infinity.
    """
    obj = np.ascontiguousarray(np.asarray(pts_3d, dtype=np.float64).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(pts_2d, dtype=np.float64).reshape(-1, 2))
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if len(obj) != len(img):
        raise ValueError(f"{len(obj)} 3D points but {len(img)} 2D points")
    if len(obj) < max(config.min_inliers, 4):
        raise TooFewInliersError(f"{len(obj)} correspondences, at least {max(config.min_inliers, 4)} needed")
    if not (np.isfinite(obj).all() and np.isfinite(img).all() and np.isfinite(Km).all()):
        raise NonFiniteInputError("non-finite points or intrinsics")
    return obj, img, Km


def refined_ransac_pose(
    obj: NDArray[np.float64],
    img: NDArray[np.float64],
    K: NDArray[np.float64],
    ransac: Sequence[Any],
    config: PnPConfig,
    point_ids: NDArray[np.int64] | None = None,
) -> PnPResult:
    """:func:`solve_pnp`'s checks and refinement of a ``cv2.solvePnPRansac`` output ``(ok, rvec, tvec, inliers)``.

    Checks OpenCV's success flag and outputs (:class:`NoSolutionError`), the consensus size
    (:class:`TooFewInliersError`: fewer than ``config.min_inliers`` inliers, or, with ``point_ids`` ``(N,)``,
    inliers covering fewer distinct model points, for correspondence sets with several image points per
    model point), the inliers' image spread (:class:`InvalidPoseError` within ``config.min_extent_px``),
    refines with ``cv2.solvePnPRefineLM`` on the inliers and validates the pose
    (:class:`InvalidPoseError`: non-finite, or a point of ``obj`` at depth ``<= config.min_depth_mm``).
    """
    ok, rvec, tvec, inl = ransac
    if not ok or inl is None or rvec is None or tvec is None:
        raise NoSolutionError("solvePnPRansac found no pose")
    idx = np.asarray(inl, dtype=np.int64).reshape(-1)
    if len(idx) < config.min_inliers:
        raise TooFewInliersError(f"{len(idx)} inliers of {len(obj)}, at least {config.min_inliers} needed")
    if point_ids is not None and len(covered := np.unique(point_ids[idx])) < config.min_inliers:
        raise TooFewInliersError(
            f"the {len(idx)} inliers cover {len(covered)} distinct model points, at least {config.min_inliers} needed"
        )
    extent = float(np.ptp(img[idx], axis=0).max())
    if extent <= config.min_extent_px:
        raise InvalidPoseError(f"the inliers' image points spread over {extent:.2f} px only: a degenerate set")
    rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], K, None, rvec, tvec)
    mask = np.zeros(len(obj), dtype=bool)
    mask[idx] = True
    return validated_pose(obj, img, K, rvec, tvec, mask, config)


def validated_pose(
    obj: NDArray[np.float64],
    img: NDArray[np.float64],
    K: NDArray[np.float64],
    rvec: ArrayLike,
    tvec: ArrayLike,
    inliers: NDArray[np.bool_],
    config: PnPConfig,
) -> PnPResult:
    """The refined pose ``(rvec, tvec)`` of ``obj`` as a :class:`PnPResult`, after the validity checks.

    :class:`InvalidPoseError` for a non-finite pose or a point of ``obj`` at depth ``<= config.min_depth_mm``;
    the reprojection error is the mean over the ``inliers`` ``(N,)`` bool.
    """
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    if not (np.isfinite(r).all() and np.isfinite(t).all()):
        raise InvalidPoseError("refinement produced a non-finite pose")
    R = np.asarray(cv2.Rodrigues(r)[0], dtype=np.float64)
    depth = transform(obj, R, t)[:, 2]
    if np.any(depth <= config.min_depth_mm):
        raise InvalidPoseError(f"pose puts points at depth {depth.min():.1f} mm (<= {config.min_depth_mm} mm)")
    err = np.linalg.norm(project(obj[inliers], K, R, t) - img[inliers], axis=1)
    return PnPResult(R_m2c=R, t_m2c=t, inliers=inliers.copy(), reprojection_error_px=float(err.mean()))


def weighted_refinement(
    obj: ArrayLike,
    img: ArrayLike,
    K: ArrayLike,
    start: PnPResult,
    sigma_px: ArrayLike,
    config: PnPConfig = PnPConfig(),
    iterations: int = WEIGHTED_ITERATIONS,
) -> PnPResult:
    """``start`` refined on its inliers by weighted least squares: minimises ``sum_i |x_i(R, t) - img_i|^2 / s_i^2``.

    Levenberg-Marquardt on the 6 pose parameters (Rodrigues vector, translation) with OpenCV's projection
    Jacobian (``cv2.projectPoints``); a step is taken only where it lowers the cost, so the result is never worse
    than ``start`` by that cost. ``sigma_px`` ``(N,)``: each point's error scale (only the ratios matter; the
    points' isotropic 2D noise). The result is validated like :func:`solve_pnp`'s (:func:`validated_pose`).
    """
    o, x, Km = checked_correspondences(obj, img, K, config)
    s = np.asarray(sigma_px, dtype=np.float64).reshape(-1)
    if s.shape != (len(o),) or not (np.isfinite(s).all() and (s > 0).all()):
        raise ValueError(f"sigma_px must be {len(o)} positive finite values, got {s}")
    keep = start.inliers
    o_in, x_in = o[keep], x[keep]
    w = np.repeat(1.0 / s[keep], 2)  # the rows of a projection Jacobian are x0, y0, x1, y1, ...

    def residuals(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        proj, jac = cv2.projectPoints(o_in, p[:3], p[3:], Km, None)
        return (proj.reshape(-1) - x_in.reshape(-1)) * w, jac[:, :6] * w[:, None]

    p = np.concatenate([cv2.Rodrigues(start.R_m2c)[0].reshape(3), start.t_m2c])
    r, J = residuals(p)
    cost, damping = float(r @ r), 1e-3
    for _ in range(iterations):
        H, g = J.T @ J, J.T @ r
        for _ in range(LM_TRIES):
            step = np.linalg.solve(H + damping * np.diag(np.diag(H)) + 1e-12 * np.eye(6), -g)
            r_new, J_new = residuals(p + step)
            if (cost_new := float(r_new @ r_new)) < cost:
                p, r, J, cost, damping = p + step, r_new, J_new, cost_new, damping / 3.0
                break
            damping *= 10.0
        else:
            break  # no step lowers the cost: converged
    return validated_pose(o, x, Km, p[:3], p[3:], keep, config)
