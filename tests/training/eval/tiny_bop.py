"""A tiny BOP split of the fixture box written on the fly, and oracle and recording estimators for it."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.geometry import K_from_intrinsics, project
from service.metadata import ModelMetadata
from service.model import OnnxModel
from service.pipeline.estimator import PoseEstimator
from service.pipeline.timing import Timings
from service.pipeline.types import PoseResult, Region
from tests.onnx_fixture import (
    BOX_FACES,
    BOX_HALF_EXTENTS_MM,
    FIXTURE_R_m2c,
    FIXTURE_t_m2c,
    build_fixture_model,
    fixture_metadata,
    write_box_ply,
)
from training.bop import BopDataset, BopWriter, Frame, FrameAnnotation, ObjectInfo, instance_from_masks
from training.eval.config import EvalConfig
from training.eval.estimators import EvalModel
from training.mesh import mesh_from_arrays
from training.render import Instance, Renderer

W, H = 320, 240
K = K_from_intrinsics(572.4114, 573.57043, 160.0, 120.0)
OBJ_ID = 1
SHIFTS_X_MM = (-40.0, -10.0, 15.0, 45.0)
OCCLUDED_FRACTION = (0.0, 0.0, 0.3, 0.5)  # of the silhouette's width, covered from the right


def box_silhouette(R: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.bool_]:
    meta = fixture_metadata()
    uv = project(meta.corners_3d(), K, R, t)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    mask = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


DEPTH_SCALE = 0.1
"""The depth images' scale (mm per PNG unit), ``patchpose synth``'s."""
HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])
"""The fixture box, centred on its origin, maps onto itself under a half turn about z."""


OCCLUDER_DEPTH_MM = 400.0
"""With depth, the occluded part of the silhouette shows a surface this far away (in front of the box)."""


def render_box_depth(R: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """The fixture box's depth (H, W) mm at ``(R, t)``, 0 off it (the renderer of ``patchpose synth``)."""
    corners = fixture_metadata().corners_3d()
    mesh = mesh_from_arrays(corners, np.asarray(BOX_FACES), colors=np.ones_like(corners))
    with Renderer(W, H) as renderer:
        handle = renderer.add_mesh(mesh)
        return renderer.render(K, [Instance(handle, R, t)], with_rgb=False).depth_mm.astype(np.float64)


def write_tiny_bop(root: Path, with_depth: bool = False) -> BopDataset:
    """One scene of 4 frames of the fixture box: a bright silhouette on black, the last two partly occluded.

    ``models_info`` declares the box's half-turn symmetry; only models whose metadata says so use it. With
    ``with_depth`` each frame gets a BOP depth image (``depth_scale`` 0.1): the box rendered at its pose, the
    occluded columns at :data:`OCCLUDER_DEPTH_MM`.
    """
    half = np.asarray(BOX_HALF_EXTENTS_MM)
    writer = BopWriter(root, "test")
    info = ObjectInfo(OBJ_ID, float(np.linalg.norm(2 * half)), -half, 2 * half, symmetries_discrete=(HALF_TURN_Z,))
    writer.write_models_info({OBJ_ID: info})
    write_box_ply(writer.model_path(OBJ_ID), fixture_metadata())
    annotations = []
    for im_id, (dx, occ) in enumerate(zip(SHIFTS_X_MM, OCCLUDED_FRACTION, strict=True)):
        t = FIXTURE_t_m2c + np.array([dx, 0.0, 0.0])
        mask = box_silhouette(FIXTURE_R_m2c, t)
        xs = np.nonzero(mask.any(axis=0))[0]
        visible = mask.copy()
        if occ > 0:
            visible[:, int(xs.max() + 1 - occ * len(xs)) :] = False
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[visible] = (230, 200, 170)
        depth = None
        if with_depth:
            depth = render_box_depth(FIXTURE_R_m2c, t)
            depth[mask & ~visible] = OCCLUDER_DEPTH_MM
        writer.write_images(0, im_id, rgb, [mask], [visible], depth_mm=depth, depth_scale=DEPTH_SCALE)
        inst, n_all, n_vis = instance_from_masks(OBJ_ID, FIXTURE_R_m2c, t, mask, visible)
        scale = DEPTH_SCALE if with_depth else 1.0
        annotation = FrameAnnotation(Frame(0, im_id, K, (inst,)), (n_all,), (n_vis,), depth_scale=scale)
        annotations.append(annotation)
    writer.write_scene(0, annotations)
    return BopDataset(root, "test")


def image_key(image: NDArray[np.uint8]) -> str:
    return hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()


@dataclass
class OracleEstimator:
    """Answers the ground-truth pose (times ``R_offset``) for known images, nothing for ``missing`` ones."""

    dataset: BopDataset
    missing: set[int] = field(default_factory=set)
    R_offset: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    calls: list[dict[str, object]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.frames = {image_key(self.dataset.rgb(f)): f for f in self.dataset.frames()}

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        frame = self.frames[image_key(image_rgb)]
        self.calls.append({"im_id": frame.im_id, "K": K, "region": region, "seed": seed, "n": num_patches})
        if frame.im_id in self.missing:
            return [], Timings(detect_ms=1.0)
        inst = frame.instances[0]
        x, y, w, h = inst.bbox_visib
        reg = region or Region(x, y, w, h)
        pose = PoseResult(inst.R_m2c @ self.R_offset, inst.t_m2c, np.zeros((8, 2)), 0.9, 8, reg)
        return [pose], Timings(detect_ms=1.0, infer_ms=2.0, accumulate_ms=0.5, pnp_ms=0.25)


def oracle_model(dataset: BopDataset, meta: ModelMetadata | None = None, **kwargs: Any) -> EvalModel:
    return EvalModel(meta=meta or fixture_metadata(), estimator=OracleEstimator(dataset, **kwargs))


def quiet(**kwargs: Any) -> EvalConfig:
    return EvalConfig(progress=False, **kwargs)


class CentrePixels:
    """The fixture network, recording the RGB (0-255) of every patch's centre pixel it is given."""

    def __init__(self, model: OnnxModel) -> None:
        self.model = model
        self.pixels: list[NDArray[np.float64]] = []

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        m = self.model.meta
        c = m.patch_size // 2
        rgb = patches[:, :, c, c] * np.asarray(m.std, np.float32) + np.asarray(m.mean, np.float32)
        self.pixels.append(255.0 * rgb.astype(np.float64))
        return self.model.predict(patches)


def recording_model(tmp_path: Path) -> tuple[EvalModel, CentrePixels]:
    onnx = OnnxModel.load(build_fixture_model(tmp_path / "models"))
    recorder = CentrePixels(onnx)
    return EvalModel(meta=onnx.meta, estimator=PoseEstimator(onnx.meta, recorder)), recorder
