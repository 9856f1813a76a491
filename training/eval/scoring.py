"""Errors of one pose against one ground-truth instance, and the matching of a frame's poses to its instances.

Errors come from :mod:`training.metrics` and :mod:`training.bop19` with the model points of the dataset's
``models/obj_XXXXXX.ply`` (not the ONNX metadata; every vertex unless sampled, :func:`model_points`) and the
dataset's diameter; the 3D metric is ADI for a model whose metadata ``symmetry`` is not ``"none"``, ADD otherwise.
The BOP 2019 errors (MSSD, MSPD, VSD) use the symmetries of the dataset's ``models_info`` as the BOP toolkit
discretises them (:func:`bop_symmetries`), whatever the model's metadata says.

Unit of evaluation: one ground-truth instance. The poses of one estimator call are matched to the instances
greedily, best score first, each to the free instance with the smallest AD{D|I} error (:func:`match_poses`);
an instance left without a pose is a failure (infinite error) at every threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from service.corner_noise import depth_ranks
from service.geometry import project, rotation_angle_deg
from service.pipeline.timing import Timings
from service.pipeline.types import PoseResult, Region
from training import bop19, metrics
from training.bop import BopDataset, Frame, GtInstance
from training.eval.errors import EvaluationError
from training.eval.estimators import EvalModel
from training.eval.vsd import NO_POSE_VSD, VsdErrors
from training.symmetry import object_symmetry

IDENTITY = np.eye(4)[None]
"""The symmetry group of an object without symmetries: (1, 4, 4)."""
SYMMETRY_STEPS = 360
"""Angles (1 degree apart) that sample a continuous symmetry for the symmetric 2D error."""


@dataclass(frozen=True)
class InstanceResult:
    """The outcome for one ground-truth instance; errors are ``inf`` when it received no pose."""

    model: str
    scene_id: int
    im_id: int
    obj_id: int
    visib_fract: float
    diameter_mm: float
    symmetric: bool
    pose: PoseResult | None
    detected: bool
    proj_2d_px: float
    add_mm: float
    adi_mm: float
    rot_deg: float
    trans_mm: float
    time_s: float | None
    """Wall time of the estimator call that produced the pose; ``None`` when no call was made."""
    timings: Timings | None
    mssd_mm: float = float("inf")
    """BOP 2019's MSSD (mm, :func:`training.bop19.mssd`)."""
    mspd_px: float = float("inf")
    """BOP 2019's MSPD (px at the image's size, :func:`training.bop19.mspd`)."""
    image_width_px: int = 640
    """The frame's width: MSPD's thresholds scale by ``width / 640``."""
    vsd: tuple[float, ...] | None = None
    """BOP 2019's VSD errors, one per tolerance of :data:`training.bop19.VSD_TAUS_DIAMETER` (all 1 without a
    pose); ``None`` when not computed (the frame has no depth, or the evaluation skips VSD)."""

    @property
    def add_or_adi_mm(self) -> float:
        """The object's 3D error: ADI when symmetric, ADD otherwise (mm)."""
        return self.adi_mm if self.symmetric else self.add_mm


def model_points(ply_path: Path, max_points: int | None = None) -> NDArray[np.float64]:
    """Vertices (N, 3) mm of a mesh file, every one as written (the BOP toolkit's model points), or with
    ``max_points`` a deterministic sample (seed 0, file order) of ``N = min(max_points, vertices)`` of them.

    Raises:
        EvaluationError: not a mesh or point cloud, or no vertices.
        ValueError: ``max_points < 1``.
    """
    if max_points is not None and max_points < 1:
        raise ValueError(f"max_points must be >= 1 (or None: every vertex), got {max_points}")
    mesh = trimesh.load(str(ply_path), force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh | trimesh.PointCloud):
        raise EvaluationError(f"{ply_path}: not a mesh or point cloud ({type(mesh).__name__})")
    pts = np.asarray(mesh.vertices, dtype=np.float64)
    if len(pts) == 0:
        raise EvaluationError(f"{ply_path}: the mesh has no vertices")
    if max_points is not None and len(pts) > max_points:
        idx = np.sort(np.random.default_rng(0).choice(len(pts), size=max_points, replace=False))
        pts = pts[idx]
    return pts


