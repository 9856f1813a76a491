"""Known answers for the pose error metrics (paper supp. 1.1, BOP toolkit)."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import K_from_intrinsics, look_at_R_m2c, quat_wxyz_to_R
from training import metrics
from training.metrics import (
    accuracy,
    accuracy_curve,
    add,
    adi,
    adi_or_add,
    auc,
    auc_adds,
    proj_2d_error,
)
from training.symmetry import ObjectSymmetry, axis_angle_R, compose_pose

K = K_from_intrinsics(572.4, 573.6, 325.3, 242.0)
R_GT = look_at_R_m2c((300.0, -400.0, 250.0))
T_GT = np.array([20.0, -15.0, 700.0])


def box_points(n: int = 500, seed: int = 0) -> np.ndarray:
    """Random points (n, 3) mm in an irregular box: no symmetry."""
    return np.random.default_rng(seed).uniform((-40.0, -25.0, -10.0), (40.0, 25.0, 10.0), size=(n, 3))


def cylinder_points(radius: float = 30.0, height: float = 80.0, n_around: int = 36, n_rings: int = 9) -> np.ndarray:
    """Points (n_around * n_rings, 3) on rings of a cylinder about the model z axis, equally spaced in angle."""
    phi = np.arange(n_around) * 2.0 * np.pi / n_around
    z = np.linspace(-height / 2, height / 2, n_rings)
    P, Z = np.meshgrid(phi, z)
    return np.stack([radius * np.cos(P).ravel(), radius * np.sin(P).ravel(), Z.ravel()], axis=1)


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("metric", [add, adi])
def test_identity_pose_has_zero_3d_error(metric) -> None:
    assert metric(R_GT, T_GT, R_GT, T_GT, box_points()) == pytest.approx(0.0, abs=1e-9)


def test_identity_pose_has_zero_2d_error() -> None:
    assert proj_2d_error(R_GT, T_GT, R_GT, T_GT, box_points(), K) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("d", [1.0, 7.5, 42.0])
def test_translation_offset_of_d_mm_gives_add_d(d: float) -> None:
    offset = np.array([2.0, -3.0, 6.0]) / 7.0 * d  # |offset| = d
    assert add(R_GT, T_GT + offset, R_GT, T_GT, box_points()) == pytest.approx(d, rel=1e-12)


def test_translation_offset_parallel_to_image_gives_known_2d_error() -> None:
    # A shift dx in camera x at unchanged depth moves every projected point by fx * dx / Z pixels.
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 0.0]])
    R = np.eye(3)
    t = np.array([0.0, 0.0, 500.0])
    dx = 5.0
    assert proj_2d_error(R, t + np.array([dx, 0.0, 0.0]), R, t, pts, K) == pytest.approx(572.4 * dx / 500.0, rel=1e-12)


def test_2d_error_is_mean_not_max_of_point_distances() -> None:
    # Rotate about the camera axis through the first point: it stays, the others move by known amounts.
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    t = np.array([0.0, 0.0, 1000.0])
    R_est = rot_z(np.pi)  # second point goes from x=+10 to x=-10 at depth 1000: 20 mm -> fx * 0.02 px
    expected = (0.0 + 572.4 * 20.0 / 1000.0) / 2.0
    assert proj_2d_error(R_est, t, np.eye(3), t, pts, K) == pytest.approx(expected, rel=1e-12)


def test_estimate_behind_camera_is_an_infinite_2d_error() -> None:
    pts = box_points()
    assert proj_2d_error(R_GT, T_GT * [1, 1, -1], R_GT, T_GT, pts, K) == np.inf


def test_ground_truth_behind_camera_is_rejected() -> None:
    with pytest.raises(ValueError, match="behind"):
        proj_2d_error(R_GT, T_GT, R_GT, T_GT * [1, 1, -1], box_points(), K)


def test_cylinder_rotated_about_its_axis_by_a_lattice_angle_has_zero_adi_and_known_add() -> None:
    radius, n_around = 30.0, 36
    pts = cylinder_points(radius=radius, n_around=n_around)
    theta = 5 * 2.0 * np.pi / n_around  # maps every ring point onto another one
    R_est = R_GT @ rot_z(theta)
    assert adi(R_est, T_GT, R_GT, T_GT, pts) == pytest.approx(0.0, abs=1e-9)
    # every point lies at distance `radius` from the axis, so each moves along a chord 2 r sin(theta / 2)
    assert add(R_est, T_GT, R_GT, T_GT, pts) == pytest.approx(2 * radius * np.sin(theta / 2), rel=1e-12)


def test_cylinder_rotated_by_any_angle_has_adi_below_half_the_point_spacing() -> None:
    radius, n_around = 30.0, 36
    pts = cylinder_points(radius=radius, n_around=n_around)
    R_est = R_GT @ rot_z(np.deg2rad(97.0))
    spacing = 2 * radius * np.sin(np.pi / n_around)
    assert adi(R_est, T_GT, R_GT, T_GT, pts) <= spacing / 2 + 1e-9
    assert add(R_est, T_GT, R_GT, T_GT, pts) > 40.0


def test_adi_never_exceeds_add() -> None:
    rng = np.random.default_rng(3)
    pts = box_points()
    for _ in range(5):
        R_est = quat_wxyz_to_R(rng.normal(size=4)) @ R_GT
        t_est = T_GT + rng.normal(scale=20.0, size=3)
        assert adi(R_est, t_est, R_GT, T_GT, pts) <= add(R_est, t_est, R_GT, T_GT, pts) + 1e-9


def test_adi_or_add_picks_by_symmetry() -> None:
    pts = cylinder_points()
    R_est = R_GT @ rot_z(2.0 * np.pi / 36)
    assert adi_or_add(True, R_est, T_GT, R_GT, T_GT, pts) == adi(R_est, T_GT, R_GT, T_GT, pts)
    assert adi_or_add(False, R_est, T_GT, R_GT, T_GT, pts) == add(R_est, T_GT, R_GT, T_GT, pts)


def test_adi_is_the_mean_nearest_distance_from_ground_truth_points() -> None:
    # Hand case: the estimate maps {0, 10} on the x axis to {3, 13}: nearest distances from {0, 10} are 3 and 3.
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    assert adi(np.eye(3), [3.0, 0.0, 500.0], np.eye(3), [0.0, 0.0, 500.0], pts) == pytest.approx(3.0)
    # {0, 10} -> {8, 18}: from 0 the nearest is 8, from 10 the nearest is 8 (distance 2): mean 5; ADD is 8.
    assert adi(np.eye(3), [8.0, 0.0, 500.0], np.eye(3), [0.0, 0.0, 500.0], pts) == pytest.approx(5.0)
    assert add(np.eye(3), [8.0, 0.0, 500.0], np.eye(3), [0.0, 0.0, 500.0], pts) == pytest.approx(8.0)


def test_accuracy_is_strict_and_counts_missing_poses_as_failures() -> None:
    errors = [0.0, 4.9, 5.0, 12.0, np.inf]
    assert accuracy(errors, 5.0) == pytest.approx(2 / 5)
    assert accuracy(errors, 5.0001) == pytest.approx(3 / 5)
    assert accuracy(errors, 1e12) == pytest.approx(4 / 5)


def test_accuracy_rejects_empty_and_invalid_errors() -> None:
    with pytest.raises(ValueError, match="empty"):
        accuracy([], 5.0)
    with pytest.raises(ValueError, match="NaN"):
        accuracy([1.0, np.nan], 5.0)
    with pytest.raises(ValueError, match="negative"):
        accuracy([-1.0], 5.0)


def test_accuracy_curve_matches_accuracy_at_each_threshold() -> None:
    errors = np.array([0.5, 1.0, 1.0, 3.0, 7.0, np.inf])
    thresholds = np.array([0.0, 0.5, 1.0, 1.5, 3.0, 10.0])
    curve = accuracy_curve(errors, thresholds)
    np.testing.assert_allclose(curve, [0.0, 0.0, 1 / 6, 3 / 6, 3 / 6, 5 / 6])
    np.testing.assert_allclose(curve, [accuracy(errors, t) for t in thresholds])


def test_auc_of_known_error_lists() -> None:
    assert auc_adds([0.0, 0.0, 0.0]) == pytest.approx(1.0)
    assert auc_adds([100.0, 250.0, np.inf]) == pytest.approx(0.0)
    # errors 0, 50 mm and a missing pose over 0-100 mm: (1 + 0.5 + 0) / 3
    assert auc_adds([0.0, 50.0, np.inf]) == pytest.approx(0.5)
    assert auc([2.0, 6.0], max_threshold=8.0) == pytest.approx((0.75 + 0.25) / 2)
    # the paper's ADD(-S) AUC is the same integral of the AD{D|I} errors (ADD, or ADI when symmetric)
    add_or_adi = [adi_or_add(s, np.eye(3), [d, 0.0, 0.0], np.eye(3), np.zeros(3), [[0.0, 0.0, 0.0]]) for s, d in
                  ((False, 20.0), (True, 60.0))]  # fmt: skip
    assert metrics.auc_add_adi(add_or_adi) == pytest.approx((0.8 + 0.4) / 2)


def test_auc_is_the_area_under_the_accuracy_curve() -> None:
    errors = np.random.default_rng(1).exponential(30.0, size=200)
    taus = np.linspace(0.0, 100.0, 200_001)
    area = np.trapezoid(accuracy_curve(errors, taus), taus) / 100.0
    assert auc_adds(errors) == pytest.approx(area, abs=1e-4)


def test_symmetric_2d_error_ignores_rotation_about_the_axis() -> None:
    K = K_from_intrinsics(572.0, 572.0, 320.0, 240.0)
    R = look_at_R_m2c([0.4, -0.6, 0.7])
    t = np.array([0.0, 0.0, 800.0])
    pts = np.random.default_rng(0).uniform(-40, 40, (200, 3))
    sym = ObjectSymmetry.from_models_info([], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], (0, 0, 0))
    T = np.eye(4)
    T[:3, :3] = axis_angle_R([0, 0, 1], np.radians(50))
    R2, t2 = compose_pose(R, t, T)
    assert metrics.proj_2d_error_sym(R2, t2, R, t, pts, K, sym.transforms(72)) < 1e-6
    assert metrics.proj_2d_error_sym(R2, t2, R, t, pts, K, ObjectSymmetry.none().transforms()) > 5.0


def test_relative_depth_error_is_the_distance_ratio_minus_one() -> None:
    assert metrics.relative_depth_error([0.0, 0.0, 800.0], [0.0, 0.0, 800.0]) == 0.0
    assert metrics.relative_depth_error([0.0, 0.0, 880.0], [0.0, 0.0, 800.0]) == pytest.approx(0.1)
    assert metrics.relative_depth_error([30.0, 40.0, 0.0], [0.0, 0.0, 100.0]) == pytest.approx(-0.5)  # |t| = 50


def test_retained_is_the_occluded_rate_over_the_unoccluded_one_and_none_without_one() -> None:
    assert metrics.retained(0.6, 0.75) == pytest.approx(0.8)
    assert metrics.retained(0.0, 0.5) == 0.0
    assert metrics.retained(0.1, 0.0) is None  # nothing to keep of 0
    assert metrics.retained(None, 0.5) is None
    assert metrics.retained(0.5, None) is None
