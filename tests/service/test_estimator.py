"""End-to-end behaviour of PoseEstimator with an oracle network (ideal target heatmaps for a known pose)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from service.estimator import (
    Detection,
    EstimatorConfig,
    PoseEstimator,
    PoseResult,
    PredictOutputError,
    Region,
    Timings,
)
from service.geometry import bbox_corners, diameter, project, quat_wxyz_to_R, rotation_angle_deg
from service.grid import HeatmapGrid
from service.heatmaps import UnknownAggregationError
from service.metadata import ModelMetadata
from service.model import OnnxModel
from service.patches import extract_patches, normalise
from service.ply import TriangleMesh
from service.pnp import PnPConfig
from service.refine import RefineConfig, camera_axes_rotation
from service.sampling import random_centres
from service.silhouette import Window, coverage, projected_vertices
from tests.onnx_fixture import BOX_FACES, build_fixture_model, fixture_metadata

W, H = 640, 480
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def linemod_meta() -> ModelMetadata:
    """A LineMOD-like model: 120 x 90 x 80 mm box, 64x64 heatmaps at 4 px per cell, 32 px patches."""
    corners = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
    return fixture_metadata(
        "box",
        architecture="oracle",
        mean=MEAN,
        std=STD,
        sigma_px=4.0,
        corners_3d_mm=tuple((float(a), float(b), float(c)) for a, b, c in corners),
        diameter_mm=diameter(corners),
    )


def coordinate_image() -> NDArray[np.uint8]:
    """An image whose pixel values encode their own coordinates, so the oracle can locate a patch."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([x & 255, y & 255, (x >> 8) + 16 * (y >> 8)], axis=-1).astype(np.uint8)


