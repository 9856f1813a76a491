"""The rotation search: the angles about the camera's axes whose silhouette, drawn anew, scores best.

The angles about the camera's x and y axes through the object's origin change the silhouette's shape, not its
place; with the mesh's parts of one colour the angle about the viewing axis (which turns the parts inside the
silhouette) is searched as well. Every hypothesis draws the silhouette (and part map) anew at
``rotation_supersample`` and is scored on the domain and colours of the pose the search starts from.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.ply import TriangleMesh
from service.refinement.config import DEFAULT_REFINE, RefineConfig
from service.refinement.translation import face_labels_for
from service.refinement.window import search_window


def camera_axes_rotation(angles_deg: ArrayLike) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` by ``(a_x, a_y)`` or ``(a_x, a_y, a_z)`` degrees about the camera's axes (one
    axis-angle vector)."""
    a = np.radians(np.asarray(angles_deg, dtype=np.float64).reshape(-1))
    if len(a) not in (2, 3):
        raise ValueError(f"need 2 or 3 angles, got {len(a)}")
    R, _ = cv2.Rodrigues(np.append(a, [0.0] * (3 - len(a))))
    return np.asarray(R, dtype=np.float64)


def refine_rotation(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = DEFAULT_REFINE,
    face_labels: NDArray[np.int64] | None = None,
) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` refined on the image's colours, the translation kept: ``R(a) R_m2c`` for the angles
    ``a`` about the camera's x and y axes through the object's origin (the rotations that change the silhouette's
    shape, not its place) whose silhouette, drawn anew at ``rotation_supersample``, scores best on the pose's
    domain; a pattern search in ``rotation_steps_deg``, each angle within ``rotation_range_deg``. With
    ``config.parts`` the parts are regions too (:func:`refine_translation`) and the angle about the camera's z
    axis (the viewing direction, which turns the parts inside the silhouette) is searched as well. Raises as
    :func:`refine_translation`."""
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    win = search_window(image_rgb, mesh, K, R, t, config, face_labels_for(mesh, config, face_labels))

    def score(a: NDArray[np.float64]) -> float:
        return win.search.score_cover(*win.draw(mesh, K, camera_axes_rotation(a) @ R, t, config.rotation_supersample))

    n_axes = 3 if win.face_labels is not None else 2
    best_a = np.zeros(n_axes)
    best = score(best_a)
    limit = config.rotation_range_deg + 1e-9
    for step in config.rotation_steps_deg:
        moved = True
        while moved:
            moved = False
            for move in np.concatenate([np.eye(n_axes), -np.eye(n_axes)], axis=1).reshape(2 * n_axes, n_axes):
                a = best_a + step * move  # +x, -x, +y, -y (, +z, -z)
                if np.abs(a).max() > limit:
                    continue
                s = score(a)
                if s > best:
                    best_a, best, moved = a, s, True
    return camera_axes_rotation(best_a) @ R