def symmetry_transforms(dataset: BopDataset, obj_id: int) -> NDArray[np.float64]:
    """The object's symmetry transforms from its ``models_info`` (continuous ones at :data:`SYMMETRY_STEPS`)."""
    return object_symmetry(dataset.models_info[obj_id]).transforms(num_continuous=SYMMETRY_STEPS)


def bop_symmetries(dataset: BopDataset, obj_id: int) -> NDArray[np.float64]:
    """The object's symmetry transforms (M, 4, 4) from its ``models_info`` as the BOP toolkit discretises them
    (:func:`training.bop19.symmetry_transforms`): what MSSD and MSPD are minimised over."""
    return bop19.symmetry_transforms(dataset.models_info[obj_id])


@dataclass(frozen=True)
class Bop19Frame:
    """What the BOP 2019 errors of one frame's instances need beyond the pose and the instance.

    Attributes:
        symmetries: the object's symmetry transforms (M, 4, 4), identity included (:func:`bop_symmetries`).
        image_width_px: the frame's width (MSPD's thresholds scale by ``width / 640``).
        vsd: the frame's VSD errors of a pose against an instance
            (:meth:`training.eval.vsd.DepthRenderer.frame_errors`); ``None`` when not computed (no depth image, or
            VSD skipped).
    """

    symmetries: NDArray[np.float64] = field(default_factory=lambda: IDENTITY.copy())
    image_width_px: int = 640
    vsd: VsdErrors | None = None


def is_visible(inst: GtInstance) -> bool:
    """Whether the instance has visible pixels (a non-empty ``bbox_visib``)."""
    return inst.bbox_visib[2] > 0 and inst.bbox_visib[3] > 0


def gt_region(inst: GtInstance, side_px: int) -> Region:
    """The square region of side ``side_px`` centred on the instance's (non-empty) visible bounding box."""
    if not is_visible(inst):
        raise ValueError("an instance without visible pixels has no ground-truth region")
    x, y, w, h = inst.bbox_visib
    return Region(x=round(x + w / 2 - side_px / 2), y=round(y + h / 2 - side_px / 2), w=side_px, h=side_px)


def region_contains_object(region: Region, inst: GtInstance) -> bool:
    """Whether the centre of the instance's visible bounding box lies inside ``region`` (never when invisible)."""
    if not is_visible(inst):
        return False
    x, y, w, h = inst.bbox_visib
    cx, cy = x + w / 2, y + h / 2
    return region.x <= cx < region.x + region.w and region.y <= cy < region.y + region.h


@dataclass(frozen=True)
class CornerMatch:
    """A pose's 8 corner points against the instance's ground truth (:func:`corner_match`).

    ``R_gt``, ``t_gt``: the ground-truth pose equivalent under the object's symmetries closest to the estimate
    (the one its 2D error is measured against, :func:`training.metrics.closest_symmetric_pose`); ``gt_2d``
    ``(8, 2)``: the corners projected under it; ``error_px``
    ``(8,)``: each corner point's distance from its projection under that pose; ``ranks`` ``(8,)``: the corners'
    depth ranks under it (:func:`service.corner_noise.depth_ranks`).
    """

    R_gt: NDArray[np.float64]
    t_gt: NDArray[np.float64]
    gt_2d: NDArray[np.float64]
    error_px: NDArray[np.float64]
    ranks: NDArray[np.int64]


def corner_match(
    pose: PoseResult,
    inst: GtInstance,
    corners_3d: NDArray[np.float64],
    pts: NDArray[np.float64],
    K: NDArray[np.float64],
    symmetries: NDArray[np.float64],
) -> CornerMatch:
    """:class:`CornerMatch` of ``pose`` (its ``corners_2d``) and ``inst`` (model points ``pts`` pick the symmetry)."""
    R_gt, t_gt = metrics.closest_symmetric_pose(pose.R_m2c, pose.t_m2c, inst.R_m2c, inst.t_m2c, pts, K, symmetries)
    gt_2d = project(corners_3d, K, R_gt, t_gt)
    error_px = np.linalg.norm(pose.corners_2d - gt_2d, axis=1)
    return CornerMatch(R_gt, t_gt, gt_2d, error_px, depth_ranks(corners_3d, R_gt, t_gt))