def patch_centres(patches: NDArray[np.float32], meta: ModelMetadata) -> NDArray[np.int64]:
    """Decode the centre pixel ``(x, y)`` of normalised patches ``(N, 3, P, P)`` of :func:`coordinate_image`."""
    c = meta.patch_size // 2
    px = patches[:, :, c, c] * np.asarray(STD, np.float32) + np.asarray(MEAN, np.float32)
    v = np.rint(px * 255.0).astype(np.int64)
    return np.stack([v[:, 0] + 256 * (v[:, 2] % 16), v[:, 1] + 256 * (v[:, 2] // 16)], axis=1)


def target_heatmaps(centres: NDArray[np.int64], corners_xy: NDArray[np.float64], meta: ModelMetadata) -> NDArray:
    """Ideal targets ``(N, 8, h, w)``: unit-mass Gaussians (std ``sigma_px``) at each corner's offset."""
    grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
    sigma = meta.sigma_px / meta.heatmap_scale_px
    n = len(centres)
    off = corners_xy[None, :, :] - centres[:, None, :].astype(np.float64)  # (N, 8, 2)
    rc = grid.offset_to_cell(off.reshape(-1, 2)).reshape(n, 8, 2)
    gr = np.exp(-0.5 * ((np.arange(grid.height)[None, None, :] - rc[:, :, 0:1]) / sigma) ** 2)
    gc = np.exp(-0.5 * ((np.arange(grid.width)[None, None, :] - rc[:, :, 1:2]) / sigma) ** 2)
    return (gr[:, :, :, None] * gc[:, :, None, :] / (2.0 * np.pi * sigma**2)).astype(np.float32)


class Oracle:
    """A perfect network for one known pose.

    With ``uniform_fraction=None`` patches centred on the object (the hull of the projected corners)
    get the ideal targets and all others uniform maps; with a fraction, that fraction of all patches
    (chosen by a hash of the centre) gets uniform maps and the rest the ideal targets.
    """

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, uniform_fraction: float | None = None) -> None:
        self.meta = meta
        self.corners_xy = project(meta.corners_3d(), meta.camera.K(), R, t)
        self.hull = cv2.convexHull(self.corners_xy.astype(np.float32))
        self.uniform_fraction = uniform_fraction
        self.calls: list[int] = []

    def on_object(self, centres: NDArray[np.int64]) -> NDArray[np.bool_]:
        return np.array([cv2.pointPolygonTest(self.hull, (float(x), float(y)), False) >= 0 for x, y in centres])

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        self.calls.append(len(patches))
        m = self.meta
        centres = patch_centres(patches, m)
        out = target_heatmaps(centres, self.corners_xy, m)
        if self.uniform_fraction is None:
            informative = self.on_object(centres)
        else:  # deterministic in the centre, so the same patch always gets the same answer
            informative = (
                (centres[:, 0] * 73856093) ^ (centres[:, 1] * 19349663)
            ) % 1000 >= 1000 * self.uniform_fraction
        out[~informative] = 1.0 / (m.heatmap_height * m.heatmap_width)
        return out


def uniform_predict(patches: NDArray[np.float32]) -> NDArray[np.float32]:
    return np.full((len(patches), 8, 64, 64), 1.0 / 4096, dtype=np.float32)


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    R = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
    t = np.array([40.0, -25.0, 800.0])
    return R, t


def centred_region(meta: ModelMetadata, R: NDArray, t: NDArray) -> Region:
    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    s = meta.region_size_px
    return Region(x=round(cx - s / 2), y=round(cy - s / 2), w=s, h=s)


def assert_pose_close(result: PoseResult, R: NDArray, t: NDArray) -> None:
    assert rotation_angle_deg(result.R_m2c, R) < 2.0
    assert np.linalg.norm(result.t_m2c - t) < 0.01 * np.linalg.norm(t)


def test_test_helpers_decode_patch_centres() -> None:
    meta = linemod_meta()
    centres = np.array([[0, 0], [639, 479], [300, 260], [256, 256]])
    x = normalise(extract_patches(coordinate_image(), centres, meta.patch_size), MEAN, STD)
    np.testing.assert_array_equal(patch_centres(x, meta), centres)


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
    est = PoseEstimator(meta, oracle, EstimatorConfig(max_patches_per_call=300))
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
    ranked = PoseEstimator(meta, oracle, EstimatorConfig(detect_candidates=3))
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
    est = PoseEstimator(meta, Oracle(meta, R, t, uniform_fraction=0.5), EstimatorConfig(num_patches=32))
    region = centred_region(meta, R, t)
    a, _ = est.estimate(coordinate_image(), region=region, seed=11)
    b, _ = est.estimate(coordinate_image(), region=region, seed=11)
    assert len(a) == len(b) == 1
    np.testing.assert_array_equal(a[0].R_m2c, b[0].R_m2c)
    np.testing.assert_array_equal(a[0].t_m2c, b[0].t_m2c)
    np.testing.assert_array_equal(a[0].corners_2d, b[0].corners_2d)
    assert a[0].score == b[0].score


def test_pose_score_rises_with_patch_agreement(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    region = centred_region(meta, R, t)
    scores = []
    for fraction in (0.75, 0.5, 0.25, 0.0):
        est = PoseEstimator(meta, Oracle(meta, R, t, uniform_fraction=fraction), EstimatorConfig(num_patches=128))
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
    est = PoseEstimator(meta, Oracle(meta, R, t), EstimatorConfig(pnp=PnPConfig(min_inliers=9)))
    results, timings = est.estimate(coordinate_image(), region=centred_region(meta, R, t), seed=0)
    assert results == []
    assert timings.pnp_ms > 0.0


def test_explicit_intrinsics_are_used(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    est = PoseEstimator(meta, Oracle(meta, R, t))
    K2 = meta.camera.K().copy()
    K2[0, 0] *= 2.0
    K2[1, 1] *= 2.0
    (res,), _ = est.estimate(coordinate_image(), K=K2, region=centred_region(meta, R, t), seed=1)
    # the same image points seen with a doubled focal length put the object twice as far away
    assert res.t_m2c[2] == pytest.approx(2.0 * t[2], rel=0.02)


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
    with pytest.raises(UnknownAggregationError):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(aggregation="nope"))
    with pytest.raises(ValueError, match="multiple"):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(detect_stride_px=6))
    with pytest.raises(ValueError, match="invalid estimator config"):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(detect_candidates=0))
    est = PoseEstimator(meta, uniform_predict)
    with pytest.raises(ValueError, match="uint8"):
        est.estimate(np.zeros((H, W), np.uint8))


def test_given_centres_replace_the_sampling(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    seen: list[NDArray[np.int64]] = []

    def recording(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        seen.append(patch_centres(patches, meta))
        return oracle(patches)

    region = centred_region(meta, R, t)
    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    centres = HeatmapGrid(64, 64, 4).snap([[cx + dx, cy + dy] for dx in (-8, 0, 8) for dy in (-8, 0, 8)])
    (res,), _ = PoseEstimator(meta, recording).estimate(coordinate_image(), region=region, seed=0, centres=centres)
    (got,) = seen
    np.testing.assert_array_equal(got, centres)  # exactly the given patches, no random ones
    assert_pose_close(res, R, t)
    assert res.region == region


def test_invalid_given_centres_are_rejected() -> None:
    est = PoseEstimator(linemod_meta(), uniform_predict)
    image, region = coordinate_image(), Region(200, 150, 160, 160)
    with pytest.raises(ValueError, match="need a region"):
        est.estimate(image, centres=np.array([[200, 200]]))
    with pytest.raises(ValueError, match="multiples"):
        est.estimate(image, region=region, centres=np.array([[201, 200]]))
    with pytest.raises(ValueError, match="inside"):
        est.estimate(image, region=region, centres=np.array([[640, 200]]))
    with pytest.raises(ValueError, match="shape"):
        est.estimate(image, region=region, centres=np.zeros((0, 2), np.int64))


class OccludedOracle(Oracle):
    """The oracle where a fraction of the patches (by a hash of the centre, like ``uniform_fraction``) sit on an
    object-like occluder: for the corners in ``decoyed`` they put an overconfident target (``gain`` x) at a
    wrong place ``shift_px`` away, each corner in another direction, so the wrong modes are inconsistent."""

    def __init__(
        self, meta: ModelMetadata, R: NDArray, t: NDArray, decoyed: list[int], fraction: float, gain: float
    ) -> None:
        super().__init__(meta, R, t, uniform_fraction=0.0)
        angles = 2 * np.pi * np.arange(len(decoyed)) / len(decoyed) + 0.4
        self.decoys = self.corners_xy.copy()
        self.decoys[decoyed] += 40.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self.decoyed, self.fraction, self.gain = decoyed, fraction, gain

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        out = super().__call__(patches)
        centres = patch_centres(patches, self.meta)
        occluder = ((centres[:, 0] * 83492791) ^ (centres[:, 1] * 2654435761)) % 1000 < 1000 * self.fraction
        wrong = self.gain * target_heatmaps(centres[occluder], self.decoys, self.meta)
        out[np.ix_(occluder, np.asarray(self.decoyed))] = wrong[:, self.decoyed]
        return out


def test_pose_rule_global_is_the_default_and_multi_with_one_hypothesis_is_the_same(
    pose: tuple[NDArray, NDArray],
) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t, uniform_fraction=0.5)
    region = centred_region(meta, R, t)
    assert EstimatorConfig().pose_rule == "global"
    runs = [
        PoseEstimator(meta, oracle, cfg).estimate(coordinate_image(), region=region, seed=4)[0]
        for cfg in (
            EstimatorConfig(),
            EstimatorConfig(pose_rule="global"),
            EstimatorConfig(pose_rule="multi", max_hypotheses=1),
        )
    ]
    (ref,) = runs[0]
    assert_pose_close(ref, R, t)
    for (res,) in runs[1:]:
        np.testing.assert_array_equal(res.R_m2c, ref.R_m2c)
        np.testing.assert_array_equal(res.t_m2c, ref.t_m2c)
        np.testing.assert_array_equal(res.corners_2d, ref.corners_2d)
        assert (res.score, res.inliers, res.region) == (ref.score, ref.inliers, ref.region)


def test_multi_rule_recovers_the_pose_the_global_maxima_miss(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = OccludedOracle(meta, R, t, decoyed=[0, 3, 5, 6], fraction=0.3, gain=4.5)
    region = centred_region(meta, R, t)
    glob, _ = PoseEstimator(meta, oracle).estimate(coordinate_image(), region=region, seed=1)
    multi_est = PoseEstimator(meta, oracle, EstimatorConfig(pose_rule="multi"))
    (multi,), timings = multi_est.estimate(coordinate_image(), region=region, seed=1)
    # the 8 global maxima: the 4 decoys won, so RANSAC's best consensus is a wrong pose
    (wrong,) = glob
    assert np.linalg.norm(wrong.corners_2d[[0, 3, 5, 6]] - oracle.decoys[[0, 3, 5, 6]], axis=1).max() < 2.0
    assert rotation_angle_deg(wrong.R_m2c, R) > 5.0
    assert_pose_close(multi, R, t)
    assert rotation_angle_deg(multi.R_m2c, R) < 1.0
    np.testing.assert_allclose(multi.corners_2d, oracle.corners_xy, atol=1.0)  # the true, lower, modes
    assert multi.inliers == 8
    assert timings.pnp_ms > 0.0
    # the same heatmap agreement (the global peaks' PeakScore), but the right pose explains its corners rigidly
    assert multi.score > 2 * wrong.score


def test_multi_rule_runs_end_to_end_with_the_onnx_fixture(tmp_path: Path) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path))
    img = np.zeros((240, 320, 3), dtype=np.uint8)
    img[90:150, 130:190] = 255
    glob, _ = PoseEstimator(model.meta, model.predict).estimate(img, seed=0)
    multi, timings = PoseEstimator(model.meta, model.predict, EstimatorConfig(pose_rule="multi")).estimate(img, seed=0)
    assert len(multi) == len(glob) == 1
    res = multi[0]
    assert res.region == glob[0].region
    assert res.score == glob[0].score
    assert res.corners_2d.shape == (8, 2)
    assert np.isfinite(res.corners_2d).all()
    assert 5 <= res.inliers <= 8
    assert np.isfinite(res.R_m2c).all()
    assert res.t_m2c[2] > 0
    assert timings.pnp_ms > 0.0


def test_invalid_pose_rule_and_hypothesis_settings_are_rejected() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="pose rule"):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(pose_rule="best"))
    for cfg, what in [
        (EstimatorConfig(pose_rule="multi", max_hypotheses=0), "max_per_corner"),
        (EstimatorConfig(hypothesis_min_ratio=1.5), "min_ratio"),
        (EstimatorConfig(pose_rule="multi", hypothesis_nms_cells=0), "nms_radius_cells"),
    ]:
        with pytest.raises(ValueError, match=what):
            PoseEstimator(meta, uniform_predict, cfg)


