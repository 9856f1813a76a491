"""Pose error metrics: the one definition of the formulas used in evaluation and benchmarks.

Formulas follow the paper's supplementary section 1.1 and the BOP toolkit (``bop_toolkit_lib/pose_error.py``).
``Rt`` is the ground-truth pose, ``R̂t̂`` the estimate, ``M`` the model points (N, 3) in mm, model frame:

* 2D reprojection error (eq. 1):  ``mean_x || π(K, Rt·x) - π(K, R̂t̂·x) ||``  in pixels;
* ADD (eq. 2):  ``mean_x || Rt·x - R̂t̂·x ||``  in mm;
* ADI / ADD-S (eq. 3):  ``mean_{x1} min_{x2} || Rt·x1 - R̂t̂·x2 ||``  in mm (closest model point, for
  symmetric objects).

BOP 2019's MSSD, MSPD and VSD and their average recalls are in :mod:`training.bop19`.

Aggregates work on arrays of per-instance errors in which a **missing pose is ``np.inf``**, so it counts
as a failure at every threshold. Accuracy at a threshold is the fraction of errors *strictly* below it
(``2D < 5 px``, ``AD{D|I} < 10 % of the diameter``).

The area under the accuracy-threshold curve (PoseCNN / YCB-Video style, thresholds 0-10 cm) comes in two
flavours: of ADD-S for every object (:func:`auc_adds`), and of ADD(-S), ADD for a non-symmetric object and ADD-S
for a symmetric one (:func:`auc_add_adi`, the "AUC" of PoseCNN's and PVNet's YCB-Video tables). Either is
the exact integral of the step curve ``acc(τ)`` over ``[0, τ_max]`` divided by ``τ_max``, i.e.
``mean_i max(0, 1 - e_i / τ_max)``. A perfect method (all errors 0) scores 1.0, a method whose errors are all
``>= τ_max`` (or missing) scores 0.0. (The YCB-Video toolbox's ``VOCap`` integrates the same curve with a
right-endpoint rule, which exceeds this value by at most ``1 / n``.)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from service.geometry import project, transform
from training.symmetry import compose_pose

FloatArray = NDArray[np.float64]

PROJ_2D_THRESHOLD_PX = 5.0
"""The paper's 2D reprojection threshold (px)."""
ADD_THRESHOLD_DIAMETER = 0.1
"""The paper's AD{D|I} threshold, as a fraction of the object diameter."""
AUC_ADDS_MAX_MM = 100.0
"""Upper end of the ADD-S accuracy curve for the AUC (PoseCNN / YCB-Video: 10 cm)."""

PROJ_2D_CURVE_PX: FloatArray = np.linspace(0.0, 50.0, 101)
"""Thresholds (101,) of the 2D accuracy curve: 0-50 px in steps of 0.5 px."""
ADD_CURVE_DIAMETER: FloatArray = np.linspace(0.0, 0.5, 101)
"""Thresholds (101,) of the AD{D|I} accuracy curve: 0-0.5 x diameter in steps of 0.005."""
ADDS_CURVE_MM: FloatArray = np.linspace(0.0, AUC_ADDS_MAX_MM, 101)
"""Thresholds (101,) of the ADD-S accuracy curve: 0-100 mm in steps of 1 mm."""


def proj_2d_error(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike, K: ArrayLike
) -> float:
    """Mean 2D distance (px) between the model points projected with the estimated and the true pose.

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,) mm.
        R_gt, t_gt: ground-truth pose, (3, 3) and (3,) mm.
        pts: model points (N, 3) mm.
        K: intrinsics (3, 3).

    Returns:
        The error in px; ``inf`` when the estimate puts a model point at or behind the camera plane
        (such a pose has no projection and counts as a failure).

    Raises:
        ValueError: when the ground-truth pose puts a model point at or behind the camera plane.
    """
    if np.any(transform(pts, R_est, t_est)[:, 2] <= 0):
        return float("inf")
    uv_est = project(pts, K, R_est, t_est)
    uv_gt = project(pts, K, R_gt, t_gt)
    return float(np.linalg.norm(uv_est - uv_gt, axis=1).mean())


def relative_depth_error(t_est: ArrayLike, t_gt: ArrayLike) -> float:
    """``|t_est| / |t_gt| - 1``: the relative error of the object's distance from the camera (``t`` in mm).

    The bias :mod:`service.pipeline.rescale` calibrates (``service.zoom.debiased_translation`` divides
    ``t`` by one plus it).
    """
    return float(
        np.linalg.norm(np.asarray(t_est, dtype=np.float64)) / np.linalg.norm(np.asarray(t_gt, dtype=np.float64)) - 1.0
    )