def score_instance(
    model: EvalModel,
    frame: Frame,
    inst: GtInstance,
    pose: PoseResult | None,
    pts: NDArray[np.float64],
    diameter_mm: float,
    time_s: float | None,
    timings: Timings | None,
    transforms: NDArray[np.float64] = IDENTITY,
    bop: Bop19Frame | None = None,
) -> InstanceResult:
    """Errors of ``pose`` (or a failure when ``None``) against ``inst``.

    ``transforms`` (M, 4, 4) are the object's symmetries: the 2D, rotation and translation errors are
    measured against the closest symmetric ground-truth pose (:func:`training.metrics.closest_symmetric_pose`);
    ADD always against the ground truth as written, ADI needs no such care. ``bop``: the frame's inputs of the
    BOP 2019 errors (default: no symmetry, a 640 px wide image, no VSD); MSSD and MSPD are minimised over its
    symmetries.
    """
    inf = float("inf")
    bop = bop or Bop19Frame()
    vsd: tuple[float, ...] | None = None if bop.vsd is None else NO_POSE_VSD
    if pose is None:
        proj = add_e = adi_e = rot = trans = mssd_e = mspd_e = inf
        detected = False
    else:
        args = (pose.R_m2c, pose.t_m2c, inst.R_m2c, inst.t_m2c)
        R_sym, t_sym = metrics.closest_symmetric_pose(*args, pts, frame.K, transforms)
        proj = metrics.proj_2d_error(pose.R_m2c, pose.t_m2c, R_sym, t_sym, pts, frame.K)
        add_e = metrics.add(*args, pts)
        adi_e = metrics.adi(*args, pts)
        rot = rotation_angle_deg(pose.R_m2c, R_sym)
        trans = float(np.linalg.norm(pose.t_m2c - t_sym))
        detected = region_contains_object(pose.region, inst)
        mssd_e = bop19.mssd(*args, pts, bop.symmetries)
        mspd_e = bop19.mspd(*args, frame.K, pts, bop.symmetries)
        if bop.vsd is not None:
            vsd = bop.vsd(pose.R_m2c, pose.t_m2c, inst)
    return InstanceResult(
        model=model.meta.name,
        scene_id=frame.scene_id,
        im_id=frame.im_id,
        obj_id=inst.obj_id,
        visib_fract=float(inst.visib_fract),
        diameter_mm=diameter_mm,
        symmetric=model.symmetric,
        pose=pose,
        detected=detected,
        proj_2d_px=proj,
        add_mm=add_e,
        adi_mm=adi_e,
        rot_deg=rot,
        trans_mm=trans,
        time_s=time_s,
        timings=timings,
        mssd_mm=mssd_e,
        mspd_px=mspd_e,
        image_width_px=bop.image_width_px,
        vsd=vsd,
    )


def match_poses(
    poses: Sequence[PoseResult], instances: Sequence[GtInstance], symmetric: bool, pts: NDArray[np.float64]
) -> list[PoseResult | None]:
    """Assign poses to instances greedily, best score first, each to the free instance of least AD{D|I}.

    Returns one entry per instance: its pose, or ``None`` when none was left for it.
    """
    assigned: list[PoseResult | None] = [None] * len(instances)
    for pose in sorted(poses, key=lambda p: -p.score):
        free = [k for k, a in enumerate(assigned) if a is None]
        if not free:
            break
        errs = [
            metrics.adi_or_add(symmetric, pose.R_m2c, pose.t_m2c, instances[k].R_m2c, instances[k].t_m2c, pts)
            for k in free
        ]
        assigned[free[int(np.argmin(errs))]] = pose
    return assigned
