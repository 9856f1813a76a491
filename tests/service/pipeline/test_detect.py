"""The detect stage: a sliding window over the frame through the network in chunks -> region centres."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from service.pipeline.config import PipelineConfig
from service.pipeline.detect import Detector, pyramid
from service.pipeline.timing import recording
from service.zoom import map_points
from tests.service.pipeline.oracles import Oracle, coordinate_image, linemod_meta, true_pose, uniform_predict


def test_the_detector_runs_the_window_in_chunks_and_records_its_stages() -> None:
    meta = linemod_meta()
    R, t = true_pose()
    oracle = Oracle(meta, R, t)
    detector = Detector(meta, oracle, PipelineConfig(max_patches_per_call=500))
    with recording() as timings:
        (det,) = detector(coordinate_image(), 3)
    assert oracle.calls == [500, 500, 200]  # 40 x 30 windows at 16 px
    assert np.linalg.norm(np.asarray(det.centre_xy) - oracle.corners_xy.mean(axis=0)) < 12.0
    assert det.region.w == det.region.h == meta.region_size_px
    assert timings.detect_ms > 0.0
    assert timings.infer_ms > 0.0
    assert (timings.accumulate_ms, timings.pnp_ms, timings.refine_ms) == (0.0, 0.0, 0.0)


def test_a_coarser_stride_runs_fewer_windows() -> None:
    meta = linemod_meta()
    R, t = true_pose()
    oracle = Oracle(meta, R, t)
    Detector(meta, oracle, PipelineConfig(detect_stride_px=32))(coordinate_image(), 1)
    assert sum(oracle.calls) == 20 * 15


def test_a_stride_off_the_heatmap_lattice_is_refused_and_no_evidence_finds_nothing() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="multiple"):
        Detector(meta, uniform_predict, PipelineConfig(detect_stride_px=6))
    assert Detector(meta, uniform_predict, PipelineConfig())(coordinate_image(), 5) == []
    with pytest.raises(ValueError, match="uint8"):
        Detector(meta, uniform_predict, PipelineConfig())(coordinate_image()[..., 0], 1)


def bright_patch_predict(patches: NDArray[np.float32]) -> NDArray[np.float32]:
    """A network that sees an "object" in every patch that is white throughout: all its corners' mass on the
    patch's own centre cell; uniform maps elsewhere."""
    hm = np.full((len(patches), 8, 64, 64), 1.0 / 4096, dtype=np.float32)
    white = (patches > 2.0).all(axis=(1, 2, 3))
    hm[white] = 0.0
    hm[white, :, 32, 32] = 1.0
    return hm


def white_disc(centre: tuple[int, int], radius: int) -> NDArray[np.uint8]:
    image = np.zeros((480, 640, 3), np.uint8)
    cv2.circle(image, centre, radius, (255, 255, 255), -1)
    return image


def test_the_pyramids_levels_are_the_frame_resized_with_their_cameras() -> None:
    image = white_disc((320, 240), 50)
    K = linemod_meta().camera.K()
    levels = pyramid(image, K, (1.0, 0.5))
    assert list(levels) == [1.0, 0.5]
    assert levels[1.0].image is image
    assert not levels[1.0].resampled
    half = levels[0.5]
    assert half.image.shape == (240, 320, 3)
    np.testing.assert_allclose(half.K, half.S @ K)
    np.testing.assert_allclose(half.K[0, 0], 0.5 * K[0, 0])
    np.testing.assert_allclose(map_points(half.S, [[320.0, 240.0]]), [[159.75, 119.75]])  # pixel centres


@pytest.mark.parametrize("scales", [(1.0,), (0.5,), (1.0, 0.5)])
def test_a_detection_at_any_level_is_reported_in_the_frames_pixels_with_its_levels_region(
    scales: tuple[float, ...],
) -> None:
    meta = linemod_meta()
    detector = Detector(meta, bright_patch_predict, PipelineConfig(detect_scales=scales))
    found = detector(white_disc((320, 240), 110), 3)  # centred: the score's pull to the frame's border cancels
    assert len(found) == 1  # one object, whatever the levels that see it
    (det,) = found
    assert det.scale in scales
    cell = meta.heatmap_scale_px / det.scale  # a heatmap cell of the level, in the frame's pixels
    assert np.linalg.norm(np.asarray(det.centre_xy) - (320, 240)) < 1.5 * cell
    assert det.region.w == det.region.h == round(meta.region_size_px / det.scale)
    assert abs(det.region.x + det.region.w / 2 - det.centre_xy[0]) <= 1


def test_an_object_too_large_for_the_frames_windows_is_found_only_at_a_smaller_level() -> None:
    meta = linemod_meta()
    image = white_disc((300, 240), 200)  # patches see white throughout: the whole disc "predicts" its centres
    alone = Detector(meta, bright_patch_predict, PipelineConfig(detect_scales=(1.0,)))(image, 3)
    both = Detector(meta, bright_patch_predict, PipelineConfig(detect_scales=(1.0, 0.5)))(image, 3)
    assert [d.scale for d in both][:1] == [0.5]
    assert both[0].score > max((d.score for d in alone), default=0.0)