def closest_symmetric_pose(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    K: ArrayLike,
    transforms: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Of the ground-truth poses equivalent under the object's symmetries, ``gt ∘ S`` for ``S`` in
    ``transforms`` (M, 4, 4) (identity included), the one closest to the estimate in 2D reprojection.

    A symmetric object's pose is only defined up to its symmetries (the network predicts a canonical
    one), so 2D, rotation and translation errors are measured against this pose.
    """
    candidates = [compose_pose(R_gt, t_gt, S) for S in np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)]
    errors = [proj_2d_error(R_est, t_est, R, t, pts, K) for R, t in candidates]
    return candidates[int(np.argmin(errors))]


def proj_2d_error_sym(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts: ArrayLike,
    K: ArrayLike,
    transforms: NDArray[np.float64],
) -> float:
    """2D reprojection error (px) against :func:`closest_symmetric_pose` (the minimum over ``gt ∘ S``)."""
    return proj_2d_error(R_est, t_est, *closest_symmetric_pose(R_est, t_est, R_gt, t_gt, pts, K, transforms), pts, K)


def add(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike) -> float:
    """ADD (mm): mean distance between corresponding model points under the two poses.

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,) mm.
        R_gt, t_gt: ground-truth pose, (3, 3) and (3,) mm.
        pts: model points (N, 3) mm.
    """
    X_est = transform(pts, R_est, t_est)
    X_gt = transform(pts, R_gt, t_gt)
    return float(np.linalg.norm(X_est - X_gt, axis=1).mean())


def adi(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike) -> float:
    """ADI / ADD-S (mm): mean distance from each true-pose model point to the closest estimated-pose point.

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,) mm.
        R_gt, t_gt: ground-truth pose, (3, 3) and (3,) mm.
        pts: model points (N, 3) mm.
    """
    X_est = transform(pts, R_est, t_est)
    X_gt = transform(pts, R_gt, t_gt)
    dists, _ = cKDTree(X_est).query(X_gt, k=1)
    return float(np.mean(dists))


def adi_or_add(
    symmetric: bool, R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike
) -> float:
    """AD{D|I} (mm): :func:`adi` for a symmetric object, :func:`add` otherwise."""
    return (adi if symmetric else add)(R_est, t_est, R_gt, t_gt, pts)


def _errors(errors: ArrayLike) -> FloatArray:
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise ValueError("no errors given: accuracy of an empty set is undefined")
    if np.any(np.isnan(e)) or np.any(e < 0):
        raise ValueError("errors must be non-negative (np.inf for a missing pose), got NaN or a negative value")
    return e


def accuracy(errors: ArrayLike, threshold: float) -> float:
    """Fraction in [0, 1] of errors (N,) strictly below ``threshold``; ``inf`` (missing pose) always fails."""
    return float(np.mean(_errors(errors) < threshold))


def accuracy_curve(errors: ArrayLike, thresholds: ArrayLike) -> FloatArray:
    """Accuracy (T,) at each of ``thresholds`` (T,): ``accuracy(errors, thresholds[j])``."""
    e = np.sort(_errors(errors))
    taus = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    return np.searchsorted(e, taus, side="left").astype(np.float64) / e.size


def auc(errors: ArrayLike, max_threshold: float) -> float:
    """Area under the accuracy-threshold curve over ``[0, max_threshold]``, normalised to [0, 1].

    Exact integral of the step curve: ``mean_i max(0, 1 - e_i / max_threshold)``; 1.0 when every error is 0.
    """
    if max_threshold <= 0:
        raise ValueError(f"max_threshold must be positive, got {max_threshold}")
    e = _errors(errors)
    return float(np.mean(np.clip(1.0 - e / max_threshold, 0.0, 1.0)))


def auc_adds(errors_mm: ArrayLike, max_threshold_mm: float = AUC_ADDS_MAX_MM) -> float:
    """PoseCNN / YCB-Video AUC of ADD-S errors (N,) mm for thresholds 0-10 cm, in [0, 1] (perfect = 1.0)."""
    return auc(errors_mm, max_threshold_mm)


def auc_add_adi(errors_mm: ArrayLike, max_threshold_mm: float = AUC_ADDS_MAX_MM) -> float:
    """PoseCNN / PVNet's YCB-Video AUC of ADD(-S) errors (N,) mm (:func:`adi_or_add`: ADI for a symmetric
    object, ADD otherwise) for thresholds 0-10 cm, in [0, 1] (perfect = 1.0)."""
    return auc(errors_mm, max_threshold_mm)


def retained(occluded_rate: float | None, unoccluded_rate: float | None) -> float | None:
    """The fraction of ``unoccluded_rate`` that ``occluded_rate`` keeps (the benchmark's "kept at 40-60 %");
    ``None`` when either rate is missing or the unoccluded rate is 0 (nothing to keep)."""
    if occluded_rate is None or unoccluded_rate is None or unoccluded_rate == 0:
        return None
    return occluded_rate / unoccluded_rate
