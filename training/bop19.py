"""The BOP 2019 pose errors and their average recalls: the BOP leaderboard's AR.

Reimplemented from the definitions of the BOP toolkit (``bop_toolkit_lib/pose_error.py``: ``vsd``, ``mssd``,
``mspd``; ``bop_toolkit_lib/visibility.py``: the ``bop19`` visibility masks; ``bop_toolkit_lib/misc.py``:
``get_symmetry_transformations``, ``depth_im_to_dist_im_fast``; ``scripts/eval_bop19_pose.py``: the thresholds;
``scripts/eval_calc_scores.py`` and ``bop_toolkit_lib/pose_matching.py``: the normalisations and "correct" as
``error < threshold``). ``R̂t̂`` is the estimate, ``Rt`` the ground truth, ``M`` the model points (N, 3) mm (every
vertex of the model), ``S`` the object's symmetry transforms (:func:`symmetry_transforms`):

* MSSD:  ``min_S max_x || R̂t̂·x - (Rt∘S)·x ||``  in mm; correct below ``k × diameter`` for ``k`` in
  :data:`MSSD_THRESHOLDS_DIAMETER`;
* MSPD:  ``min_S max_x || π(K, R̂t̂·x) - π(K, (Rt∘S)·x) ||``  in px; correct below ``k × width / 640`` for ``k``
  in :data:`MSPD_THRESHOLDS_PX` (the toolkit multiplies the error by ``640 / width``, the same test);
* VSD (:func:`vsd`): the fraction of the union of the object's visible surfaces under the two poses where they do
  not match, from depth renders of the model at ``R̂t̂`` and ``Rt`` against the test image's depth; one error per
  misalignment tolerance ``τ`` of :data:`VSD_TAUS_DIAMETER` (fractions of the diameter: the
  ``vsd_normalized_by_diameter`` variant), visibility tolerance :data:`VSD_DELTA_MM`; correct below each ``θ`` of
  :data:`VSD_THETAS`.

The average recall of an error is the mean, over its thresholds (for VSD over every ``(τ, θ)`` pair), of the
fraction of instances whose error is below the threshold; AR is the mean of ``AR_VSD``, ``AR_MSSD`` and
``AR_MSPD``. A missing pose is an error of ``inf`` (VSD: 1 for every ``τ``), a miss at every threshold.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from training.bop import ObjectInfo
from training.symmetry import axis_angle_R

FloatArray = NDArray[np.float64]

MAX_SYM_DISC_STEP = 0.01
"""``eval_bop19_pose.py``'s ``max_sym_disc_step``: a continuous symmetry is sampled at ``ceil(π / 0.01)`` angles."""
MSSD_THRESHOLDS_DIAMETER: FloatArray = np.arange(0.05, 0.51, 0.05)
"""MSSD's thresholds (10,) as fractions of the diameter: 0.05-0.5 in steps of 0.05."""
MSPD_THRESHOLDS_PX: FloatArray = np.arange(5, 51, 5).astype(np.float64)
"""MSPD's thresholds (10,) px at an image width of :data:`MSPD_REFERENCE_WIDTH_PX`: 5-50 px in steps of 5."""
MSPD_REFERENCE_WIDTH_PX = 640.0
"""The image width at which MSPD's thresholds hold; they scale by ``width / 640``."""
VSD_DELTA_MM = 15.0
"""VSD's tolerance of the visibility test (mm), BOP's for every dataset but ITODD (5 mm)."""
VSD_TAUS_DIAMETER: FloatArray = np.arange(0.05, 0.51, 0.05)
"""VSD's misalignment tolerances (10,) as fractions of the diameter: 0.05-0.5 in steps of 0.05."""
VSD_THETAS: FloatArray = np.arange(0.05, 0.51, 0.05)
"""VSD's correctness thresholds (10,): 0.05-0.5 in steps of 0.05."""
SYMMETRY_CHUNK_POINTS = 2_000_000
"""At most this many transformed points (symmetries x model points) are held at once by MSSD and MSPD."""


