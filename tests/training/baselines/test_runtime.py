"""The baselines' runtime, HolisticEstimator (training/baselines/runtime.py): region geometry, oracle networks
recover the pose, typed errors, the silhouette refinement as the patch networks get it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import bbox_corners, diameter, project, quat_wxyz_to_R, rotation_angle_deg
from service.metadata import ModelMetadata
from service.model import OnnxModel
from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import PredictOutputError, Region, square_region
from service.ply import TriangleMesh
from service.refinement.config import RefineConfig
from service.silhouette import Window, coverage, projected_vertices
from tests.onnx_fixture import BOX_FACES, build_fixture_model, fixture_metadata
from training.baselines.runtime import (
    HolisticEstimator,
    HolisticEstimatorConfig,
    NoRegionError,
    NotHolisticError,
    cells_from_normalised,
    cut_region,
    heatmap_peaks,
    image_from_normalised,
    normalised_from_cells,
    normalised_from_image,
    pose_estimator_detector,
    region_affine,
    region_centre,
)

W, H = 640, 480
SIDE = 200
CPM_CELLS = 16
R_GT = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
T_GT = np.array([40.0, -25.0, 800.0])


def holistic_meta(family: str, **overrides: Any) -> ModelMetadata:
    """A LineMOD-like box (120 x 90 x 80 mm) as a holistic model on 64 px inputs of a ``SIDE`` px region."""
    corners = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
    cells = 1 if family == "holistic-corners" else CPM_CELLS
    fields: dict[str, Any] = {
        "architecture": "oracle",
        "family": family,
        "input_size": 64,
        "patch_size": 64,
        "input_name": "regions",
        "output_name": "corners" if family == "holistic-corners" else "heatmaps",
        "heatmap_height": cells,
        "heatmap_width": cells,
        "heatmap_scale_px": 64 // cells,
        "sigma_px": 4.0,
        "region_size_px": SIDE,
        "corners_3d_mm": tuple((float(a), float(b), float(c)) for a, b, c in corners),
        "diameter_mm": diameter(corners),
    }
    fields.update(overrides)
    return fixture_metadata("box_holistic", **fields)


def gt_corners(meta: ModelMetadata) -> NDArray[np.float64]:
    return project(meta.corners_3d(), meta.camera.K(), R_GT, T_GT)


def box_image(meta: ModelMetadata) -> NDArray[np.uint8]:
    """A black frame with the box's projected corners drawn as white dots (what the oracles pretend to see)."""
    img = np.zeros((H, W, 3), dtype=np.uint8)
    for x, y in np.round(gt_corners(meta)).astype(int):
        img[y - 1 : y + 2, x - 1 : x + 2] = 255
    return img


def gt_region(meta: ModelMetadata) -> Region:
    return square_region(gt_corners(meta).mean(axis=0), meta.region_size_px)


def corner_oracle(meta: ModelMetadata, centres: list[tuple[float, float]]) -> Callable[[NDArray], NDArray]:
    """A perfect BB8: the ground-truth corners in normalised coordinates of the region at ``centres[i]``."""

    def predict(x: NDArray[np.float32]) -> NDArray[np.float32]:
        assert x.shape == (len(centres), 3, 64, 64)
        uv = [normalised_from_image(gt_corners(meta), c, meta.region_size_px) for c in centres]
        return np.stack(uv).reshape(len(centres), 16).astype(np.float32)

    return predict


