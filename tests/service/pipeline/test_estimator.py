"""PoseEstimator end to end with an oracle network (ideal target heatmaps for a known pose): the stages composed."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service import heatmaps
from service.geometry import quat_wxyz_to_R
from service.metadata import ModelMetadata
from service.patches import extract_patches, normalise
from service.pipeline.config import DEFAULT, PAPER, PipelineConfig
from service.pipeline.detect import Detector
from service.pipeline.estimator import PoseEstimator
from service.pipeline.propose import GlobalMaxima, Proposer, UniformSampler
from service.pipeline.refine import Refiner
from service.pipeline.types import Detection, PredictOutputError, Region
from tests.service.pipeline.oracles import (
    MEAN,
    STD,
    H,
    Oracle,
    W,
    assert_pose_close,
    box_mesh,
    centred_region,
    coordinate_image,
    linemod_meta,
    patch_centres,
    target_heatmaps,
    true_pose,
    uniform_predict,
)


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    return true_pose()


def test_test_helpers_decode_patch_centres() -> None:
    meta = linemod_meta()
    centres = np.array([[0, 0], [639, 479], [300, 260], [256, 256]])
    x = normalise(extract_patches(coordinate_image(), centres, meta.patch_size), MEAN, STD)
    np.testing.assert_array_equal(patch_centres(x, meta), centres)


def test_the_estimator_is_its_stages() -> None:
    meta = linemod_meta()
    paper = PoseEstimator(meta, uniform_predict)
    assert paper.meta is meta
    assert paper.config == PAPER
    assert isinstance(paper.detector, Detector)
    assert isinstance(paper.proposer, Proposer)
    assert isinstance(paper.proposer.sampler, UniformSampler)
    assert isinstance(paper.proposer.pose_rule, GlobalMaxima)
    assert paper.proposer.aggregation is heatmaps.MEAN
    assert paper.grid is paper.proposer.grid
    assert (paper.rescaler, paper.refiner) == (None, None)  # the paper's single pass
    refining = PoseEstimator(meta, uniform_predict, PipelineConfig(refine=True), box_mesh(meta))
    assert isinstance(refining.refiner, Refiner)
    assert refining.rescaler is None
    with pytest.raises(ValueError, match="calibration"):  # the service's preset needs a calibrated model
        PoseEstimator(meta, uniform_predict, DEFAULT, box_mesh(meta))


def test_estimate_with_given_region_recovers_pose(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    est = PoseEstimator(meta, oracle)
    region = centred_region(meta, R, t)
    results, timings = est.estimate(coordinate_image(), region=region, seed=3)
    assert len(results) == 1
    res = results[0]
    assert_pose_close(res, R, t)
    assert res.region == region
    assert res.inliers == 8
    np.testing.assert_allclose(res.corners_2d, oracle.corners_xy, atol=0.4)
    assert oracle.calls == [64]  # one batch of num_patches, no detection pass
    assert timings.detect_ms == 0.0
    np.testing.assert_allclose(quat_wxyz_to_R(res.quat_wxyz), res.R_m2c, atol=1e-9)
    assert res.quat_wxyz[0] >= 0


def test_estimate_with_detection_in_the_loop(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    est = PoseEstimator(meta, oracle, PipelineConfig(max_patches_per_call=300))
    dets = est.detect(coordinate_image())
    assert len(dets) == 1
    det = dets[0]
    assert isinstance(det, Detection)
    centre = oracle.corners_xy.mean(axis=0)
    assert np.linalg.norm(np.asarray(det.centre_xy) - centre) < 12.0
    assert det.score > est.config.detect_threshold
    assert det.region.w == det.region.h == meta.region_size_px
    assert abs(det.region.x + det.region.w / 2 - det.centre_xy[0]) <= 0.5
    assert abs(det.region.y + det.region.h / 2 - det.centre_xy[1]) <= 0.5
    assert max(oracle.calls) <= 300  # sliding window went through predict in chunks

    oracle.calls.clear()
    results, timings = est.estimate(coordinate_image(), seed=5)
    assert len(results) == 1
    assert_pose_close(results[0], R, t)
    assert results[0].region == det.region
    assert sum(oracle.calls) == 1200 + 64  # 40 x 30 windows at 16 px, then one region
    assert timings.detect_ms > 0.0


class ClutterOracle(Oracle):
    """The oracle plus background clutter around ``clutter_xy``: patches within 40 px of it put ``gain`` x a
    target's mass at corners scattered up to 30 px around it, a different scatter per patch (a hash of the centre),
    so the clutter outscores the object in detection while its patches agree on no corner."""

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, clutter_xy: tuple[float, float]) -> None:
        super().__init__(meta, R, t)
        self.clutter_xy = np.asarray(clutter_xy, dtype=np.float64)

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        out = super().__call__(patches)
        centres = patch_centres(patches, self.meta)
        for i in np.flatnonzero(np.abs(centres - self.clutter_xy).max(axis=1) <= 40):
            scatter = np.random.default_rng(int(centres[i, 0]) * 1000 + int(centres[i, 1])).uniform(-30, 30, (8, 2))
            out[i] = 2.0 * target_heatmaps(centres[i : i + 1], self.clutter_xy + scatter, self.meta)[0]
        return out


def test_detection_candidates_are_ranked_by_pose_score(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = ClutterOracle(meta, R, t, clutter_xy=(140.0, 360.0))
    paper = PoseEstimator(meta, oracle)
    dets = paper.detect(coordinate_image(), max_instances=3)
    assert len(dets) == 2
    assert np.abs(np.asarray(dets[0].centre_xy) - oracle.clutter_xy).max() < 20  # the clutter scores first
    assert np.abs(np.asarray(dets[1].centre_xy) - oracle.corners_xy.mean(axis=0)).max() < 20
    (wrong,), _ = paper.estimate(coordinate_image(), seed=1)
    assert wrong.region == dets[0].region
    ranked = PoseEstimator(meta, oracle, PipelineConfig(detect_candidates=3))
    (best,), _ = ranked.estimate(coordinate_image(), seed=1)
    assert best.region == dets[1].region
    assert_pose_close(best, R, t)
    assert best.score > 0.2 > 0.01 > wrong.score  # the clutter's patches agree on no corner
    both, _ = ranked.estimate(coordinate_image(), seed=1, max_instances=2)
    assert [p.region for p in both] == [dets[1].region, dets[0].region]  # best pose score first
    given, _ = ranked.estimate(coordinate_image(), region=dets[0].region, seed=1)  # a given region is kept
    assert [p.region for p in given] == [dets[0].region]


def test_uniform_network_detects_nothing_and_returns_no_pose() -> None:
    est = PoseEstimator(linemod_meta(), uniform_predict)
    assert est.detect(coordinate_image()) == []
    results, _ = est.estimate(coordinate_image(), seed=0)
    assert results == []


def test_same_seed_same_result(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    est = PoseEstimator(meta, Oracle(meta, R, t, uniform_fraction=0.5), PipelineConfig(num_patches=32))
    region = centred_region(meta, R, t)
    a, _ = est.estimate(coordinate_image(), region=region, seed=11)
    b, _ = est.estimate(coordinate_image(), region=region, seed=11)
    assert len(a) == len(b) == 1
    np.testing.assert_array_equal(a[0].R_m2c, b[0].R_m2c)
    np.testing.assert_array_equal(a[0].t_m2c, b[0].t_m2c)
    np.testing.assert_array_equal(a[0].corners_2d, b[0].corners_2d)
    assert a[0].score == b[0].score


def test_wrong_predict_output_is_a_typed_error() -> None:
    meta = linemod_meta()
    est = PoseEstimator(meta, lambda x: np.zeros((len(x), 8, 32, 32), np.float32))
    with pytest.raises(PredictOutputError):
        est.estimate(coordinate_image(), region=Region(200, 150, 160, 160), seed=0)
    nan = PoseEstimator(meta, lambda x: np.full((len(x), 8, 64, 64), np.nan, np.float32))
    with pytest.raises(PredictOutputError):
        nan.estimate(coordinate_image(), region=Region(200, 150, 160, 160), seed=0)
    with pytest.raises(PredictOutputError):
        nan.detect(coordinate_image())


def test_invalid_configuration_and_inputs_are_rejected() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="multiple"):
        PoseEstimator(meta, uniform_predict, PipelineConfig(detect_stride_px=6))
    with pytest.raises(ValueError, match="invalid pipeline config"):  # refused by the config itself
        PipelineConfig(detect_candidates=0)
    est = PoseEstimator(meta, uniform_predict)
    with pytest.raises(ValueError, match="uint8"):
        est.estimate(np.zeros((H, W), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        est.detect(np.zeros((H, W, 3), np.float32))  # type: ignore[arg-type]


class StopError(Exception):
    """What the test's cancellation hook raises."""


