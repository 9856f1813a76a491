"""pose -> project -> PnP -> pose round trips, with noise and outliers, and typed failures (service/pnp.py)."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import K_from_intrinsics, bbox_corners, project, quat_wxyz_to_R, rotation_angle_deg
from service.pnp import (
    InvalidPoseError,
    NonFiniteInputError,
    PnPConfig,
    PnPError,
    TooFewInliersError,
    solve_pnp,
    weighted_refinement,
)

K = K_from_intrinsics(572.4114, 573.57043, 325.2611, 242.04899)
CORNERS = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))


def random_poses(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        z = rng.uniform(600.0, 1000.0)
        t = np.array([rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z])
        out.append((quat_wxyz_to_R(q), t))
    return out


def test_exact_round_trip() -> None:
    for R, t in random_poses(10, 0):
        res = solve_pnp(CORNERS, project(CORNERS, K, R, t), K)
        assert rotation_angle_deg(res.R_m2c, R) < 1e-4
        np.testing.assert_allclose(res.t_m2c, t, atol=1e-3)
        assert res.inliers.all()
        assert res.reprojection_error_px < 1e-4


def test_round_trip_with_pixel_noise() -> None:
    rng = np.random.default_rng(1)
    for R, t in random_poses(20, 1):
        uv = project(CORNERS, K, R, t) + rng.normal(scale=0.5, size=(8, 2))
        res = solve_pnp(CORNERS, uv, K)
        assert rotation_angle_deg(res.R_m2c, R) < 2.0
        assert np.linalg.norm(res.t_m2c - t) < 0.02 * t[2]
        assert 0.0 < res.reprojection_error_px < 1.5


@pytest.mark.parametrize("num_outliers", [1, 2])
def test_ransac_rejects_grossly_wrong_corners(num_outliers: int) -> None:
    rng = np.random.default_rng(10 + num_outliers)
    for R, t in random_poses(10, 2 + num_outliers):
        uv = project(CORNERS, K, R, t) + rng.normal(scale=0.3, size=(8, 2))
        bad = rng.choice(8, size=num_outliers, replace=False)
        uv[bad] += rng.choice([-1, 1], size=(num_outliers, 2)) * rng.uniform(40, 80, size=(num_outliers, 2))
        res = solve_pnp(CORNERS, uv, K, seed=3)
        assert rotation_angle_deg(res.R_m2c, R) < 2.0
        assert np.linalg.norm(res.t_m2c - t) < 0.02 * t[2]
        assert not res.inliers[bad].any()
        assert res.inliers.sum() == 8 - num_outliers


def test_same_seed_same_pose() -> None:
    R, t = random_poses(1, 4)[0]
    uv = project(CORNERS, K, R, t) + np.random.default_rng(4).normal(scale=1.0, size=(8, 2))
    uv[0] += 60.0
    a = solve_pnp(CORNERS, uv, K, seed=7)
    b = solve_pnp(CORNERS, uv, K, seed=7)
    np.testing.assert_array_equal(a.R_m2c, b.R_m2c)
    np.testing.assert_array_equal(a.t_m2c, b.t_m2c)


def test_typed_failures() -> None:
    R, t = random_poses(1, 5)[0]
    uv = project(CORNERS, K, R, t)
    nan = uv.copy()
    nan[3, 0] = np.nan
    with pytest.raises(NonFiniteInputError):
        solve_pnp(CORNERS, nan, K)
    with pytest.raises(TooFewInliersError):
        solve_pnp(CORNERS[:3], uv[:3], K, PnPConfig(min_inliers=3))
    outlier = uv.copy()
    outlier[0] += 100.0
    with pytest.raises(TooFewInliersError):
        solve_pnp(CORNERS, outlier, K, PnPConfig(min_inliers=8))
    with pytest.raises(InvalidPoseError, match="depth"):
        solve_pnp(CORNERS, uv, K, PnPConfig(min_depth_mm=5000.0))
    with pytest.raises(ValueError, match="2D points"):
        solve_pnp(CORNERS, uv[:7], K)
    assert issubclass(TooFewInliersError, PnPError)
    assert issubclass(InvalidPoseError, PnPError)


def test_garbage_correspondences_raise_a_pnp_error() -> None:
    uv = np.random.default_rng(6).uniform(0, 640, size=(8, 2))
    with pytest.raises(PnPError):
        solve_pnp(CORNERS, uv, K, PnPConfig(reprojection_error_px=2.0, min_inliers=6))


def test_corners_collapsed_to_one_point_are_no_pose() -> None:
    """All corners at (almost) one pixel fit any pose that puts the box far enough away: rejected as degenerate."""
    one_point = np.tile([[320.0, 240.0]], (8, 1)) + np.random.default_rng(7).uniform(-0.5, 0.5, (8, 2))
    with pytest.raises(InvalidPoseError, match="degenerate"):
        solve_pnp(CORNERS, one_point, K)
    R, _ = random_poses(1, 8)[0]
    far = np.array([0.0, 0.0, 40_000.0])  # a real, tiny projection (~2.5 px) is still a pose with a lower bound 0
    assert solve_pnp(CORNERS, project(CORNERS, K, R, far), K, PnPConfig(min_extent_px=0.0)).t_m2c[2] > 0


def test_weighted_refinement_with_equal_weights_is_the_least_squares_pose() -> None:
    rng = np.random.default_rng(7)
    for R, t in random_poses(10, 7):
        uv = project(CORNERS, K, R, t) + rng.normal(scale=1.0, size=(8, 2))
        plain = solve_pnp(CORNERS, uv, K)
        same = weighted_refinement(CORNERS, uv, K, plain, np.full(8, 2.5))
        assert rotation_angle_deg(same.R_m2c, plain.R_m2c) < 0.05
        np.testing.assert_allclose(same.t_m2c, plain.t_m2c, atol=0.05)
        assert same.reprojection_error_px <= plain.reprojection_error_px + 1e-6


def test_weighted_refinement_recovers_an_exact_pose_from_a_perturbed_start() -> None:
    for R, t in random_poses(10, 8):
        uv = project(CORNERS, K, R, t)
        start = solve_pnp(CORNERS, uv + np.random.default_rng(0).normal(scale=3.0, size=(8, 2)), K)
        res = weighted_refinement(CORNERS, uv, K, start, np.linspace(1.0, 4.0, 8))
        assert rotation_angle_deg(res.R_m2c, R) < 1e-3
        np.testing.assert_allclose(res.t_m2c, t, atol=1e-2)


def test_weighted_refinement_follows_the_trusted_points() -> None:
    """A corner moved by 6 px (an inlier): trusted alike it moves the pose, distrusted it hardly does."""
    for R, t in random_poses(10, 9):
        uv = project(CORNERS, K, R, t)
        uv[0] += (4.0, -4.5)
        start = solve_pnp(CORNERS, uv, K)
        distrusted = weighted_refinement(CORNERS, uv, K, start, np.r_[100.0, np.ones(7)])
        assert np.linalg.norm(distrusted.t_m2c - t) < 0.2 * np.linalg.norm(start.t_m2c - t)


@pytest.mark.parametrize("sigma", [np.ones(7), np.r_[np.ones(7), 0.0], np.r_[np.ones(7), np.inf]])
def test_weighted_refinement_rejects_bad_error_scales(sigma: np.ndarray) -> None:
    R, t = random_poses(1, 0)[0]
    uv = project(CORNERS, K, R, t)
    with pytest.raises(ValueError, match="sigma_px"):
        weighted_refinement(CORNERS, uv, K, solve_pnp(CORNERS, uv, K), sigma)