def test_guided_sampling_spends_the_second_half_on_the_object(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    oracle = Oracle(meta, R, t)
    seen: list[NDArray[np.int64]] = []

    def recording(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        seen.append(patch_centres(patches, meta))
        return oracle(patches)

    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    side = 256  # about three times the object: uniform sampling mostly misses it
    region = Region(x=round(cx - side / 2), y=round(cy - side / 2), w=side, h=side)
    est = PoseEstimator(meta, recording, EstimatorConfig(sampling="guided", num_patches=64))
    (res,), _ = est.estimate(coordinate_image(), region=region, seed=5)
    first, second = seen
    assert (len(first), len(second)) == (32, 32)  # the budget split in two predict calls
    on_first, on_second = oracle.on_object(first).mean(), oracle.on_object(second).mean()
    assert on_first < 0.35  # the object covers a small part of the region
    assert on_second > 0.5  # the second pass went where the first found evidence
    kept = first[oracle.on_object(first)]
    assert len(kept) > 0
    cheb = np.abs(second[:, None, :] - kept[None, :, :]).max(axis=2).min(axis=1)
    assert (cheb <= meta.patch_size // 2).all()
    assert_pose_close(res, R, t)


def test_guided_sampling_without_evidence_samples_uniformly_and_is_reproducible() -> None:
    meta = linemod_meta()
    calls: list[int] = []

    def counting(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        calls.append(len(patches))
        return uniform_predict(patches)

    est = PoseEstimator(meta, counting, EstimatorConfig(sampling="guided", num_patches=15))
    region = Region(x=100, y=100, w=160, h=160)
    first = est.estimate(coordinate_image(), region=region, seed=2)
    assert calls == [8, 7]  # ceil(15 / 2) uniform, then the rest (uniform too: nothing to be guided by)
    again = est.estimate(coordinate_image(), region=region, seed=2)
    assert [(r.R_m2c.tolist(), r.t_m2c.tolist()) for r in first[0]] == [
        (r.R_m2c.tolist(), r.t_m2c.tolist()) for r in again[0]
    ]


def test_invalid_sampling_settings_are_rejected() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="sampling rule"):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(sampling="mask"))
    for frac in (0.0, 1.5):
        with pytest.raises(ValueError, match="guided_keep_fraction"):
            PoseEstimator(meta, uniform_predict, EstimatorConfig(sampling="guided", guided_keep_fraction=frac))


def test_timings_add_accumulates_every_stage() -> None:
    total = Timings(detect_ms=1.0, infer_ms=2.0)
    total.add(Timings(detect_ms=0.5, infer_ms=1.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0))
    assert total == Timings(detect_ms=1.5, infer_ms=3.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0)


# --- the silhouette refinement ------------------------------------------------------------------------------------


def box_mesh(meta: ModelMetadata) -> TriangleMesh:
    return TriangleMesh(vertices=meta.corners_3d(), faces=np.array(BOX_FACES))


def image_with_object(meta: ModelMetadata, R: NDArray, t: NDArray) -> NDArray[np.uint8]:
    """A noisy reddish box at ``(R, t)`` on a noisy greenish background."""
    mesh = box_mesh(meta)
    rng = np.random.default_rng(0)
    cover = coverage(mesh, projected_vertices(mesh, meta.camera.K(), R, t), Window(0, 0, W, H), supersample=8)
    bg = np.array([70.0, 140.0, 90.0]) + rng.normal(0.0, 12.0, (H, W, 3))
    obj = np.array([200.0, 60.0, 50.0]) + rng.normal(0.0, 12.0, (H, W, 3))
    return np.clip(cover[..., None] * obj + (1.0 - cover[..., None]) * bg, 0, 255).astype(np.uint8)


class CentresOracle(Oracle):
    """:class:`Oracle` for patches cut at known ``centres``, in that order (any image: nothing is decoded)."""

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, centres: NDArray[np.int64]) -> None:
        super().__init__(meta, R, t)
        self.centres = centres

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        assert len(patches) == len(self.centres)
        out = target_heatmaps(self.centres, self.corners_xy, self.meta)
        out[~self.on_object(self.centres)] = 1.0 / (self.meta.heatmap_height * self.meta.heatmap_width)
        return out


def object_scene(meta: ModelMetadata, R: NDArray, t: NDArray) -> tuple[NDArray[np.uint8], Region, NDArray[np.int64]]:
    """:func:`image_with_object` at ``(R, t)``, the region centred on it and 64 patch centres in that region."""
    region = centred_region(meta, R, t)
    box = (region.x, region.y, region.w, region.h)
    centres = random_centres(box, (W, H), 64, HeatmapGrid(64, 64, 4), np.random.default_rng(0))
    return image_with_object(meta, R, t), region, centres


def test_refinement_needs_a_mesh_and_for_model_keeps_it_only_for_models_that_name_one() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="mesh"):
        PoseEstimator(meta, uniform_predict, EstimatorConfig(refine=True))
    assert EstimatorConfig(refine=True).for_model(meta).refine is False
    assert EstimatorConfig(refine=True).for_model(meta.model_copy(update={"mesh_file": "m.ply"})).refine is True
    assert EstimatorConfig().refine is False