def heatmap_oracle(meta: ModelMetadata, centre: tuple[float, float]) -> Callable[[NDArray], NDArray]:
    """A perfect CPM: unit-mass Gaussians (std ``sigma_px`` input px) at the corners' cells, computed here from the
    documented convention (cell ``c`` spans input px ``[c s, (c + 1) s)``, its centre at ``(c + 0.5) s - 0.5``)."""
    n, s = meta.patch_size, meta.heatmap_scale_px
    x_in = (n / meta.region_size_px) * (gt_corners(meta) - np.asarray(centre)) + (n - 1) / 2  # (8, 2) input px
    rc = (x_in[:, ::-1] + 0.5) / s - 0.5  # (row, col) cells
    sig = meta.sigma_px / s
    cells = np.arange(CPM_CELLS)
    g_r = np.exp(-0.5 * ((cells[None, :] - rc[:, :1]) / sig) ** 2)
    g_c = np.exp(-0.5 * ((cells[None, :] - rc[:, 1:]) / sig) ** 2)
    maps = (g_r[:, :, None] * g_c[:, None, :] / (2 * np.pi * sig**2)).astype(np.float32)

    def predict(x: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.repeat(maps[None], len(x), axis=0)

    return predict


def assert_pose_close(R: NDArray, t: NDArray) -> None:
    assert rotation_angle_deg(R, R_GT) < 2.0
    assert np.linalg.norm(t - T_GT) < 0.01 * np.linalg.norm(T_GT)


def test_region_coordinates_round_trip() -> None:
    rng = np.random.default_rng(0)
    xy, c = rng.uniform(0, 600, (8, 2)), np.array([300.5, 200.25])
    uv = normalised_from_image(xy, c, 160)
    np.testing.assert_allclose(image_from_normalised(uv, c, 160), xy)
    np.testing.assert_allclose(normalised_from_image(c + np.array([80.0, -80.0]), c, 160), [1.0, -1.0])  # the borders
    rc = rng.uniform(-2, 18, (8, 2))
    np.testing.assert_allclose(cells_from_normalised(normalised_from_cells(rc, 16, 12), 16, 12), rc)
    np.testing.assert_allclose(normalised_from_cells([[-0.5, -0.5], [15.5, 11.5]], 16, 12), [[-1, -1], [1, 1]])
    assert region_centre(Region(10, 20, 100, 60)) == (60.0, 50.0)
    assert square_region((60.0, 50.0), 40) == Region(40, 30, 40, 40)


@pytest.mark.parametrize(("side", "n"), [(96, 32), (64, 64), (150, 64)])
def test_cut_region_samples_the_documented_points(side: int, n: int) -> None:
    """On a ramp image (R = x, G = y) every input pixel holds the coordinates region_affine maps onto it."""
    y, x = np.mgrid[0:240, 0:240]
    img = np.stack([x, y, np.zeros_like(x)], axis=-1).astype(np.uint8)
    c = np.array([120.3, 110.7])
    cut = cut_region(img, c, side, n).astype(np.float64)
    i = np.arange(n)
    want = c[:, None] + (i[None, :] - (n - 1) / 2) * side / n  # (2, n) image coordinates of the input pixels
    assert np.abs(cut[:, :, 0] - want[0][None, :]).max() <= 1.0
    assert np.abs(cut[:, :, 1] - want[1][:, None]).max() <= 1.0
    A = region_affine(c, side, n)
    np.testing.assert_allclose(A @ [*c, 1.0], [(n - 1) / 2] * 2)
    # outside the image is black
    far = cut_region(img, (-500.0, -500.0), side, n)
    assert far.max() == 0


def test_bb8_oracle_recovers_the_pose() -> None:
    meta = holistic_meta("holistic-corners")
    region = gt_region(meta)
    est = HolisticEstimator(meta, corner_oracle(meta, [region_centre(region)]))
    results, timings = est.estimate(box_image(meta), region=region, num_patches=7, seed=0)
    assert len(results) == 1
    res = results[0]
    assert_pose_close(res.R_m2c, res.t_m2c)
    np.testing.assert_allclose(res.corners_2d, gt_corners(meta), atol=1e-6)
    assert res.region == region
    assert res.inliers == 8
    assert res.score == pytest.approx(1.0, abs=1e-6)  # every corner a PnP inlier, exact corners
    assert timings.detect_ms == 0.0
    assert timings.infer_ms > 0.0


def test_cpm_oracle_recovers_the_pose_to_sub_cell_precision() -> None:
    meta = holistic_meta("holistic-heatmap")
    region = gt_region(meta)
    est = HolisticEstimator(meta, heatmap_oracle(meta, region_centre(region)))
    results, timings = est.estimate(box_image(meta), region=region, seed=0)
    assert len(results) == 1
    assert_pose_close(results[0].R_m2c, results[0].t_m2c)
    assert timings.infer_ms > 0.0
    assert timings.accumulate_ms > 0.0  # decoding the heatmaps' peaks
    assert timings.pnp_ms > 0.0
    # one cell is 12.5 image px here; the sub-cell fit of the Gaussian peaks is exact
    np.testing.assert_allclose(results[0].corners_2d, gt_corners(meta), atol=0.05)
    assert results[0].score == pytest.approx(1.0, abs=0.05)


def test_heatmap_peaks_of_a_flat_map_are_not_refined() -> None:
    peaks = heatmap_peaks(np.full((8, 16, 16), 1 / 256, dtype=np.float32))
    assert not peaks.refined.any()


def test_detector_supplies_the_regions() -> None:
    meta = holistic_meta("holistic-corners")
    region = gt_region(meta)
    shifted = Region(region.x + 300, region.y, region.w, region.h)
    calls: list[int] = []

    def detector(image: NDArray[np.uint8]) -> list[Region]:
        calls.append(image.shape[0])
        return [region, shifted]

    c = [region_centre(region), region_centre(shifted)]
    est = HolisticEstimator(meta, corner_oracle(meta, c[:1]), detector=detector)
    results, timings = est.estimate(box_image(meta), seed=0)  # config.max_instances = 1: the best region only
    assert calls == [H]
    assert [r.region for r in results] == [region]
    assert timings.detect_ms > 0.0
    both = HolisticEstimator(meta, corner_oracle(meta, c), HolisticEstimatorConfig(max_instances=2), detector)
    results, _ = both.estimate(box_image(meta), seed=0)
    assert [r.region for r in results] == [region, shifted]
    for r in results:  # the oracle is told the region: both recover the same pose
        assert_pose_close(r.R_m2c, r.t_m2c)


def test_a_given_region_fixes_only_the_centre() -> None:
    meta = holistic_meta("holistic-corners")
    region = gt_region(meta)
    wide = Region(region.x - 50, region.y - 10, region.w + 100, region.h + 20)  # same centre, other size
    est = HolisticEstimator(meta, corner_oracle(meta, [region_centre(region)]))
    results, _ = est.estimate(box_image(meta), region=wide, seed=0)
    assert results[0].region == region


def test_failed_pnp_drops_the_region() -> None:
    meta = holistic_meta("holistic-corners")
    scattered = np.random.default_rng(1).uniform(-1, 1, (1, 16)).astype(np.float32)  # no rigid box fits these
    est = HolisticEstimator(meta, lambda x: np.repeat(scattered, len(x), axis=0))
    results, timings = est.estimate(box_image(meta), region=gt_region(meta), seed=0)
    assert results == []
    assert timings.pnp_ms > 0.0


def test_typed_errors() -> None:
    meta = holistic_meta("holistic-corners")
    with pytest.raises(NotHolisticError):
        HolisticEstimator(fixture_metadata(), corner_oracle(meta, []))
    est = HolisticEstimator(meta, corner_oracle(meta, []))
    with pytest.raises(NoRegionError, match="no detector"):
        est.estimate(box_image(meta))
    region = gt_region(meta)
    wrong = HolisticEstimator(meta, lambda x: np.zeros((len(x), 8, 2), dtype=np.float32))
    with pytest.raises(PredictOutputError, match="shape"):
        wrong.estimate(box_image(meta), region=region)
    nan = HolisticEstimator(meta, lambda x: np.full((len(x), 16), np.nan, dtype=np.float32))
    with pytest.raises(PredictOutputError, match="non-finite"):
        nan.estimate(box_image(meta), region=region)
    with pytest.raises(ValueError, match="uint8"):
        est.estimate(box_image(meta).astype(np.float32), region=region)


def test_pose_estimator_detector_returns_the_patch_networks_detections(tmp_path: Any) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path))
    pe = PoseEstimator(model.meta, model.predict)
    img = np.zeros((240, 320, 3), dtype=np.uint8)
    img[90:150, 130:190] = 255
    want = [d.region for d in pe.detect(img, max_instances=8)]
    assert want  # the fixture network sees the bright square
    assert pose_estimator_detector(pe)(img) == want


