"""The propose stage: patches in a region -> heatmaps -> aggregation -> corner peaks -> PnP, and its pose score."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import project
from service.heatmaps import MEAN, find_peaks
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import PoseEstimator
from service.pipeline.propose import GlobalMaxima, PeakScore, Proposer, UniformSampler, pose_from_corners
from service.pipeline.timing import recording
from service.pipeline.types import PredictOutputError
from service.pnp import PnPConfig
from tests.service.pipeline.oracles import (
    Oracle,
    assert_pose_close,
    centred_region,
    coordinate_image,
    linemod_meta,
    true_pose,
)


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    return true_pose()


def test_pose_score_rises_with_patch_agreement(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    region = centred_region(meta, R, t)
    scores = []
    for fraction in (0.75, 0.5, 0.25, 0.0):
        est = PoseEstimator(meta, Oracle(meta, R, t, uniform_fraction=fraction), PipelineConfig(num_patches=128))
        (res,), _ = est.estimate(coordinate_image(), region=region, seed=2)
        assert_pose_close(res, R, t)
        scores.append(res.score)
    assert all(0.0 <= s <= 1.0 for s in scores)
    assert scores[0] < scores[1] < scores[2] < scores[3]
    assert scores[-1] > 0.95  # every patch agrees with the ideal target
    assert 0.15 < scores[0] < 0.4  # a quarter of the patches agree


def test_failed_pnp_drops_the_region(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    est = PoseEstimator(meta, Oracle(meta, R, t), PipelineConfig(pnp=PnPConfig(min_inliers=9)))
    results, timings = est.estimate(coordinate_image(), region=centred_region(meta, R, t), seed=0)
    assert results == []
    assert timings.pnp_ms > 0.0


def test_the_evidence_of_a_region_is_its_aggregated_maps_and_their_peaks(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    rule = GlobalMaxima(meta.corners_3d(), PnPConfig())
    proposer = Proposer(meta, oracle, MEAN, UniformSampler(), rule)
    region = centred_region(meta, R, t)
    with recording() as timings:
        e = proposer.evidence(coordinate_image(), region, 32, np.random.default_rng(0))
    assert oracle.calls == [32]
    assert e.region == region
    assert e.maps.shape == (8, *e.canvas.shape)
    np.testing.assert_array_equal(e.peaks.xy, find_peaks(e.maps, e.canvas).xy)
    np.testing.assert_allclose(e.peaks.xy, oracle.corners_xy, atol=0.5)
    assert e.score == PeakScore.of(meta)(e.maps, e.peaks)
    assert timings.infer_ms > 0.0
    assert timings.accumulate_ms > 0.0
    assert timings.pnp_ms == 0.0  # the evidence only; the pose rule solves
    a = proposer(coordinate_image(), meta.camera.K(), region, 32, np.random.default_rng(0))
    assert a is not None
    assert_pose_close(a, R, t)


def test_a_patch_source_checks_the_networks_heatmaps() -> None:
    meta = linemod_meta()
    rule = GlobalMaxima(meta.corners_3d(), PnPConfig())
    nan = Proposer(meta, lambda x: np.full((len(x), 8, 64, 64), np.nan, np.float32), MEAN, UniformSampler(), rule)
    source = nan.source(coordinate_image())
    assert source.image_wh == (640, 480)
    with pytest.raises(PredictOutputError, match="non-finite"):
        source.heatmaps(np.array([[320, 240]]))
    small = Proposer(meta, lambda x: np.zeros((len(x), 8, 32, 32), np.float32), MEAN, UniformSampler(), rule)
    with pytest.raises(PredictOutputError, match="shape"):
        small.source(coordinate_image()).heatmaps(np.array([[320, 240]]))


def test_pose_from_corners_scores_and_drops_as_documented(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    K = meta.camera.K()
    corners = project(meta.corners_3d(), K, R, t)
    region = centred_region(meta, R, t)
    rng = np.random.default_rng(0)
    plain = pose_from_corners(meta.corners_3d(), corners, K, PnPConfig(), rng, region)
    assert plain is not None
    assert_pose_close(plain, R, t)
    assert plain.inliers == 8
    assert plain.score == pytest.approx(1.0, abs=1e-6)  # every corner an inlier, a rigid box: consistent
    scored = pose_from_corners(meta.corners_3d(), corners, K, PnPConfig(), rng, region, score=0.25)
    assert scored is not None
    assert scored.score == pytest.approx(0.25, abs=1e-6)
    assert scored.region == region
    np.testing.assert_array_equal(scored.corners_2d, corners)
    with recording() as timings:
        assert pose_from_corners(meta.corners_3d(), corners, K, PnPConfig(min_inliers=9), rng, region) is None
    assert timings.pnp_ms > 0.0
