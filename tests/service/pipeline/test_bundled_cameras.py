"""A bundled model's pose of one render through other cameras: as right as through the training camera.

The render (``models/box/samples``, ground truth in ``gt.json``) is warped exactly into the scene through other
pinhole cameras and through a distorting lens (:mod:`tests.service.pipeline.cameras`). The service's pipeline
without the silhouette refinement (detection, the rescaled pass, the weighted corners) runs on each; every pose
must be correct (AD{D|I} < 10 % of the diameter), its distance within 2 % of the native camera's and its rotation
error at most 2 degrees above the native camera's. (Closer agreement is not expected of a trained network: the
resampled pixels are other samples, and the pose's own spread over seeds at the native camera is 1-18 % of the
diameter on these renders.)
"""

from __future__ import annotations

import dataclasses
import json
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import rotation_angle_deg
from service.model import MODEL_FILE, OnnxModel
from service.pipeline.config import DEFAULT
from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import PoseResult
from tests.service.pipeline.cameras import Through, distorted, through

MODEL = Path(__file__).resolve().parents[3] / "models" / "box"
SAMPLE = "box_test_test_000000_000000.png"
CAMERAS = {
    "native": (1.0, (640, 480)),
    "focal x0.5": (0.5, (640, 480)),
    "focal x1.5": (1.5, (960, 720)),
    "focal x2": (2.0, (1280, 960)),
    "1280x720": (1.5, (1280, 720)),
    "1920x1080": (2.25, (1920, 1080)),
    "principal point 60 px off centre": (1.0, (760, 600)),
}


@cache
def estimator() -> PoseEstimator:
    model = OnnxModel.load(MODEL / MODEL_FILE, intra_op_threads=1)
    config = dataclasses.replace(DEFAULT, refine=False).for_model(model.meta)
    return PoseEstimator(model.meta, model.predict, config)


@cache
def truth() -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    gt = json.loads((MODEL / "samples" / "gt.json").read_text())[SAMPLE]
    image = cv2.cvtColor(cv2.imread(str(MODEL / "samples" / SAMPLE)), cv2.COLOR_BGR2RGB)
    return image, np.array(gt["K"]), np.array(gt["R_m2c"]), np.array(gt["t_m2c"]).reshape(3)


def camera(name: str) -> Through:
    image, K, _, _ = truth()
    if name == "k1 -0.2":
        return distorted(image, K, np.array([-0.2, 0.0, 0.0, 0.0, 0.0]))
    scale, size = CAMERAS[name]
    return through(image, K, scale, size, (60.0, 60.0) if "principal" in name else (0.0, 0.0))


@cache
def pose_through(name: str) -> PoseResult:
    c = camera(name)
    (pose,), _ = estimator().estimate(c.image, c.K, seed=0, distortion=c.dist)
    return pose


def add_mm(pose: PoseResult) -> float:
    """AD{D} of ``pose`` against the render's ground truth, over the model's box corners (mm)."""
    _, _, R_gt, t_gt = truth()
    pts = estimator().meta.corners_3d()
    return float(np.linalg.norm((pts @ pose.R_m2c.T + pose.t_m2c) - (pts @ R_gt.T + t_gt), axis=1).mean())


def test_the_native_cameras_pose_is_right() -> None:
    assert add_mm(pose_through("native")) < 0.1 * estimator().meta.diameter_mm


@pytest.mark.parametrize("name", [*[c for c in CAMERAS if c != "native"], "k1 -0.2"])
def test_the_render_through_another_camera_gives_the_native_cameras_pose(name: str) -> None:
    _, _, R_gt, _ = truth()
    pose, native = pose_through(name), pose_through("native")
    assert add_mm(pose) < 0.1 * estimator().meta.diameter_mm
    assert np.linalg.norm(pose.t_m2c) == pytest.approx(np.linalg.norm(native.t_m2c), rel=0.02)
    assert rotation_angle_deg(pose.R_m2c, R_gt) < rotation_angle_deg(native.R_m2c, R_gt) + 2.0


def test_the_warps_are_the_same_scene() -> None:
    """The helpers' own check: the focal length doubles and the frame is the resized render."""
    image, K, _, _ = truth()
    x2 = camera("focal x2")
    np.testing.assert_allclose(x2.K[:2, :2], 2 * K[:2, :2])
    assert x2.image.shape == (960, 1280, 3)
    np.testing.assert_allclose(x2.image[480, 640].astype(float), cv2.resize(image, (1280, 960))[480, 640], atol=40)