def symmetry_transforms(info: ObjectInfo, max_sym_disc_step: float = MAX_SYM_DISC_STEP) -> FloatArray:
    """The object's symmetry transforms (M, 4, 4) (model -> model, mm) as the BOP toolkit discretises them.

    The discrete ones are the identity and each of ``symmetries_discrete`` as listed (no group closure); each
    continuous symmetry (axis through offset) gives the rotations by ``i × 2π / n``, ``i = 0 .. n-1``,
    ``n = ceil(π / max_sym_disc_step)``; with continuous symmetries the result is every continuous rotation
    composed after every discrete transform (``C ∘ D``), without them the discrete transforms alone.
    """
    discrete = [np.eye(4)] + [np.asarray(S, dtype=np.float64).reshape(4, 4) for S in info.symmetries_discrete]
    continuous = []
    steps = math.ceil(math.pi / max_sym_disc_step)
    for sym in info.symmetries_continuous:
        offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3)
        for i in range(steps):
            T = np.eye(4)
            T[:3, :3] = axis_angle_R(sym["axis"], i * 2.0 * math.pi / steps)
            T[:3, 3] = offset - T[:3, :3] @ offset
            continuous.append(T)
    if not continuous:
        return np.stack(discrete)
    return np.stack([C @ D for D in discrete for C in continuous])


def _symmetric_gt_points(R_gt: ArrayLike, t_gt: ArrayLike, pts: FloatArray, syms: FloatArray) -> FloatArray:
    """``(Rt∘S)·x`` (M, N, 3) mm for every symmetry ``S`` of ``syms`` (M, 4, 4) and model point ``x`` of ``pts``."""
    R = np.asarray(R_gt, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t_gt, dtype=np.float64).reshape(3)
    R_sym = np.matmul(R[None], syms[:, :3, :3])
    t_sym = syms[:, :3, 3] @ R.T + t
    return np.matmul(pts[None], R_sym.transpose(0, 2, 1)) + t_sym[:, None, :]


def _chunks(syms: FloatArray, n_points: int) -> list[FloatArray]:
    step = max(1, SYMMETRY_CHUNK_POINTS // max(1, n_points))
    return [syms[i : i + step] for i in range(0, len(syms), step)]


def _check(pts: ArrayLike, syms: ArrayLike) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(syms, dtype=np.float64).reshape(-1, 4, 4)
    if len(p) == 0 or len(s) == 0:
        raise ValueError("MSSD and MSPD need model points and at least one symmetry transform (the identity)")
    return p, s


def mssd(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike, syms: ArrayLike
) -> float:
    """Maximum symmetry-aware surface distance (mm): ``min_S max_x || R̂t̂·x - (Rt∘S)·x ||``.

    Args:
        R_est, t_est: estimated pose, (3, 3) and (3,) mm.
        R_gt, t_gt: ground-truth pose, (3, 3) and (3,) mm.
        pts: model points (N, 3) mm.
        syms: symmetry transforms (M, 4, 4), identity included (:func:`symmetry_transforms`).
    """
    p, s = _check(pts, syms)
    X_est = p @ np.asarray(R_est, dtype=np.float64).reshape(3, 3).T + np.asarray(t_est, dtype=np.float64).reshape(3)
    best = np.inf
    for chunk in _chunks(s, len(p)):
        diff = _symmetric_gt_points(R_gt, t_gt, p, chunk) - X_est[None]
        best = min(best, float(np.einsum("mni,mni->mn", diff, diff).max(axis=1).min()))
    return math.sqrt(best)


def _project(X_c: FloatArray, K: FloatArray) -> FloatArray:
    """Pixels (..., 2) of camera points (..., 3) mm in front of the camera, for intrinsics ``K`` (3, 3)."""
    xy = X_c[..., :2] / X_c[..., 2:3]
    return xy @ K[:2, :2].T + K[:2, 2]


def mspd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    K: ArrayLike,
    pts: ArrayLike,
    syms: ArrayLike,
) -> float:
    """Maximum symmetry-aware projection distance (px): ``min_S max_x || π(K, R̂t̂·x) - π(K, (Rt∘S)·x) ||``.

    Args: as :func:`mssd`, and ``K`` (3, 3) the intrinsics.

    Returns:
        The error in px at the image's own size (the thresholds scale with its width, :func:`recall_mspd`);
        ``inf`` when the estimate puts a model point at or behind the camera plane (such a pose has no
        projection: a miss; the toolkit divides by the negative depth instead).

    Raises:
        ValueError: when the ground-truth pose puts a model point at or behind the camera plane.
    """
    p, s = _check(pts, syms)
    Kf = np.asarray(K, dtype=np.float64).reshape(3, 3)
    X_est = p @ np.asarray(R_est, dtype=np.float64).reshape(3, 3).T + np.asarray(t_est, dtype=np.float64).reshape(3)
    if np.any(X_est[:, 2] <= 0):
        return float("inf")
    uv_est = _project(X_est, Kf)
    best = np.inf
    for chunk in _chunks(s, len(p)):
        X_gt = _symmetric_gt_points(R_gt, t_gt, p, chunk)
        if np.any(X_gt[..., 2] <= 0):
            raise ValueError("the ground-truth pose puts a model point at or behind the camera plane")
        diff = _project(X_gt, Kf) - uv_est[None]
        best = min(best, float(np.einsum("mni,mni->mn", diff, diff).max(axis=1).min()))
    return math.sqrt(best)


