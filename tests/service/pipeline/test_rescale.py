"""The rescale stage: each pose estimated again with the object shown at the model's calibrated distance,
through the estimator with scale-aware oracle networks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import project, quat_wxyz_to_R, rotation_angle_deg
from service.grid import HeatmapGrid
from service.metadata import ModelMetadata, RescaleCalibration
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import CalibrationMismatchError, PoseEstimator
from service.pipeline.rescale import Rescaler
from service.pipeline.types import PoseResult, Region
from service.pnp import PnPConfig
from tests.service.pipeline.oracles import MEAN, STD, coordinate_image, linemod_meta

DECODE_HALF_SPAN_PX = 14
"""The oracle reads the zoom from the source coordinates this many pixels left and right of the patch centre."""


def decode_pixel(patches: NDArray[np.float32], row: int, col: int) -> NDArray[np.float64]:
    """Source pixel ``(x, y)`` encoded at ``(row, col)`` of normalised patches of :func:`coordinate_image`."""
    px = patches[:, :, row, col] * np.asarray(STD, np.float32) + np.asarray(MEAN, np.float32)
    v = np.rint(px * 255.0).astype(np.int64)
    return np.stack([v[:, 0] + 256 * (v[:, 2] % 16), v[:, 1] + 256 * (v[:, 2] // 16)], axis=1).astype(np.float64)


class ScaleOracle:
    """A network that reads from each patch which source pixel ``q`` it shows and at what zoom ``s``.

    It puts corner ``j`` at the offset ``k s (p_j - q)`` (``p_j`` the true corner in the source image): with
    ``beta = 1`` (``k = 1``) it is exact at any zoom; with ``beta < 1`` it has the least-squares network's
    scale prior: an object that looks as if at ``a = |t| / s`` gets the corner box of one at
    ``a' = r0^(1 - beta) a^beta`` (``k = a / a'``), exact only at ``a = r0``. ``zooms`` records each call's ``s``.
    """

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, beta: float = 1.0, r0_mm: float = 900.0) -> None:
        self.meta, self.beta, self.r0 = meta, beta, r0_mm
        self.corners_xy = project(meta.corners_3d(), meta.camera.K(), R, t)
        self.distance = float(np.linalg.norm(t))
        self.grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
        self.zooms: list[float] = []

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        c = self.meta.patch_size // 2
        q = decode_pixel(patches, c, c)
        h = DECODE_HALF_SPAN_PX
        span = decode_pixel(patches, c, c + h)[:, 0] - decode_pixel(patches, c, c - h)[:, 0]
        s = float(2 * h / span.mean())  # the mean over patches averages out the uint8 rounding
        self.zooms.append(s)
        a = self.distance / s
        k = a / (self.r0 ** (1 - self.beta) * a**self.beta)
        off = k * s * (self.corners_xy[None, :, :] - q[:, None, :])
        n = len(patches)
        rc = self.grid.offset_to_cell(off.reshape(-1, 2)).reshape(n, 8, 2)
        sigma = self.meta.sigma_px / self.meta.heatmap_scale_px
        gr = np.exp(-0.5 * ((np.arange(self.grid.height)[None, None, :] - rc[:, :, 0:1]) / sigma) ** 2)
        gc = np.exp(-0.5 * ((np.arange(self.grid.width)[None, None, :] - rc[:, :, 1:2]) / sigma) ** 2)
        return (gr[:, :, :, None] * gc[:, :, None, :] / (2.0 * np.pi * sigma**2)).astype(np.float32)


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    """A pose whose patches (and their zoomed sources) stay inside one 256-px block of the coordinate image."""
    return quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33)), np.array([82.0, -159.0, 800.0])


def calibrated(meta: ModelMetadata, distance_mm: float, passes: int = 1, depth_bias: float = 0.0) -> ModelMetadata:
    cal = RescaleCalibration(
        distance_mm=distance_mm, passes=passes, depth_bias=depth_bias, measured_on="test", n_images=1
    )
    return meta.model_copy(update={"rescale": cal})


def region_at(meta: ModelMetadata, R: NDArray, t: NDArray) -> Region:
    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    s = meta.region_size_px
    return Region(x=round(cx - s / 2), y=round(cy - s / 2), w=s, h=s)


def relative_depth_error(meta: ModelMetadata, oracle: ScaleOracle, t: NDArray, rescale: bool) -> float:
    R = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
    est = PoseEstimator(meta, oracle, PipelineConfig(rescale=rescale))
    poses, _ = est.estimate(coordinate_image(), region=region_at(meta, R, t), seed=0)
    assert len(poses) == 1
    return float(np.linalg.norm(poses[0].t_m2c) / np.linalg.norm(t) - 1.0)


def test_rescaling_needs_the_models_calibration() -> None:
    on = PipelineConfig(rescale=True)
    assert on.for_model(linemod_meta()).rescale is False
    assert on.for_model(calibrated(linemod_meta(), 900.0)) == on
    assert PipelineConfig().for_model(calibrated(linemod_meta(), 900.0)).rescale is False
    with pytest.raises(ValueError, match="calibration"):
        PoseEstimator(linemod_meta(), ScaleOracle(linemod_meta(), np.eye(3), np.array([0, 0, 800.0])),
                      PipelineConfig(rescale=True))  # fmt: skip


def test_an_exact_network_keeps_its_pose_through_the_resized_pass(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = calibrated(linemod_meta(), distance_mm=900.0)
    oracle = ScaleOracle(meta, R, t)
    region = region_at(meta, R, t)
    poses, _ = PoseEstimator(meta, oracle, PipelineConfig(rescale=True)).estimate(
        coordinate_image(), region=region, seed=0
    )
    assert len(poses) == 1
    assert len(oracle.zooms) == 2
    assert oracle.zooms[0] == pytest.approx(1.0, abs=0.02)
    assert oracle.zooms[1] == pytest.approx(np.linalg.norm(t) / 900.0, abs=0.01)  # as if at the calibrated distance
    p = poses[0]
    assert p.rescaled
    assert rotation_angle_deg(p.R_m2c, R) < 1.0
    assert np.linalg.norm(p.t_m2c - t) < 0.01 * np.linalg.norm(t)
    assert p.region == region
    truth = project(meta.corners_3d(), meta.camera.K(), R, t)
    assert np.abs(p.corners_2d - truth).max() < 1.5  # in the original image's pixels


def test_the_calibrated_bias_is_divided_out_of_the_translation(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = calibrated(linemod_meta(), distance_mm=900.0, depth_bias=0.05)
    err = relative_depth_error(meta, ScaleOracle(meta, R, t), t, rescale=True)
    assert err == pytest.approx(1 / 1.05 - 1, abs=0.01)


def test_rescaled_passes_shrink_a_scale_prior_bias(pose: tuple[NDArray, NDArray]) -> None:
    """With ``beta = 0.5`` and the prior at 900 mm, an object at 820 mm comes out ~5 % too far in one pass;
    each rescaled pass to 900 mm halves the error in log space (``(1 - beta)^(passes + 1)``)."""
    R, t = pose
    single = relative_depth_error(calibrated(linemod_meta(), 900.0), ScaleOracle(linemod_meta(), R, t, 0.5), t, False)
    errors = [
        relative_depth_error(calibrated(linemod_meta(), 900.0, passes), ScaleOracle(linemod_meta(), R, t, 0.5), t, True)
        for passes in (1, 2)
    ]
    assert single == pytest.approx(np.sqrt(900 / np.linalg.norm(t)) - 1, abs=0.015)
    assert abs(errors[0]) < 0.6 * abs(single)
    assert abs(errors[1]) < 0.6 * abs(errors[0])


def test_when_the_rescaled_pass_finds_no_pose_the_first_pose_stands(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = calibrated(linemod_meta(), distance_mm=900.0)
    oracle = ScaleOracle(meta, R, t)
    calls: list[int] = []

    scattered = ScaleOracle(meta, R, t)
    scattered.corners_xy = scattered.corners_xy + np.random.default_rng(1).uniform(-60, 60, (8, 2))  # not a box

    def lost_second_time(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        calls.append(len(patches))
        return oracle(patches) if len(calls) == 1 else scattered(patches)

    region = region_at(meta, R, t)
    strict = PipelineConfig(pnp=PnPConfig(min_inliers=8))  # a rigid box must explain every corner
    poses, _ = PoseEstimator(meta, lost_second_time, replace(strict, rescale=True)).estimate(
        coordinate_image(), region=region, seed=0
    )
    single, _ = PoseEstimator(meta, oracle, strict).estimate(coordinate_image(), region=region, seed=0)
    assert len(calls) == 2
    assert len(poses) == 1
    assert not poses[0].rescaled
    np.testing.assert_allclose(poses[0].t_m2c, single[0].t_m2c)


def test_a_calibrated_model_gets_the_rescale_stage_measured_with_its_aggregation(pose: tuple[NDArray, NDArray]) -> None:
    R, t = pose
    meta = calibrated(linemod_meta(), distance_mm=900.0)
    est = PoseEstimator(meta, ScaleOracle(meta, R, t), PipelineConfig(rescale=True))
    assert isinstance(est.rescaler, Rescaler)
    assert est.rescaler.cal == meta.rescale
    assert est.rescaler.propose is est.proposer  # the same propose stage runs again
    assert PoseEstimator(meta, ScaleOracle(meta, R, t)).rescaler is None  # calibrated, not asked for
    assert meta.rescale is not None
    median = meta.model_copy(update={"rescale": meta.rescale.model_copy(update={"aggregation": "median"})})
    with pytest.raises(CalibrationMismatchError, match="'median' aggregation, not 'mean'"):
        PoseEstimator(median, ScaleOracle(median, R, t), PipelineConfig(rescale=True))
    PoseEstimator(median, ScaleOracle(median, R, t))  # a calibration not run is not checked


def test_the_zoom_counts_the_cameras_focal_length(pose: tuple[NDArray, NDArray]) -> None:
    """Called in a camera of twice the model's focal length, the window is zoomed half as much: the object is
    shown as the model's camera would show it at the calibrated distance."""
    R, t = pose
    meta = calibrated(linemod_meta(), distance_mm=float(np.linalg.norm(t)))
    seen: list[NDArray] = []

    class Recording:
        meta = linemod_meta()

        def __call__(self, view: NDArray, K_view: NDArray, *args: object) -> None:
            seen.append(K_view)

    assert meta.rescale is not None
    rescaler = Rescaler(meta.rescale, Recording())  # type: ignore[arg-type]
    K2 = meta.camera.K() @ np.diag([2.0, 2.0, 1.0])
    first = PoseResult(R, t, np.zeros((8, 2)), 1.0, 8, Region(0, 0, 640, 480))
    assert rescaler(np.zeros((480, 640, 3), np.uint8), K2, first, 16, np.random.default_rng(0)) is first
    np.testing.assert_allclose(seen[0][0, 0], meta.camera.fx, rtol=0.01)
