"""The camera stage: the same scene through other cameras gives the same pose (a ray-reading oracle network).

:func:`ray_image` renders the scene through any camera, lens distortion included, so that each pixel encodes the
ray it sees; :class:`RayOracle` is a perfect network *of the model's focal length*: it reads the ray of a patch's
centre and answers the corner offsets the model's camera would see. The pipeline gets the pose right in another
camera only by resampling the frame into the model's camera (and undistorting it first).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import K_from_intrinsics, project, rotation_angle_deg
from service.metadata import ModelMetadata
from service.pipeline.camera import ModelCamera
from service.pipeline.config import PAPER
from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import PoseResult, Region
from service.undistort import distort_points
from tests.service.pipeline.oracles import RayOracle, linemod_meta, quat_wxyz_to_R, ray_image

R_TRUE = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
T_TRUE = np.array([70.0, -45.0, 800.0])
T_OFF_AXIS = np.array([230.0, -150.0, 800.0])
"""Far enough off the axis that the distortion moves the object's image by pixels."""
FX, FY, CX, CY = 572.4114, 573.57043, 325.2611, 242.04899
K1 = np.array([-0.2, 0.0, 0.0, 0.0, 0.0])


@dataclasses.dataclass(frozen=True)
class Camera:
    name: str
    K: NDArray[np.float64]
    size: tuple[int, int]
    dist: NDArray[np.float64] | None = None
    t: NDArray[np.float64] = dataclasses.field(default_factory=lambda: T_TRUE)


CAMERAS = [
    Camera("native", K_from_intrinsics(FX, FY, CX, CY), (640, 480)),
    Camera("focal x0.5", K_from_intrinsics(0.5 * FX, 0.5 * FY, CX, CY), (640, 480)),
    Camera("focal x1.5", K_from_intrinsics(1.5 * FX, 1.5 * FY, CX, CY), (640, 480)),
    Camera("focal x2", K_from_intrinsics(2 * FX, 2 * FY, CX, CY), (640, 480)),
    Camera("1280x720", K_from_intrinsics(1.8 * FX, 1.8 * FX, 639.5, 359.5), (1280, 720)),
    Camera("1920x1080", K_from_intrinsics(2.6 * FX, 2.6 * FX, 959.5, 539.5), (1920, 1080)),
    Camera("principal point 60 px off", K_from_intrinsics(FX, FY, 319.5 + 60, 239.5 - 60), (640, 480)),
    Camera("k1 -0.2", K_from_intrinsics(FX, FY, CX, CY), (640, 480), K1, T_OFF_AXIS),
]


def add_fraction(pose: PoseResult, meta: ModelMetadata, t: NDArray[np.float64]) -> float:
    """ADD of the 8 box corners as a fraction of the diameter, against ``(R_TRUE, t)``."""
    pts = meta.corners_3d()
    d = (pts @ pose.R_m2c.T + pose.t_m2c) - (pts @ R_TRUE.T + t)
    return float(np.linalg.norm(d, axis=1).mean() / meta.diameter_mm)


def true_corners(cam: Camera, meta: ModelMetadata) -> NDArray[np.float64]:
    corners = project(meta.corners_3d(), cam.K, R_TRUE, cam.t)
    return corners if cam.dist is None else distort_points(corners, cam.K, cam.dist)


def caller_region(cam: Camera, meta: ModelMetadata) -> Region:
    """A square region of the caller's pixels around the object, as a client would send it."""
    xy = true_corners(cam, meta)
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    side = round(1.3 * max(x1 - x0, y1 - y0))
    return Region(x=round((x0 + x1 - side) / 2), y=round((y0 + y1 - side) / 2), w=side, h=side)


def estimate(cam: Camera, region: bool = True, tolerance: float = PAPER.camera_tolerance) -> list[PoseResult]:
    meta = linemod_meta()
    config = dataclasses.replace(PAPER, camera_tolerance=tolerance)
    est = PoseEstimator(meta, RayOracle(meta, R_TRUE, cam.t), config)
    image = ray_image(meta, R_TRUE, cam.t, cam.K, cam.size, cam.dist)
    given = caller_region(cam, meta) if region else None
    poses, _ = est.estimate(image, cam.K, region=given, seed=0, distortion=cam.dist)
    return poses