def distance_image(depth_mm: ArrayLike, K: ArrayLike) -> FloatArray:
    """The distance (H, W) mm from the camera centre of the 3D point behind each pixel of ``depth_mm`` (H, W)
    (camera ``z`` in mm, 0 where unknown), with pixel ``(u, v)`` at ``K⁻¹ (u, v, 1)``; 0 where the depth is 0."""
    d = np.asarray(depth_mm, dtype=np.float64)
    Kf = np.asarray(K, dtype=np.float64).reshape(3, 3)
    h, w = d.shape
    x = (np.arange(w, dtype=np.float64) - Kf[0, 2]) / Kf[0, 0]
    y = (np.arange(h, dtype=np.float64) - Kf[1, 2]) / Kf[1, 1]
    return d * np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


def visible_mask(dist_test: FloatArray, dist_model: FloatArray, delta_mm: float) -> NDArray[np.bool_]:
    """The ``bop19`` visibility mask (H, W) of a rendered model: where it has a surface (``dist_model > 0``) not
    behind the test surface by more than ``delta_mm`` (``dist_model - dist_test <= delta``), or where the test
    image has no depth (``dist_test == 0``: the object counts as visible there)."""
    diff = dist_model.astype(np.float32) - dist_test.astype(np.float32)
    return ((diff <= delta_mm) | (dist_test == 0)) & (dist_model > 0)


