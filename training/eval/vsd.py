"""VSD for ``patchpose eval``: depth renders of a dataset's object models and each frame's VSD errors.

:func:`training.bop19.vsd` compares the model rendered alone at the estimated and at the ground-truth pose
(:mod:`training.render`, headless EGL; depth in mm, camera ``z``) with the test image's depth
(``<split>/<scene>/depth/<im_id>.png`` times the frame's ``depth_scale``, :meth:`training.bop.BopDataset.depth_mm`).
A frame without a depth image has no VSD (``None``), nor has an evaluation that skips it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from training import bop19
from training.bop import BopDataset, Frame, GtInstance
from training.eval.errors import EvaluationError
from training.mesh import mesh_from_arrays
from training.render import Instance, Renderer, RenderError

VsdErrors = Callable[[NDArray[np.float64], NDArray[np.float64], GtInstance], tuple[float, ...]]
"""The VSD errors (one per :data:`training.bop19.VSD_TAUS_DIAMETER`) of a pose ``(R_m2c (3, 3), t_m2c (3,) mm)``
against a ground-truth instance of one frame."""

NO_POSE_VSD: tuple[float, ...] = (1.0,) * len(bop19.VSD_TAUS_DIAMETER)
"""The VSD errors of an instance without a pose: 1 at every tolerance, a miss at every threshold."""


def depth_path(dataset: BopDataset, frame: Frame) -> Path:
    """Where the BOP format keeps ``frame``'s depth image: ``<split>/<scene>/depth/<im_id:06d>.png``."""
    return dataset.scene_dir(frame.scene_id) / "depth" / f"{frame.im_id:06d}.png"


def has_depth(dataset: BopDataset, frame: Frame) -> bool:
    """Whether ``frame`` has a depth image."""
    return depth_path(dataset, frame).is_file()


class DepthRenderer:
    """Depth (mm) of a dataset's object models rendered alone at a pose, one EGL renderer per image size.

    The models are the dataset's ``models/obj_XXXXXX.ply`` triangles (geometry only, every vertex as written).

    Raises:
        EvaluationError: when no EGL context can be created or a model has no triangles.
    """

    def __init__(self, dataset: BopDataset) -> None:
        self.dataset = dataset
        self._renderers: dict[tuple[int, int], tuple[Renderer, dict[int, int]]] = {}

    def _mesh_handle(self, width: int, height: int, obj_id: int) -> tuple[Renderer, int]:
        if (width, height) not in self._renderers:
            try:
                self._renderers[(width, height)] = (Renderer(width, height), {})
            except RenderError as exc:
                raise EvaluationError(f"VSD needs depth renders: {exc}; evaluate with --no-vsd") from exc
        renderer, handles = self._renderers[(width, height)]
        if obj_id not in handles:
            path = self.dataset.model_path(obj_id)
            tm = trimesh.load(str(path), force="mesh", process=False)
            if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
                raise EvaluationError(f"{path}: VSD needs the model's triangles, found none")
            vertices = np.asarray(tm.vertices, dtype=np.float64)
            mesh = mesh_from_arrays(vertices, np.asarray(tm.faces), colors=np.ones_like(vertices))
            handles[obj_id] = renderer.add_mesh(mesh)
        return renderer, handles[obj_id]

    def depth_mm(
        self,
        obj_id: int,
        K: NDArray[np.float64],
        R_m2c: NDArray[np.float64],
        t_m2c: NDArray[np.float64],
        shape: tuple[int, int],
    ) -> NDArray[np.float64]:
        """The model of ``obj_id`` alone at ``(R_m2c (3, 3), t_m2c (3,) mm)`` seen by ``K`` (3, 3): depth (H, W) mm
        for ``shape`` ``(H, W)``, 0 off the model (all 0 when the model lies wholly behind the camera)."""
        height, width = shape
        renderer, handle = self._mesh_handle(width, height, obj_id)
        t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
        if t[2] + renderer.mesh_radius_mm(handle) <= 1.0:  # nothing in front of the near plane
            return np.zeros(shape)
        out = renderer.render(K, [Instance(handle, np.asarray(R_m2c, dtype=np.float64), t)], with_rgb=False)
        return out.depth_mm.astype(np.float64)

    def frame_errors(self, frame: Frame, obj_id: int, diameter_mm: float) -> VsdErrors | None:
        """The VSD errors of poses of ``obj_id`` in ``frame`` (its depth read once, at the first call); ``None``
        when the frame has no depth image."""
        if not has_depth(self.dataset, frame):
            return None
        depth: list[NDArray[np.float64]] = []

        def errors(R_m2c: NDArray[np.float64], t_m2c: NDArray[np.float64], inst: GtInstance) -> tuple[float, ...]:
            if not depth:
                depth.append(self.dataset.depth_mm(frame))
            test = depth[0]
            shape = (int(test.shape[0]), int(test.shape[1]))
            est = self.depth_mm(obj_id, frame.K, R_m2c, t_m2c, shape)
            gt = self.depth_mm(obj_id, frame.K, inst.R_m2c, inst.t_m2c, shape)
            return tuple(float(e) for e in bop19.vsd(test, est, gt, frame.K, diameter_mm))

        return errors

    def release(self) -> None:
        """Free the renderers (their GL contexts)."""
        for renderer, _ in self._renderers.values():
            renderer.release()
        self._renderers.clear()
