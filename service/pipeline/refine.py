"""The refine stage: every final pose refined on the image's colours around its silhouette (beyond the paper).

:class:`Refiner` runs :func:`service.refinement.pose.refine_pose` (the translation, then rounds of the rotation
and the translation again) with the object's mesh. Where the silhouette cannot be drawn or is too small to
refine (:class:`service.silhouette.SilhouetteError`, :class:`service.refinement.config.TooSmallToRefineError`)
the pose stands unrefined, with ``refined`` false; ``corners_2d`` and ``score`` stay the unrefined pose's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.parts import face_parts
from service.pipeline.timing import stage
from service.pipeline.types import PoseResult
from service.ply import TriangleMesh
from service.refinement.config import RefineConfig, TooSmallToRefineError
from service.refinement.pose import refine_pose
from service.refinement.score import DistanceField, signed_distance
from service.silhouette import SilhouetteError


@dataclass(frozen=True)
class Refiner:
    """The refinement of one object's poses: its ``mesh``, the ``config``, the mesh's parts (``face_labels``, found
    once per model by :meth:`of`) and the distance field the translation search warps."""

    mesh: TriangleMesh
    config: RefineConfig
    face_labels: NDArray[np.int64] | None
    distance_field: DistanceField = signed_distance

    @classmethod
    def of(cls, mesh: TriangleMesh, config: RefineConfig, distance_field: DistanceField = signed_distance) -> Refiner:
        return cls(mesh, config, face_parts(mesh) if config.parts else None, distance_field)

    def __call__(self, pose: PoseResult, image_rgb: NDArray[np.uint8], K: NDArray[np.float64]) -> PoseResult:
        """``pose`` with its rotation and translation refined on ``image_rgb`` (H, W, 3) uint8 seen with ``K``
        (``refined`` set); ``pose`` itself where its silhouette cannot be drawn or is too small."""
        with stage("refine"):
            try:
                R, t = refine_pose(
                    image_rgb, self.mesh, K, pose.R_m2c, pose.t_m2c, self.config, self.face_labels, self.distance_field
                )
            except (SilhouetteError, TooSmallToRefineError):
                return pose
        return dataclasses.replace(pose, R_m2c=R, t_m2c=t, refined=True)


def refiner_for(
    name: str, refine: bool, config: RefineConfig, mesh: TriangleMesh | None, distance_field: DistanceField
) -> Refiner | None:
    """The :class:`Refiner` of model ``name`` where ``refine`` is asked for (``ValueError`` without its ``mesh``),
    else ``None``."""
    if not refine:
        return None
    if mesh is None:
        raise ValueError(f"refining model {name!r}'s poses needs the object's mesh")
    return Refiner.of(mesh, config, distance_field)