@pytest.mark.parametrize(("allowed", "patches", "refined"), [(0, 0, 0), (1, 1200, 0), (2, 1264, 0), (3, 1264, 1)])
def test_the_cancel_hook_runs_before_each_stage_and_ends_the_call(
    pose: tuple[NDArray, NDArray], allowed: int, patches: int, refined: int
) -> None:
    """``cancel`` is called before detection, each region's pose and each refinement; what it raises ends the call
    there (no further patch reaches the network, no refinement runs)."""
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    est = PoseEstimator(meta, oracle, PipelineConfig(refine=True), box_mesh(meta))
    refine, refinements = est.refiner, []
    assert refine is not None
    est.refiner = lambda *a: refinements.append(1) or refine(*a)  # type: ignore[assignment,func-returns-value]
    checks: list[int] = []

    def cancel() -> None:
        checks.append(1)
        if len(checks) > allowed:
            raise StopError

    if allowed < 3:
        with pytest.raises(StopError):
            est.estimate(coordinate_image(), seed=0, cancel=cancel)
    else:
        assert len(est.estimate(coordinate_image(), seed=0, cancel=cancel)[0]) == 1
    assert sum(oracle.calls) == patches  # 40 x 30 windows, then the region's 64 patches
    assert len(refinements) == refined
    assert len(checks) == min(allowed + 1, 3)