def box_render(meta: ModelMetadata) -> tuple[NDArray[np.uint8], TriangleMesh]:
    """The metadata's box as a mesh, drawn reddish on a greenish noisy background at the true pose."""
    mesh = TriangleMesh(vertices=meta.corners_3d(), faces=np.array(BOX_FACES))
    rng = np.random.default_rng(0)
    uv = projected_vertices(mesh, meta.camera.K(), R_GT, T_GT)
    cover = coverage(mesh, uv, Window(0, 0, W, H), supersample=8)[..., None]
    bg = np.array([70.0, 140.0, 90.0]) + rng.normal(0.0, 6.0, (H, W, 3))
    obj = np.array([200.0, 60.0, 50.0]) + rng.normal(0.0, 6.0, (H, W, 3))
    return np.clip(cover * obj + (1.0 - cover) * bg, 0, 255).astype(np.uint8), mesh


@pytest.mark.parametrize("refine", [True, False])
def test_a_baseline_pose_too_far_is_refined_like_the_patch_networks(refine: bool) -> None:
    """A BB8 that sees the box 6 % farther than it is: with ``refine`` its pose comes back to the true distance
    (the same refinement as PoseEstimator's), without it the pose stays where PnP put it."""
    meta = holistic_meta("holistic-corners")
    image, mesh = box_render(meta)
    region = gt_region(meta)
    far = project(meta.corners_3d(), meta.camera.K(), R_GT, 1.06 * T_GT)
    centre = region_centre(region)

    def too_far(x: NDArray[np.float32]) -> NDArray[np.float32]:
        return normalised_from_image(far, centre, meta.region_size_px).reshape(1, 16).astype(np.float32)

    config = HolisticEstimatorConfig(refine=refine, refine_config=RefineConfig(rotation=True))
    est = HolisticEstimator(meta, too_far, config, mesh=mesh if refine else None)
    (res,), timings = est.estimate(image, region=region, seed=0)
    distance = float(np.linalg.norm(res.t_m2c) / np.linalg.norm(T_GT))
    assert res.refined is refine
    if refine:
        assert distance == pytest.approx(1.0, abs=0.02)
        assert timings.refine_ms > 0.0
    else:
        assert distance == pytest.approx(1.06, abs=0.005)
        assert timings.refine_ms == 0.0
    with pytest.raises(ValueError, match="mesh"):
        HolisticEstimator(meta, too_far, HolisticEstimatorConfig(refine=True))
