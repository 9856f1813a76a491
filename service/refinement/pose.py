"""A whole pose's refinement: the translation, then rounds of the rotation and the translation again."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.ply import TriangleMesh
from service.refinement.config import DEFAULT_REFINE, RefineConfig
from service.refinement.rotation import refine_rotation
from service.refinement.score import DistanceField, signed_distance
from service.refinement.translation import face_labels_for, refine_translation


def refine_pose(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = DEFAULT_REFINE,
    face_labels: NDArray[np.int64] | None = None,
    distance_field: DistanceField = signed_distance,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pose ``(R (3, 3), t (3,) mm)`` of ``image_rgb`` (H, W, 3) uint8 with intrinsics ``K`` refined: the
    translation, and with ``config.rotation`` then ``rotation_rounds`` times the rotation and the translation
    again (``face_labels``, ``distance_field``: as :func:`service.refinement.translation.refine_translation`).

    Raises :class:`service.silhouette.SilhouetteError` where the mesh cannot be drawn at the pose and
    :class:`service.refinement.config.TooSmallToRefineError` where its silhouette is too small to refine.
    """
    labels = face_labels_for(mesh, config, face_labels)
    if labels is None:  # found once: a mesh without parts is refined on its outline in every step
        config = dataclasses.replace(config, parts=False)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    t = refine_translation(image_rgb, mesh, K, R, t_m2c, config, labels, distance_field).t_m2c
    for _ in range(config.rotation_rounds if config.rotation else 0):
        R = refine_rotation(image_rgb, mesh, K, R, t, config, labels)
        t = refine_translation(image_rgb, mesh, K, R, t, config, labels, distance_field).t_m2c
    return R, t
