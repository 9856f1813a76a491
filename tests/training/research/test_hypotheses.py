"""Local maxima per corner, heatmap support and the pose from many corner hypotheses, and the ``"multi"`` pose rule
in the estimator (training/research/hypotheses.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import bbox_corners, project, quat_wxyz_to_R, rotation_angle_deg
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import MEAN, find_peaks
from service.metadata import CornerNoise
from service.model import OnnxModel
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import Components, PoseEstimator
from service.pipeline.propose import GlobalMaxima
from service.pnp import PnPConfig, PnPError, solve_pnp
from service.sampling import random_centres
from tests.onnx_fixture import LINEMOD_CAMERA, build_fixture_model
from tests.service.pipeline.oracles import (
    OccludedOracle,
    Oracle,
    assert_pose_close,
    centred_region,
    coordinate_image,
    linemod_meta,
    true_pose,
    uniform_predict,
)
from training.research.hypotheses import (
    SUPPORT_TIE,
    MultiHypotheses,
    NoCandidatePoseError,
    check_hypothesis_params,
    heatmap_support,
    local_maxima,
    pose_from_hypotheses,
)

SHAPE = (30, 40)
CANVAS = Canvas(origin_xy=(-8, 12), shape=SHAPE, scale_px=4)


def blob(shape: tuple[int, int], r0: float, c0: float, amplitude: float = 1.0, sigma: float = 1.2) -> NDArray:
    """A sampled isotropic Gaussian ``(R, C)`` centred on the fractional cell ``(r0, c0)``."""
    r = np.arange(shape[0])[:, None]
    c = np.arange(shape[1])[None, :]
    return amplitude * np.exp(-0.5 * ((r - r0) ** 2 + (c - c0) ** 2) / sigma**2)


def test_two_blobs_give_two_hypotheses_best_first_refined_to_their_centres() -> None:
    v = np.stack(
        [
            blob(SHAPE, 10.3, 12.6) + blob(SHAPE, 20.2, 30.7, 0.6),
            blob(SHAPE, 5.4, 8.2, 0.5) + blob(SHAPE, 22.7, 25.1, 0.9),  # the stronger blob second in row order
        ]
    )
    h = local_maxima(v, CANVAS, max_per_corner=3, min_ratio=0.3, nms_radius_cells=2)
    np.testing.assert_array_equal(h.corner, [0, 0, 1, 1])
    np.testing.assert_array_equal(h.rank, [0, 1, 0, 1])
    np.testing.assert_array_equal(h.counts, [2, 2])
    np.testing.assert_array_equal(h.best, [0, 2])
    np.testing.assert_allclose(h.rc, [[10.3, 12.6], [20.2, 30.7], [22.7, 25.1], [5.4, 8.2]], atol=1e-6)
    np.testing.assert_allclose(h.xy, CANVAS.cell_to_image(h.rc), atol=1e-12)
    np.testing.assert_array_equal(h.cell, np.rint(h.rc))
    assert h.refined.all()
    assert h.value[0] > h.value[1]
    assert h.value[2] > h.value[3]


def test_nms_radius_is_respected() -> None:
    v = (blob(SHAPE, 10, 10, sigma=1.0) + blob(SHAPE, 10, 13, 0.8, sigma=1.0))[None]  # peaks 3 cells apart
    assert local_maxima(v, CANVAS, 5, 0.0, nms_radius_cells=2).counts[0] == 2
    one = local_maxima(v, CANVAS, 5, 0.0, nms_radius_cells=3)
    np.testing.assert_array_equal(one.cell, [[10, 10]])
    # on a rough canvas every kept cell dominates its window and kept cells are more than r apart
    rng = np.random.default_rng(0)
    rough = rng.random((4, *SHAPE))
    for radius in (1, 2, 4):
        h = local_maxima(rough, CANVAS, 50, 0.0, radius)
        for k in range(4):
            cells = h.cell[h.corner == k]
            for r, c in cells:
                window = rough[k, max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1]
                assert rough[k, r, c] == window.max()
            gap = np.abs(cells[:, None, :] - cells[None, :, :]).max(axis=2)
            assert (gap[~np.eye(len(cells), dtype=bool)] > radius).all()
            assert (np.diff(h.value[h.corner == k]) <= 0).all()


def test_min_ratio_and_max_per_corner_are_respected() -> None:
    v = (blob(SHAPE, 5, 5) + blob(SHAPE, 15, 20, 0.5) + blob(SHAPE, 25, 35, 0.2))[None]
    assert local_maxima(v, CANVAS, 3, 0.1, 2).counts[0] == 3
    assert local_maxima(v, CANVAS, 3, 0.3, 2).counts[0] == 2
    assert local_maxima(v, CANVAS, 3, 0.6, 2).counts[0] == 1
    best_two = local_maxima(v, CANVAS, 2, 0.1, 2)
    np.testing.assert_array_equal(best_two.cell, [[5, 5], [15, 20]])
    assert local_maxima(v, CANVAS, 3, 0.5 * (1 + 1e-9), 2).counts[0] == 1  # the ratio is a ">=" test


def test_first_hypothesis_is_find_peaks_peak() -> None:
    grid = HeatmapGrid(64, 64, 4)
    rng = np.random.default_rng(4)
    centres = random_centres((220, 220, 160, 160), (640, 480), 48, grid, rng)
    canvas = Canvas.covering(centres, grid)
    hm = rng.random((48, 8, 64, 64), dtype=np.float32) ** 8  # rough, multimodal maps
    agg = MEAN(hm, canvas.placement(centres, grid), canvas.shape)
    edge = np.zeros((3, 5, 6))
    edge[0] = blob((5, 6), 2.2, -0.4)  # maximum on the border
    edge[1] = -1.0  # no positive evidence
    edge[1, 2, 3] = -0.5
    edge[2] = 0.25  # a plateau
    cases: list[tuple[NDArray[np.floating], Canvas]] = [(agg, canvas), (edge, Canvas((0, 0), (5, 6), 4))]
    for values, cv in cases:
        peaks = find_peaks(values, cv)
        h = local_maxima(values, cv, 3, 0.3, 2)
        best = h.best
        np.testing.assert_array_equal(h.xy[best], peaks.xy)
        np.testing.assert_array_equal(h.rc[best], peaks.rc)
        np.testing.assert_array_equal(h.cell[best], peaks.cell)
        np.testing.assert_array_equal(h.value[best], peaks.value)
        np.testing.assert_array_equal(h.refined[best], peaks.refined)
    h = local_maxima(edge, Canvas((0, 0), (5, 6), 4), 3, 0.3, 2)
    assert h.counts[1] == 1  # a non-positive channel keeps only its global maximum


def test_heatmap_support() -> None:
    v = np.stack([blob(SHAPE, 10.3, 12.6) + blob(SHAPE, 20, 30, 0.5), blob(SHAPE, 4, 5), -np.ones(SHAPE)])
    cells = np.array([[10, 13], [4, 5], [4, 5]])
    s = heatmap_support(v, CANVAS, CANVAS.cell_to_image(cells))
    np.testing.assert_allclose(s, [1.0, 1.0, 0.0])  # 1 at the argmax cells; no positive evidence: 0
    refined = find_peaks(v, CANVAS).xy
    assert (heatmap_support(v, CANVAS, refined)[:2] > 0.9).all()
    far = CANVAS.cell_to_image([[25.0, 3.0], [25.0, 35.0], [0.0, 0.0]])
    assert (heatmap_support(v, CANVAS, far) < 1e-3).all()
    second = heatmap_support(v, CANVAS, CANVAS.cell_to_image([[20, 30], [4, 5], [4, 5]]))
    assert second[0] == pytest.approx(0.5 / v[0].max(), rel=1e-6)
    # bilinear between cell centres, 0 outside the canvas
    mid = heatmap_support(v, CANVAS, CANVAS.cell_to_image(np.array([[10.5, 12.25], [4, 5], [4, 5]])))
    block = v[0, 10:12, 12:14]
    want = (block[0, 0] * 0.75 + block[0, 1] * 0.25 + block[1, 0] * 0.75 + block[1, 1] * 0.25) / 2 / v[0].max()
    assert mid[0] == pytest.approx(want, rel=1e-9)
    outside = heatmap_support(v, CANVAS, CANVAS.cell_to_image(np.array([[-0.01, 5], [4, 39.5], [30, 5]])))
    np.testing.assert_array_equal(outside, 0.0)
    with pytest.raises(ValueError, match="finite"):
        heatmap_support(v, CANVAS, np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="shape"):
        heatmap_support(v, CANVAS, np.zeros((2, 2)))


def test_invalid_parameters_are_rejected() -> None:
    v = blob(SHAPE, 5, 5)[None]
    for args, what in [((0, 0.3, 2), "max_per_corner"), ((3, -0.1, 2), "min_ratio"), ((3, 1.5, 2), "min_ratio")]:
        with pytest.raises(ValueError, match=what):
            check_hypothesis_params(*args)
        with pytest.raises(ValueError, match=what):
            local_maxima(v, CANVAS, *args)
    with pytest.raises(ValueError, match="nms_radius_cells"):
        local_maxima(v, CANVAS, 3, 0.3, 0)
    with pytest.raises(ValueError, match="shape"):
        local_maxima(v[:, :20], CANVAS, 3, 0.3, 2)
    with pytest.raises(ValueError, match="finite"):
        local_maxima(np.full_like(v, np.nan), CANVAS, 3, 0.3, 2)


K_CAM = LINEMOD_CAMERA.K()
BOX = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
R_TRUE = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
T_TRUE = np.array([40.0, -25.0, 800.0])
UV_TRUE = project(BOX, K_CAM, R_TRUE, T_TRUE)
POSE_CANVAS = Canvas(origin_xy=(120, 40), shape=(110, 110), scale_px=4)


def occluded_canvas(num_wrong: int, seed: int) -> tuple[NDArray, NDArray[np.int64]]:
    """Canvas ``(8, R, C)`` of the true pose where ``num_wrong`` corners' strongest blob is a wrong mode.

    Every corner gets its true blob and a second blob 30-50 px away in a random direction: for the
    ``num_wrong`` corners the second blob is the strongest (1.0 against 0.7), for the others a weak
    distractor (0.35), so wrong modes are mutually inconsistent.
    """
    rng = np.random.default_rng(seed)
    wrong = rng.choice(8, num_wrong, replace=False)
    v = np.full((8, *POSE_CANVAS.shape), 1e-4)
    for k in range(8):
        angle, dist = rng.uniform(0, 2 * np.pi), rng.uniform(30, 50)
        other = UV_TRUE[k] + dist * np.array([np.cos(angle), np.sin(angle)])
        for xy, amplitude in [(UV_TRUE[k], 0.7 if k in wrong else 1.0), (other, 1.0 if k in wrong else 0.35)]:
            r0, c0 = POSE_CANVAS.image_to_cell(xy[None])[0]
            v[k] += blob(POSE_CANVAS.shape, r0, c0, amplitude)
    return v, wrong


@pytest.mark.parametrize(("num_wrong", "min_inliers"), [(3, 6), (4, 5)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multi_recovers_the_pose_the_global_maxima_miss(num_wrong: int, min_inliers: int, seed: int) -> None:
    v, wrong = occluded_canvas(num_wrong, seed)
    pnp = PnPConfig(min_inliers=min_inliers)
    peaks = find_peaks(v, POSE_CANVAS)
    assert (np.linalg.norm(peaks.xy[wrong] - UV_TRUE[wrong], axis=1) > 25).all()  # the wrong modes won
    # the global rule: RANSAC on the 8 global maxima cannot reach the consensus, or finds a wrong pose
    try:
        g = solve_pnp(BOX, peaks.xy, K_CAM, pnp, seed=0)
    except PnPError:
        pass
    else:
        assert rotation_angle_deg(g.R_m2c, R_TRUE) > 5.0
    hyps = local_maxima(v, POSE_CANVAS, 3, 0.3, 2)
    got = pose_from_hypotheses(BOX, hyps, v, POSE_CANVAS, K_CAM, pnp, seed=0)
    assert got.candidate == "multi"
    assert rotation_angle_deg(got.result.R_m2c, R_TRUE) < 1.0
    assert np.linalg.norm(project(BOX, K_CAM, got.result.R_m2c, got.result.t_m2c) - UV_TRUE, axis=1).max() < 1.0
    assert got.result.inliers.shape == (8,)
    assert got.result.inliers.all()
    assert got.result.reprojection_error_px < 0.1
    np.testing.assert_allclose(got.corners_2d, UV_TRUE, atol=0.05)  # the true (second) blob of the wrong corners
    right = np.setdiff1d(np.arange(8), wrong)
    assert (got.support[right] > 0.8).all()  # bilinear between cells: a little under 1 at a sampled peak
    assert ((got.support[wrong] > 0.55) & (got.support[wrong] < 0.72)).all()  # the 0.7 blobs
    assert got.mean_support["multi"] == pytest.approx(got.support.mean())
    assert got.mean_support.get("global", 0.0) < got.mean_support["multi"]


def test_a_tie_in_support_goes_to_the_candidate_with_more_inlier_corners() -> None:
    v, wrong = occluded_canvas(3, 0)  # 3 wrong maxima of 8: RANSAC on the global maxima rejects them itself
    g = solve_pnp(BOX, find_peaks(v, POSE_CANVAS).xy, K_CAM, PnPConfig(), seed=0)
    assert rotation_angle_deg(g.R_m2c, R_TRUE) < 0.1
    assert g.inliers.sum() == 5
    got = pose_from_hypotheses(BOX, local_maxima(v, POSE_CANVAS, 3, 0.3, 2), v, POSE_CANVAS, K_CAM, PnPConfig())
    assert abs(got.mean_support["global"] - got.mean_support["multi"]) < SUPPORT_TIE  # the same pose twice
    assert got.candidate == "multi"
    assert got.result.inliers.all()
    np.testing.assert_allclose(got.corners_2d[wrong], UV_TRUE[wrong], atol=0.05)


def test_one_hypothesis_per_corner_is_the_global_pose_and_failures_are_typed() -> None:
    v, _ = occluded_canvas(0, 3)
    single = local_maxima(v, POSE_CANVAS, 1, 0.3, 2)
    got = pose_from_hypotheses(BOX, single, v, POSE_CANVAS, K_CAM, PnPConfig(), seed=7)
    want = solve_pnp(BOX, find_peaks(v, POSE_CANVAS).xy, K_CAM, PnPConfig(), seed=7)
    assert got.candidate == "global"
    assert list(got.mean_support) == ["global"]  # no multi solve to run
    np.testing.assert_array_equal(got.result.R_m2c, want.R_m2c)
    np.testing.assert_array_equal(got.result.t_m2c, want.t_m2c)
    np.testing.assert_array_equal(got.result.inliers, want.inliers)
    assert (got.support > 0.9).all()  # each projection on its (sub-cell) peak
    # the true pose is also the multi solve's; either way the pose is right when the maxima are
    hyps = local_maxima(v, POSE_CANVAS, 3, 0.2, 2)
    np.testing.assert_array_equal(hyps.counts, 2)  # the true blob and a weak (0.35) distractor
    both = pose_from_hypotheses(BOX, hyps, v, POSE_CANVAS, K_CAM, PnPConfig(), seed=7)
    assert set(both.mean_support) == {"global", "multi"}
    assert rotation_angle_deg(both.result.R_m2c, R_TRUE) < 0.1
    with pytest.raises(NoCandidatePoseError, match=r"global: .*; multi: ") as err:
        pose_from_hypotheses(BOX, hyps, v, POSE_CANVAS, K_CAM, PnPConfig(min_inliers=9))
    assert isinstance(err.value, PnPError)
    with pytest.raises(ValueError, match="3D corners"):
        pose_from_hypotheses(BOX[:6], single, v, POSE_CANVAS, K_CAM, PnPConfig())


# --- the "multi" pose rule in the estimator ---------------------------------------------------------------------


def multi(max_hypotheses: int = 3, min_ratio: float = 0.3, nms_cells: int = 2) -> Components:
    return Components(pose_rule=MultiHypotheses.factory(max_hypotheses, min_ratio, nms_cells))


def test_pose_rule_global_is_the_default_and_multi_with_one_hypothesis_is_the_same() -> None:
    meta = linemod_meta()
    R, t = true_pose()
    oracle = Oracle(meta, R, t, uniform_fraction=0.5)
    region = centred_region(meta, R, t)
    assert Components().pose_rule is GlobalMaxima
    assert isinstance(PoseEstimator(meta, oracle).proposer.pose_rule, GlobalMaxima)
    runs = [
        PoseEstimator(meta, oracle, components=c).estimate(coordinate_image(), region=region, seed=4)[0]
        for c in (Components(), Components(pose_rule=GlobalMaxima), multi(max_hypotheses=1))
    ]
    (ref,) = runs[0]
    assert_pose_close(ref, R, t)
    for (res,) in runs[1:]:
        np.testing.assert_array_equal(res.R_m2c, ref.R_m2c)
        np.testing.assert_array_equal(res.t_m2c, ref.t_m2c)
        np.testing.assert_array_equal(res.corners_2d, ref.corners_2d)
        assert (res.score, res.inliers, res.region) == (ref.score, ref.inliers, ref.region)


def test_multi_rule_recovers_the_pose_the_global_maxima_miss() -> None:
    meta = linemod_meta()
    R, t = true_pose()
    oracle = OccludedOracle(meta, R, t, decoyed=[0, 3, 5, 6], fraction=0.3, gain=4.5)
    region = centred_region(meta, R, t)
    glob, _ = PoseEstimator(meta, oracle).estimate(coordinate_image(), region=region, seed=1)
    multi_est = PoseEstimator(meta, oracle, components=multi())
    assert isinstance(multi_est.proposer.pose_rule, MultiHypotheses)
    (found,), timings = multi_est.estimate(coordinate_image(), region=region, seed=1)
    # the 8 global maxima: the 4 decoys won, so RANSAC's best consensus is a wrong pose
    (wrong,) = glob
    assert np.linalg.norm(wrong.corners_2d[[0, 3, 5, 6]] - oracle.decoys[[0, 3, 5, 6]], axis=1).max() < 2.0
    assert rotation_angle_deg(wrong.R_m2c, R) > 5.0
    assert_pose_close(found, R, t)
    assert rotation_angle_deg(found.R_m2c, R) < 1.0
    np.testing.assert_allclose(found.corners_2d, oracle.corners_xy, atol=1.0)  # the true, lower, modes
    assert found.inliers == 8
    assert timings.pnp_ms > 0.0
    # the same heatmap agreement (the global peaks' PeakScore), but the right pose explains its corners rigidly
    assert found.score > 2 * wrong.score


def test_multi_rule_runs_end_to_end_with_the_onnx_fixture(tmp_path: Path) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path))
    img = np.zeros((240, 320, 3), dtype=np.uint8)
    img[90:150, 130:190] = 255
    glob, _ = PoseEstimator(model.meta, model.predict).estimate(img, seed=0)
    found, timings = PoseEstimator(model.meta, model.predict, components=multi()).estimate(img, seed=0)
    assert len(found) == len(glob) == 1
    res = found[0]
    assert res.region == glob[0].region
    assert res.score == glob[0].score
    assert res.corners_2d.shape == (8, 2)
    assert np.isfinite(res.corners_2d).all()
    assert 5 <= res.inliers <= 8
    assert np.isfinite(res.R_m2c).all()
    assert res.t_m2c[2] > 0
    assert timings.pnp_ms > 0.0


def test_invalid_hypothesis_settings_are_rejected() -> None:
    meta = linemod_meta()
    for settings, what in [
        ({"max_hypotheses": 0}, "max_per_corner"),
        ({"min_ratio": 1.5}, "min_ratio"),
        ({"nms_cells": 0}, "nms_radius_cells"),
    ]:
        with pytest.raises(ValueError, match=what):
            multi(**settings)  # type: ignore[arg-type]
    rule = MultiHypotheses.factory()(meta.corners_3d(), PnPConfig(), None)
    assert (rule.max_hypotheses, rule.min_ratio, rule.nms_cells) == (3, 0.3, 2)
    PoseEstimator(meta, uniform_predict, PipelineConfig(), components=multi())


def test_multi_rule_is_not_reweighted_by_a_corner_noise_model_and_drops_a_failed_region() -> None:
    meta = linemod_meta()
    R, t = true_pose()
    noise = CornerNoise(median_error_px=(12.0, 6.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0), measured_on="test", n_poses=10)
    noisy = meta.model_copy(update={"corner_noise": noise})
    region = centred_region(meta, R, t)
    oracle = Oracle(meta, R, t, uniform_fraction=0.5)
    plain, _ = PoseEstimator(meta, oracle, components=multi()).estimate(coordinate_image(), region=region, seed=4)
    weighted, _ = PoseEstimator(noisy, oracle, PipelineConfig(weighted_pnp=True), components=multi()).estimate(
        coordinate_image(), region=region, seed=4
    )
    np.testing.assert_array_equal(weighted[0].t_m2c, plain[0].t_m2c)
    strict = PoseEstimator(meta, oracle, PipelineConfig(pnp=PnPConfig(min_inliers=9)), components=multi())
    found, timings = strict.estimate(coordinate_image(), region=region, seed=4)
    assert found == []
    assert timings.pnp_ms > 0.0
