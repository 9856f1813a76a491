"""Depth ranks, the per-rank error medians, and poses refined with the corners weighted by a noise model."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.corner_noise import corner_sigmas, depth_ranks, median_error_by_rank, noise_weighted_pose
from service.geometry import project, quat_wxyz_to_R, rotation_angle_deg, transform
from service.metadata import CornerNoise, ModelMetadata
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import CalibrationMismatchError, PoseEstimator
from service.pnp import PnPConfig, solve_pnp
from tests.service.pipeline.oracles import Oracle, centred_region, coordinate_image, linemod_meta
from tests.service.test_pnp import CORNERS, K, random_poses


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    return quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33)), np.array([40.0, -25.0, 800.0])


FAR_NOISY = CornerNoise(median_error_px=(12.0, 6.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0), measured_on="test", n_poses=10)


def test_depth_ranks_order_the_corners_farthest_first() -> None:
    for R, t in random_poses(5, 3):
        ranks = depth_ranks(CORNERS, R, t)
        z = transform(CORNERS, R, t)[:, 2]
        assert sorted(ranks) == list(range(8))
        np.testing.assert_array_equal(z[np.argsort(ranks)], np.sort(z)[::-1])


def test_depth_ranks_of_the_identity_pose() -> None:
    ranks = depth_ranks(CORNERS, np.eye(3), np.array([0.0, 0.0, 1000.0]))
    assert set(ranks[CORNERS[:, 2] > 0]) == {0, 1, 2, 3}  # z = +40 mm is farther from the camera


def test_corner_sigmas_look_the_noise_up_by_rank() -> None:
    R, t = random_poses(1, 4)[0]
    ranks = depth_ranks(CORNERS, R, t)
    np.testing.assert_array_equal(corner_sigmas(FAR_NOISY, CORNERS, R, t), np.asarray(FAR_NOISY.median_error_px)[ranks])


def test_median_error_by_rank_on_a_hand_computed_case() -> None:
    errors = [[1.0, 2.0, 3.0], [10.0, 20.0, 30.0], [5.0, 6.0, 7.0]]
    ranks = [[0, 1, 2], [2, 1, 0], [1, 0, 2]]
    # rank 0: 1, 30, 6 -> 6; rank 1: 2, 20, 5 -> 5; rank 2: 3, 10, 7 -> 7
    np.testing.assert_allclose(median_error_by_rank(errors, ranks), [6.0, 5.0, 7.0])


@pytest.mark.parametrize(
    ("errors", "ranks"),
    [([[1.0, 2.0]], [[0, 0]]), ([[1.0, 2.0]], [[0, 2]]), ([[1.0, 2.0]], [[0, 1, 2]]), (np.zeros((0, 2)), [])],
)
def test_median_error_by_rank_rejects_what_is_not_a_ranking(errors: list, ranks: list) -> None:
    with pytest.raises(ValueError, match=r"ranks|shape"):
        median_error_by_rank(errors, ranks)


def displaced_far_corner(R: NDArray, t: NDArray, shift_px: float) -> NDArray[np.float64]:
    """The exact projected corners, the farthest one moved by ``shift_px`` (below RANSAC's threshold)."""
    uv = project(CORNERS, K, R, t)
    uv[np.argmin(depth_ranks(CORNERS, R, t))] += shift_px / np.sqrt(2.0)
    return uv


def test_a_noisy_far_corner_weighs_less_and_pulls_the_pose_less() -> None:
    for R, t in random_poses(10, 5):
        uv = displaced_far_corner(R, t, 6.0)
        plain = solve_pnp(CORNERS, uv, K)
        assert plain.inliers.all()
        weighted = noise_weighted_pose(FAR_NOISY, CORNERS, uv, K, plain, PnPConfig())
        assert np.linalg.norm(weighted.t_m2c - t) < np.linalg.norm(plain.t_m2c - t)
        assert rotation_angle_deg(weighted.R_m2c, R) < rotation_angle_deg(plain.R_m2c, R)


def with_noise(meta: ModelMetadata, noise: CornerNoise | None) -> ModelMetadata:
    return meta.model_copy(update={"corner_noise": noise})


class FarCornerOracle(Oracle):
    """The oracle network with its farthest corner's targets displaced by 6 px."""

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray) -> None:
        super().__init__(meta, R, t)
        self.corners_xy = displaced_far_corner(R, t, 6.0)


def test_the_estimator_weights_the_corners_only_when_asked_and_calibrated(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = with_noise(linemod_meta(), FAR_NOISY)
    oracle = FarCornerOracle(meta, R, t)
    errors = {}
    for weighted in (False, True):
        est = PoseEstimator(meta, oracle, PipelineConfig(weighted_pnp=weighted))
        poses, _ = est.estimate(coordinate_image(), region=centred_region(meta, R, t), num_patches=128, seed=0)
        errors[weighted] = float(np.linalg.norm(poses[0].t_m2c - t))
    assert errors[True] < errors[False]

    on = PipelineConfig(weighted_pnp=True)
    assert on.for_model(meta).weighted_pnp
    assert not on.for_model(with_noise(meta, None)).weighted_pnp
    assert not PipelineConfig().for_model(meta).weighted_pnp
    with pytest.raises(ValueError, match="corner noise"):
        PoseEstimator(with_noise(meta, None), oracle, on)


def test_an_exact_pose_stays_exact_with_weighted_corners(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = with_noise(linemod_meta(), FAR_NOISY)
    est = PoseEstimator(meta, Oracle(meta, R, t), PipelineConfig(weighted_pnp=True))
    poses, _ = est.estimate(coordinate_image(), region=centred_region(meta, R, t), seed=0)
    assert rotation_angle_deg(poses[0].R_m2c, R) < 0.5
    assert np.linalg.norm(poses[0].t_m2c - t) < 0.005 * np.linalg.norm(t)


@pytest.mark.parametrize("errors", [(1.0,) * 7, (1.0,) * 7 + (0.0,), (1.0,) * 7 + (float("nan"),)])
def test_corner_noise_needs_eight_positive_errors(errors: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match=r"median_error_px|positive"):
        CornerNoise(median_error_px=errors, measured_on="x", n_poses=1)


def test_a_noise_model_measured_with_another_aggregation_is_refused(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    median = FAR_NOISY.model_copy(update={"aggregation": "median"})
    meta = with_noise(linemod_meta(), median)
    with pytest.raises(CalibrationMismatchError, match="corner noise calibration was measured with the 'median'"):
        PoseEstimator(meta, Oracle(meta, R, t), PipelineConfig(weighted_pnp=True))
    assert PoseEstimator(meta, Oracle(meta, R, t)).config.weighted_pnp is False  # not asked for: not checked
