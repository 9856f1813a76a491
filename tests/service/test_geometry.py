"""Pins the project's geometry conventions: projection, corner order, quaternions, look-at."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import (
    K_from_intrinsics,
    R_to_quat_wxyz,
    bbox_corners,
    bbox_corners_of_points,
    diameter,
    look_at_R_m2c,
    project,
    quat_wxyz_to_R,
    rotation_angle_deg,
    transform,
)

K = K_from_intrinsics(572.4114, 573.57043, 325.2611, 242.04899)


def random_rotations(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q @ np.diag(np.sign(np.diag(r)))
        out.append(q if np.linalg.det(q) > 0 else -q)
    return out


def test_K_layout() -> None:
    np.testing.assert_array_equal(K, [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def test_project_known_answers() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [100.0, -50.0, 0.0], [0.0, 0.0, 1000.0]])
    uv = project(pts, K, np.eye(3), [0.0, 0.0, 1000.0])
    np.testing.assert_allclose(uv[0], [325.2611, 242.04899])
    np.testing.assert_allclose(uv[1], [325.2611 + 572.4114 * 0.1, 242.04899 - 573.57043 * 0.05])
    np.testing.assert_allclose(uv[2], [325.2611, 242.04899])  # same ray, twice as far


def test_transform_is_R_x_plus_t() -> None:
    R = quat_wxyz_to_R((np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)))  # 90 deg about z
    np.testing.assert_allclose(transform([[1.0, 0.0, 0.0]], R, [0.0, 0.0, 5.0]), [[0.0, 1.0, 5.0]], atol=1e-12)


def test_project_rejects_points_behind_the_camera() -> None:
    with pytest.raises(ValueError, match="behind"):
        project([[0.0, 0.0, -10.0]], K, np.eye(3), [0.0, 0.0, 5.0])


def test_corner_order_is_pinned() -> None:
    c = bbox_corners((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
    expected = [
        [-1, -2, -3],
        [-1, -2, 3],
        [-1, 2, -3],
        [-1, 2, 3],
        [1, -2, -3],
        [1, -2, 3],
        [1, 2, -3],
        [1, 2, 3],
    ]
    np.testing.assert_array_equal(c, expected)
    pts = np.random.default_rng(1).uniform(-5, 5, size=(200, 3))
    np.testing.assert_array_equal(bbox_corners_of_points(pts), bbox_corners(pts.min(0), pts.max(0)))


def test_diameter_of_a_box() -> None:
    assert diameter(bbox_corners((0, 0, 0), (3, 4, 12))) == pytest.approx(13.0)


def test_quaternion_round_trip_over_random_rotations() -> None:
    for R in random_rotations(200):
        q = R_to_quat_wxyz(R)
        assert q[0] >= 0
        assert np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(quat_wxyz_to_R(q), R, atol=1e-10)
    rng = np.random.default_rng(2)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(R_to_quat_wxyz(quat_wxyz_to_R(q)), q, atol=1e-10)


def test_quaternion_convention_known_answer() -> None:
    np.testing.assert_allclose(R_to_quat_wxyz(np.eye(3)), [1, 0, 0, 0])
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +90 deg about z
    np.testing.assert_allclose(R_to_quat_wxyz(Rz), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    # a 180 deg rotation (w = 0) takes the non-trace branches
    np.testing.assert_allclose(np.abs(R_to_quat_wxyz(np.diag([1.0, -1.0, -1.0]))), [0, 1, 0, 0], atol=1e-12)


def test_rotation_angle() -> None:
    Rz = quat_wxyz_to_R((np.cos(np.radians(15)), 0.0, 0.0, np.sin(np.radians(15))))
    assert rotation_angle_deg(np.eye(3), Rz) == pytest.approx(30.0)
    assert rotation_angle_deg(Rz, Rz) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("cam", [(500.0, 300.0, 200.0), (0.0, -800.0, 10.0), (-100.0, 50.0, -600.0)])
def test_look_at_points_z_at_origin_and_image_down_is_model_down(cam: tuple[float, float, float]) -> None:
    R = look_at_R_m2c(cam)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    c = np.asarray(cam)
    t = -R @ c  # camera centre at `cam` in the model frame
    np.testing.assert_allclose(transform([[0.0, 0.0, 0.0]], R, t)[0], [0.0, 0.0, np.linalg.norm(c)], atol=1e-9)
    up_in_cam = R @ np.array([0.0, 0.0, 1.0])
    assert up_in_cam[1] < 0  # model up points to image up (camera -y)
    assert up_in_cam[0] == pytest.approx(0.0, abs=1e-12)  # no roll
    uv = project([[0.0, 0.0, 0.0], [0.0, 0.0, 10.0]], K, R, t)
    assert uv[1, 1] < uv[0, 1]  # a point above the origin is higher in the image


def test_look_at_rejects_camera_on_the_up_axis() -> None:
    with pytest.raises(ValueError, match="parallel"):
        look_at_R_m2c((0.0, 0.0, 500.0))