@pytest.mark.parametrize("cam", CAMERAS, ids=[c.name for c in CAMERAS])
def test_the_same_scene_through_any_camera_gives_the_same_pose_and_the_callers_pixels(cam: Camera) -> None:
    meta = linemod_meta()
    (pose,) = estimate(cam)
    assert add_fraction(pose, meta, cam.t) < 0.01
    assert rotation_angle_deg(pose.R_m2c, R_TRUE) < 1.0
    scale = cam.K[0, 0] / FX  # the corners are the caller's pixels: their error scales with its focal length
    assert np.abs(pose.corners_2d - true_corners(cam, meta)).max() < 1.5 * max(scale, 1.0)
    assert pose.region == caller_region(cam, meta)


@pytest.mark.parametrize("cam", [CAMERAS[2], CAMERAS[5], CAMERAS[7]], ids=lambda c: c.name)
def test_with_detection_the_region_is_found_in_the_callers_pixels(cam: Camera) -> None:
    meta = linemod_meta()
    (pose,) = estimate(cam, region=False)
    assert add_fraction(pose, meta, cam.t) < 0.01
    centre = true_corners(cam, meta).mean(axis=0)
    r = pose.region
    assert r.x < centre[0] < r.x + r.w
    assert r.y < centre[1] < r.y + r.h
    scale = cam.K[0, 0] / FX
    side = scale * meta.region_size_px  # the model's region in the caller's pixels (bent where distorted)
    assert r.w == pytest.approx(side, rel=0.02 if cam.dist is None else 0.1)


@pytest.mark.parametrize("cam", [CAMERAS[1], CAMERAS[3], CAMERAS[5]], ids=lambda c: c.name)
def test_without_the_virtual_camera_the_pose_is_wrong(cam: Camera) -> None:
    """The test can fail: the same oracle on the caller's frame as it is, not resampled."""
    meta = linemod_meta()
    image = ray_image(meta, R_TRUE, cam.t, cam.K, cam.size, cam.dist)
    config = dataclasses.replace(PAPER, camera_tolerance=1e9)
    est = PoseEstimator(meta, RayOracle(meta, R_TRUE, cam.t), config)
    (pose,) = est.estimate(image, cam.K, region=caller_region(cam, meta), seed=0)[0]
    assert add_fraction(pose, meta, cam.t) > 0.1


def test_without_undistortion_the_corners_are_off() -> None:
    """The test can fail: the distorted frame taken for a pinhole one."""
    cam, meta = CAMERAS[7], linemod_meta()
    image = ray_image(meta, R_TRUE, cam.t, cam.K, cam.size, cam.dist)
    est = PoseEstimator(meta, RayOracle(meta, R_TRUE, cam.t))
    (pose,) = est.estimate(image, cam.K, region=caller_region(cam, meta), seed=0)[0]
    assert np.abs(pose.corners_2d - true_corners(cam, meta)).max() > 3.0


def test_the_native_camera_is_not_resampled_and_the_tolerance_is_relative() -> None:
    meta = linemod_meta()
    camera = ModelCamera(meta, tolerance=0.01)
    image = np.zeros((480, 640, 3), np.uint8)
    K = meta.camera.K()
    seen = camera(image, K)
    assert seen.identity
    assert seen.view.image is image
    assert seen.view.K is K
    near = K_from_intrinsics(1.009 * FX, 0.992 * FY, CX, CY)
    assert camera(image, near).identity
    far = camera(image, K_from_intrinsics(1.02 * FX, FY, CX, CY))
    assert far.view.image.shape == (480, round(640 / 1.02), 3)
    np.testing.assert_allclose(far.view.K[0, 0], FX, rtol=1e-3)
    with pytest.raises(ValueError, match="tolerance"):
        ModelCamera(meta, tolerance=-0.1)


def test_a_sampler_needs_the_models_own_camera() -> None:
    meta = linemod_meta()
    est = PoseEstimator(meta, RayOracle(meta, R_TRUE, T_TRUE))
    image = np.zeros((480, 640, 3), np.uint8)
    region = Region(0, 0, 160, 160)

    def sampler(*args: object) -> None:
        raise AssertionError("not reached")

    with pytest.raises(ValueError, match="own camera"):
        est.estimate(image, CAMERAS[3].K, region=region, sampler=sampler)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="own camera"):
        est.estimate(image, region=region, sampler=sampler, distortion=CAMERAS[7].dist)  # type: ignore[arg-type]