def test_refinement_corrects_a_wrong_distance_end_to_end(pose: tuple[NDArray, NDArray]) -> None:
    """The network's corners say 6 % too far; the image's silhouette says where the object is."""
    meta = linemod_meta()
    R, t = pose
    image, region, centres = object_scene(meta, R, t)
    oracle = CentresOracle(meta, R, 1.06 * t, centres)
    plain, _ = PoseEstimator(meta, oracle).estimate(image, region=region, centres=centres)
    refined, timings = PoseEstimator(meta, oracle, EstimatorConfig(refine=True), box_mesh(meta)).estimate(
        image, region=region, centres=centres
    )
    assert np.linalg.norm(plain[0].t_m2c) / np.linalg.norm(t) == pytest.approx(1.06, abs=0.01)
    assert not plain[0].refined
    assert refined[0].refined
    assert np.linalg.norm(refined[0].t_m2c) / np.linalg.norm(t) == pytest.approx(1.0, abs=0.02)
    np.testing.assert_array_equal(refined[0].R_m2c, plain[0].R_m2c)
    np.testing.assert_array_equal(refined[0].corners_2d, plain[0].corners_2d)
    assert refined[0].score == plain[0].score
    assert timings.refine_ms > 0.0


def test_the_rotation_search_turns_an_out_of_plane_error_back_end_to_end(pose: tuple[NDArray, NDArray]) -> None:
    """The network's corners say the box is turned 4 degrees about the camera's x axis; with
    ``RefineConfig.rotation`` the silhouette turns it back, without it the rotation is the network's."""
    meta = linemod_meta()
    R, t = pose
    image, region, centres = object_scene(meta, R, t)
    oracle = CentresOracle(meta, camera_axes_rotation((4.0, 0.0)) @ R, t, centres)
    results = {}
    for rotation in (False, True):
        config = EstimatorConfig(refine=True, refine_config=RefineConfig(rotation=rotation))
        (results[rotation],), _ = PoseEstimator(meta, oracle, config, box_mesh(meta)).estimate(
            image, region=region, centres=centres
        )
    assert rotation_angle_deg(results[False].R_m2c, R) > 3.5
    assert rotation_angle_deg(results[True].R_m2c, R) < 1.5
    assert results[True].refined


def test_a_silhouette_too_small_to_refine_leaves_the_pose_unrefined(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    tiny = TriangleMesh(vertices=meta.corners_3d() * 0.01, faces=np.array(BOX_FACES))
    oracle = Oracle(meta, R, t)
    region = centred_region(meta, R, t)
    plain, _ = PoseEstimator(meta, oracle).estimate(coordinate_image(), region=region, seed=3)
    kept, _ = PoseEstimator(meta, oracle, EstimatorConfig(refine=True), tiny).estimate(
        coordinate_image(), region=region, seed=3
    )
    assert not kept[0].refined
    np.testing.assert_array_equal(kept[0].t_m2c, plain[0].t_m2c)
