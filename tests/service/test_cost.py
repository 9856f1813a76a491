"""service.cost: a request's estimated cost from its image size, objects, detection and pipeline."""

from __future__ import annotations

import dataclasses

import pytest

from service.cost import (
    DECODE_PIXELS_PER_UNIT,
    REFINE_PATCHES,
    REGION_PATCHES,
    CostQuery,
    detect_cost,
    object_cost,
    request_cost,
    windows,
)
from service.grid import HeatmapGrid
from service.metadata import RescaleCalibration
from service.pipeline.config import DEFAULT, PAPER
from service.sampling import sliding_window_centres
from tests.onnx_fixture import fixture_metadata

META = fixture_metadata("ape", heatmap_scale_px=8)
CALIBRATED = fixture_metadata(
    "ape",
    heatmap_scale_px=8,
    rescale=RescaleCalibration(distance_mm=900.0, passes=2, depth_bias=0.0, measured_on="x", n_images=1),
)


@pytest.mark.parametrize(("w", "h"), [(640, 480), (320, 240), (17, 33), (4096, 4096), (100, 1), (7, 7)])
@pytest.mark.parametrize("scale", [4, 8])
def test_windows_count_the_sliding_window_of_detection(w: int, h: int, scale: int) -> None:
    grid = HeatmapGrid(64, 64, scale)
    assert windows(w, h, 16, scale) == len(sliding_window_centres((w, h), 16, grid))


def test_the_cost_of_each_stage() -> None:
    region = CostQuery(detection=False)
    assert object_cost(PAPER, META, 640, 480, region) == 64 + REGION_PATCHES
    assert object_cost(PAPER, META, 640, 480, CostQuery(detection=False, num_patches=200)) == 200 + REGION_PATCHES
    detection = object_cost(PAPER, META, 640, 480, CostQuery(detection=True))
    assert detection == windows(640, 480, 16, 8) + 64 + REGION_PATCHES
    # the default pipeline: 3 candidates, the rescaled passes and the refinement of the one pose kept
    full = object_cost(DEFAULT, CALIBRATED, 640, 480, CostQuery(detection=True))
    levels = sum(windows(round(640 * s), round(480 * s), 16, 8) for s in DEFAULT.detect_scales)
    assert full == levels + 3 * (64 + REGION_PATCHES) + 2 * (64 + REGION_PATCHES) + REFINE_PATCHES
    two = object_cost(DEFAULT, CALIBRATED, 640, 480, CostQuery(detection=True, max_instances=2))
    assert two - full == 2 * (64 + REGION_PATCHES) + REFINE_PATCHES  # one more pose kept: rescaled, refined


def test_each_level_of_the_detection_pyramid_costs_its_windows() -> None:
    pyramid = dataclasses.replace(PAPER, detect_scales=(1.0, 0.5, 2.0))
    frame = CostQuery(detection=True)
    levels = windows(640, 480, 16, 8) + windows(320, 240, 16, 8) + windows(1280, 960, 16, 8)
    assert object_cost(pyramid, META, 640, 480, frame) == levels + 64 + REGION_PATCHES
    assert detect_cost([(pyramid, META)], 640, 480) == 640 * 480 // DECODE_PIXELS_PER_UNIT + levels
    assert object_cost(pyramid, META, 640, 480, CostQuery(detection=False)) == 64 + REGION_PATCHES


def test_a_request_costs_its_decoding_and_every_objects_share() -> None:
    one = request_cost([(PAPER, META)], 640, 480, CostQuery(detection=True))
    three = request_cost([(PAPER, META)] * 3, 640, 480, CostQuery(detection=True))
    decode = 640 * 480 // DECODE_PIXELS_PER_UNIT
    assert three - decode == 3 * (one - decode)
    assert detect_cost([(PAPER, META)] * 2, 640, 480) == decode + 2 * windows(640, 480, 16, 8)
    big = request_cost([(PAPER, META)], 4096, 4096, CostQuery(detection=True))
    assert big > 50 * (one - decode)  # detection grows with the frame


def test_detection_costs_the_frame_as_the_models_camera_sees_it() -> None:
    fx, fy = META.camera.fx, META.camera.fy
    native = object_cost(PAPER, META, 640, 480, CostQuery(detection=True, focal_px=(fx, fy)))
    assert native == object_cost(PAPER, META, 640, 480, CostQuery(detection=True))
    wide = object_cost(PAPER, META, 640, 480, CostQuery(detection=True, focal_px=(fx / 2, fy / 2)))
    assert wide == windows(1280, 960, 16, 8) + 64 + REGION_PATCHES  # resized 2x up: four times the windows
    long = object_cost(PAPER, META, 1920, 1080, CostQuery(detection=True, focal_px=(3 * fx, 3 * fy)))
    assert long == windows(640, 360, 16, 8) + 64 + REGION_PATCHES
