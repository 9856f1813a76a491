"""Camera and pose geometry: the one definition of the project's conventions.

Conventions (pinned by ``tests/service/test_geometry.py``):

* Units are millimetres; image coordinates are pixels with the origin at the centre of the
  top-left pixel, ``x`` to the right and ``y`` down.
* Camera frame is OpenCV's: ``x`` right, ``y`` down, ``z`` forward (along the optical axis).
* A pose maps model coordinates to camera coordinates: ``X_c = R_m2c @ X_m + t_m2c``
  (BOP's ``cam_R_m2c`` / ``cam_t_m2c``).
* Quaternions are scalar-first ``(w, x, y, z)``, Hamilton convention, unit norm, ``w >= 0``.
* The 8 corners of an axis-aligned 3D bounding box are ordered by the bits of their index:
  corner ``i`` takes ``x_max`` if ``i & 4`` else ``x_min``, ``y_max`` if ``i & 2`` else ``y_min``,
  ``z_max`` if ``i & 1`` else ``z_min``. Corner 0 is ``(x_min, y_min, z_min)``, corner 7 is
  ``(x_max, y_max, z_max)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

CORNER_ORDER = (
    "corner i: x=max if i&4 else min, y=max if i&2 else min, z=max if i&1 else min "
    "(model frame, mm); 0=(xmin,ymin,zmin) ... 7=(xmax,ymax,zmax)"
)
QUATERNION_ORDER = "wxyz"


def K_from_intrinsics(fx: float, fy: float, cx: float, cy: float) -> FloatArray:
    """Pinhole intrinsics matrix ``K`` (3, 3) from focal lengths and principal point in px."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def transform(pts: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> FloatArray:
    """Model points (N, 3) mm -> camera frame (N, 3) mm: ``R_m2c @ X + t_m2c``."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    return p @ R.T + t


def project(pts: ArrayLike, K: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> FloatArray:
    """Project model points (N, 3) mm to pixels (N, 2) with ``K`` and the pose (no distortion)."""
    X_c = transform(pts, R_m2c, t_m2c)
    uvw = X_c @ np.asarray(K, dtype=np.float64).reshape(3, 3).T
    z = uvw[:, 2:3]
    if np.any(z <= 0):
        raise ValueError("cannot project points at or behind the camera plane (z <= 0)")
    return uvw[:, :2] / z


def bbox_corners(min_xyz: ArrayLike, max_xyz: ArrayLike) -> FloatArray:
    """The 8 corners (8, 3) of the axis-aligned box ``[min_xyz, max_xyz]`` in the fixed order."""
    lo = np.asarray(min_xyz, dtype=np.float64).reshape(3)
    hi = np.asarray(max_xyz, dtype=np.float64).reshape(3)
    bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])[None, :]) & 1
    return np.where(bits == 1, hi[None, :], lo[None, :])


def bbox_corners_of_points(pts: ArrayLike) -> FloatArray:
    """The 8 bounding-box corners (8, 3) of model points (N, 3), in the fixed order."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    return bbox_corners(p.min(axis=0), p.max(axis=0))


def diameter(pts: ArrayLike) -> float:
    """Largest distance (mm) between two model points (BOP's ``diameter``); O(N^2) memory in chunks."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    best = 0.0
    for start in range(0, len(p), 2048):
        chunk = p[start : start + 2048]
        d2 = ((chunk[:, None, :] - p[None, :, :]) ** 2).sum(axis=-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


def R_to_quat_wxyz(R: ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) -> unit quaternion ``(w, x, y, z)`` with ``w >= 0``."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_wxyz_to_R(q: ArrayLike) -> FloatArray:
    """Quaternion ``(w, x, y, z)`` (normalised here) -> rotation matrix (3, 3)."""
    w, x, y, z = np.asarray(q, dtype=np.float64).reshape(4) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (degrees) of the relative rotation ``R_a^T R_b``."""
    Ra = np.asarray(R_a, dtype=np.float64).reshape(3, 3)
    Rb = np.asarray(R_b, dtype=np.float64).reshape(3, 3)
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def look_at_R_m2c(camera_pos_m: ArrayLike, up_m: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Rotation ``R_m2c`` of a camera at ``camera_pos_m`` (model frame) looking at the model origin.

    The camera's ``z`` axis points at the origin, ``y`` is as close to ``-up_m`` as possible
    (image "down" is model "down"). Raises ``ValueError`` when ``camera_pos_m`` is parallel to ``up_m``.
    """
    c = np.asarray(camera_pos_m, dtype=np.float64).reshape(3)
    up = np.asarray(up_m, dtype=np.float64).reshape(3)
    z = -c / np.linalg.norm(c)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera position is parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: camera axes expressed in the model frame
