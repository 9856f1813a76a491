"""The detect stage: a sliding window over the frame through the network in chunks -> region centres."""

from __future__ import annotations

import numpy as np
import pytest

from service.pipeline.config import PipelineConfig
from service.pipeline.detect import Detector
from service.pipeline.timing import recording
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