def vsd(
    depth_test_mm: ArrayLike,
    depth_est_mm: ArrayLike,
    depth_gt_mm: ArrayLike,
    K: ArrayLike,
    diameter_mm: float,
    taus_diameter: ArrayLike = VSD_TAUS_DIAMETER,
    delta_mm: float = VSD_DELTA_MM,
) -> FloatArray:
    """Visible surface discrepancy (T,), one per misalignment tolerance, each in [0, 1] (the ``step`` cost).

    Args:
        depth_test_mm: the test image's depth (H, W) mm, 0 where unknown.
        depth_est_mm, depth_gt_mm: the model rendered alone at the estimated and the ground-truth pose (H, W) mm,
            0 off the model.
        K: intrinsics (3, 3) of all three.
        diameter_mm: the object's diameter; the surfaces' distances are compared in fractions of it.
        taus_diameter: misalignment tolerances (T,) as fractions of the diameter.
        delta_mm: tolerance of the visibility test.

    With distance images ``D`` (:func:`distance_image`), ``V_gt`` the visible mask of the ground truth and
    ``V_est`` the estimate's visible mask united with ``V_gt ∧ (D_est > 0)`` (:func:`visible_mask`), the error
    at ``τ`` is ``(#{p ∈ V_gt ∩ V_est : |D_gt - D_est| / diameter >= τ} + #(V_gt ∪ V_est \\ V_gt ∩ V_est)) /
    #(V_gt ∪ V_est)``, and 1 when the union is empty.
    """
    taus = np.asarray(taus_diameter, dtype=np.float64).reshape(-1)
    shapes = {np.shape(depth_test_mm), np.shape(depth_est_mm), np.shape(depth_gt_mm)}
    if len(shapes) != 1:
        raise ValueError(f"the three depth images must have one shape, got {sorted(shapes)}")
    d_test = distance_image(depth_test_mm, K)
    d_est = distance_image(depth_est_mm, K)
    d_gt = distance_image(depth_gt_mm, K)
    v_gt = visible_mask(d_test, d_gt, delta_mm)
    v_est = visible_mask(d_test, d_est, delta_mm) | (v_gt & (d_est > 0))
    inter = v_gt & v_est
    union = int(np.count_nonzero(v_gt | v_est))
    if union == 0:
        return np.ones(len(taus))
    outside = union - int(np.count_nonzero(inter))
    dists = np.abs(d_gt[inter] - d_est[inter]) / diameter_mm
    return np.array([(np.count_nonzero(dists >= tau) + outside) / union for tau in taus])


def recall(errors: ArrayLike, thresholds: ArrayLike) -> FloatArray:
    """Recall (T,) at each of ``thresholds`` (T,): the fraction of ``errors`` (N,) strictly below it
    (``inf`` for a missing pose). Raises ValueError on an empty or NaN error set."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0 or np.any(np.isnan(e)):
        raise ValueError("recall needs at least one error and no NaN")
    th = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    return (e[:, None] < th[None, :]).mean(axis=0)


def recall_mssd(mssd_mm: ArrayLike, diameters_mm: ArrayLike) -> FloatArray:
    """MSSD recall (10,) at :data:`MSSD_THRESHOLDS_DIAMETER` of errors (N,) mm of objects of ``diameters_mm`` (N,)."""
    e = np.asarray(mssd_mm, dtype=np.float64) / np.asarray(diameters_mm, dtype=np.float64)
    return recall(e, MSSD_THRESHOLDS_DIAMETER)


def recall_mspd(mspd_px: ArrayLike, widths_px: ArrayLike) -> FloatArray:
    """MSPD recall (10,) at :data:`MSPD_THRESHOLDS_PX` of errors (N,) px in images of ``widths_px`` (N,)."""
    e = np.asarray(mspd_px, dtype=np.float64) * MSPD_REFERENCE_WIDTH_PX / np.asarray(widths_px, dtype=np.float64)
    return recall(e, MSPD_THRESHOLDS_PX)


def recall_vsd(vsd_errors: ArrayLike) -> FloatArray:
    """VSD recall (T, 10): per tolerance ``τ`` (rows of :data:`VSD_TAUS_DIAMETER`) and threshold ``θ`` (columns,
    :data:`VSD_THETAS`), the fraction of the errors (N, T) whose ``τ`` column is below ``θ``."""
    e = np.asarray(vsd_errors, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] == 0:
        raise ValueError(f"VSD errors must be (N, T) with N >= 1, got shape {e.shape}")
    return np.stack([recall(e[:, j], VSD_THETAS) for j in range(e.shape[1])])


def average_recall(recalls: ArrayLike) -> float:
    """The mean of a recall array (over all its thresholds, for VSD every ``(τ, θ)`` pair)."""
    return float(np.mean(np.asarray(recalls, dtype=np.float64)))


def ar(ar_vsd: float | None, ar_mssd: float | None, ar_mspd: float | None) -> float | None:
    """BOP 2019's AR: the mean of the three average recalls; ``None`` when one of them is unknown."""
    if ar_vsd is None or ar_mssd is None or ar_mspd is None:
        return None
    return (ar_vsd + ar_mssd + ar_mspd) / 3.0
