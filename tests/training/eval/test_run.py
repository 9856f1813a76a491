"""The frame loop of ``patchpose eval`` (:mod:`training.eval.run`) on the tiny BOP split, with oracles and the fixture
network; ``EvalConfig.sampling = "mask"``: the oracle puts every patch on the visible object."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from service.model import OnnxModel
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import PoseEstimator
from service.pipeline.timing import Timings
from service.pipeline.types import Region
from tests.onnx_fixture import build_fixture_model, fixture_metadata
from tests.training.eval.tiny_bop import (
    OBJ_ID,
    H,
    K,
    OracleEstimator,
    W,
    oracle_model,
    quiet,
    recording_model,
    write_tiny_bop,
)
from training.bop import EMPTY_BBOX, BopDataset
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import EvalModel
from training.eval.run import (
    evaluate_frame,
    evaluate_models,
    frame_seed,
    gt_region_poses,
    oracle_centres,
    sensor_image,
)
from training.eval.scoring import gt_region, model_points
from training.eval.stats import RATE_KEYS


def test_written_dataset_has_the_occlusions_asked_for(dataset: BopDataset) -> None:
    visib = [f.instances[0].visib_fract for f in dataset.frames()]
    assert visib[:2] == [1.0, 1.0]
    assert 0.55 < visib[2] < 0.85
    assert 0.3 < visib[3] < 0.65


def test_perfect_poses_score_100_percent(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset)], quiet())
    for summary in (ev.metrics["objects"]["fixture"]["summary"], ev.metrics["overall"]["summary"]):
        assert summary["n_instances"] == summary["n_images"] == summary["n_poses"] == 4
        for key in (*RATE_KEYS, "ar_mssd", "ar_mspd"):
            assert summary[key] == pytest.approx(1.0), key
        assert summary["errors"]["proj_2d_px"]["mean"] == pytest.approx(0.0, abs=1e-6)
        assert summary["errors"]["add_mm"]["median"] == pytest.approx(0.0, abs=1e-6)
    assert ev.curves["overall"]["adds"]["accuracy"][1:] == pytest.approx([1.0] * 100)


def test_missing_pose_counts_as_failure(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={2})], quiet())
    s = ev.metrics["overall"]["summary"]
    assert (s["n_instances"], s["n_poses"], len(ev.rows)) == (4, 3, 3)
    for key in (*RATE_KEYS, "ar_mssd", "ar_mspd"):
        assert s[key] == pytest.approx(0.75), key
    assert s["errors"]["add_mm"]["mean"] == pytest.approx(0.0, abs=1e-6)  # over the posed instances
    missed = next(r for r in ev.results if r.im_id == 2)
    assert missed.pose is None
    assert missed.proj_2d_px == missed.add_mm == missed.adi_mm == np.inf
    assert ev.curves["overall"]["proj_2d"]["accuracy"][-1] == pytest.approx(0.75)


def test_estimator_gets_the_frame_camera_patches_and_reproducible_seeds(dataset: BopDataset) -> None:
    model = oracle_model(dataset)
    evaluate_models(dataset, [model], quiet(num_patches=17, seed=5))
    oracle = model.estimator
    assert isinstance(oracle, OracleEstimator)
    first = list(oracle.calls)
    assert [c["im_id"] for c in first] == [0, 1, 2, 3]
    assert all(np.array_equal(c["K"], K) and c["n"] == 17 and c["region"] is None for c in first)
    assert len({c["seed"] for c in first}) == 4
    evaluate_models(dataset, [model], quiet(num_patches=17, seed=5, limit=2))
    assert [c["seed"] for c in oracle.calls[4:]] == [c["seed"] for c in first[:2]]


def test_gt_region_mode_passes_a_square_region_on_the_visible_box(dataset: BopDataset) -> None:
    model = oracle_model(dataset)
    ev = evaluate_models(dataset, [model], quiet(gt_region=True))
    side = fixture_metadata().region_size_px
    oracle = model.estimator
    assert isinstance(oracle, OracleEstimator)
    for call, frame in zip(oracle.calls, dataset.frames(), strict=True):
        region = call["region"]
        assert isinstance(region, Region)
        assert (region.w, region.h) == (side, side)
        x, y, w, h = frame.instances[0].bbox_visib
        assert abs(region.x + side / 2 - (x + w / 2)) <= 0.5
        assert abs(region.y + side / 2 - (y + h / 2)) <= 0.5
    assert ev.metrics["overall"]["summary"]["detection_rate"] == pytest.approx(1.0)


def test_gt_region_mode_counts_an_invisible_instance_as_failure_without_a_call(dataset: BopDataset) -> None:
    model = oracle_model(dataset)
    seen = dataset.frames()[0]
    hidden = replace(seen.instances[0], visib_fract=0.0, bbox_visib=EMPTY_BBOX)
    frame = replace(seen, im_id=99, instances=(hidden,))
    pts = model_points(dataset.model_path(OBJ_ID), 100)
    results, rows, seconds = evaluate_frame(
        model, frame, np.zeros((H, W, 3), np.uint8), pts, 130.0, quiet(gt_region=True)
    )
    assert (rows, seconds) == ([], 0.0)
    assert [(r.pose, r.detected, r.proj_2d_px, r.time_s) for r in results] == [(None, False, np.inf, None)]
    assert isinstance(model.estimator, OracleEstimator)
    assert model.estimator.calls == []


def test_gt_region_poses_are_the_estimates_in_each_visible_instances_region(
    dataset: BopDataset, tmp_path: Path
) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path / "models", obj_id=OBJ_ID))
    est = PoseEstimator(model.meta, model.predict, PipelineConfig())
    got = list(gt_region_poses(est, dataset, num_patches=16, seed=3))
    assert [(f.im_id, inst.obj_id) for f, inst, _ in got] == [(f.im_id, OBJ_ID) for f in dataset.frames()]
    for frame, inst, pose in got:
        region = gt_region(inst, model.meta.region_size_px)
        direct, _ = est.estimate(dataset.rgb(frame), frame.K, region=region, num_patches=16, seed=frame_seed(3, frame))
        assert pose is not None
        assert direct
        np.testing.assert_array_equal(pose.t_m2c, direct[0].t_m2c)
        assert pose.region == region
    assert len(list(gt_region_poses(est, dataset, num_patches=16, limit=2))) == 2


def test_mask_sampling_puts_every_patch_on_the_visible_object(tmp_path: Path) -> None:
    ds = write_tiny_bop(tmp_path / "bop")  # bright visible silhouettes on black, two frames partly occluded
    model, recorder = recording_model(tmp_path)
    config = EvalConfig(num_patches=32, gt_region=True, progress=False)
    ev = evaluate_models(ds, [model], replace(config, sampling="mask"))
    on_mask = np.concatenate(recorder.pixels)
    assert len(recorder.pixels) == 4
    assert len(on_mask) == 4 * 32
    np.testing.assert_allclose(on_mask, np.tile([230.0, 200.0, 170.0], (len(on_mask), 1)), atol=1.0)
    assert ev.metrics["config"]["sampling"] == "mask"
    assert len(ev.results) == 4

    recorder.pixels.clear()
    evaluate_models(ds, [model], config)
    uniform = np.concatenate(recorder.pixels)
    assert (uniform.max(axis=1) < 1.0).any()  # the region's uniform sampling also hits the black background


def test_mask_sampling_needs_gt_regions_and_a_patch_estimator(tmp_path: Path) -> None:
    ds = write_tiny_bop(tmp_path / "bop")
    model, _ = recording_model(tmp_path)
    with pytest.raises(EvaluationError, match="gt_region"):
        evaluate_models(ds, [model], EvalConfig(sampling="mask", progress=False))
    oracle = EvalModel(meta=model.meta, estimator=OracleEstimator(ds))
    with pytest.raises(EvaluationError, match="PoseEstimator"):
        evaluate_models(ds, [oracle], EvalConfig(sampling="mask", gt_region=True, progress=False))


def test_oracle_centres_stay_on_the_mask_inside_the_region(tmp_path: Path) -> None:
    model, _ = recording_model(tmp_path)
    mask = np.zeros((240, 320), bool)
    mask[40:120, 20:200] = True
    region = Region(x=100, y=-20, w=60, h=100)
    c = oracle_centres(model, mask, region, 64, [0, 1])
    assert c is not None
    assert mask[c[:, 1], c[:, 0]].all()
    assert (c[:, 0] >= 100).all()
    assert (c[:, 0] < 160).all()
    assert (c[:, 1] < 80).all()
    assert oracle_centres(model, mask, Region(x=240, y=0, w=60, h=60), 8, [0, 1]) is None


class ImageRecorder:
    """An estimator that finds nothing and keeps every image it is given."""

    def __init__(self) -> None:
        self.images: list[np.ndarray] = []

    def estimate(self, image_rgb: np.ndarray, **_: object) -> tuple[list[object], Timings]:
        self.images.append(image_rgb.copy())
        return [], Timings()


def test_sensor_effects_reach_the_estimator_with_each_frames_own_draw(dataset: BopDataset) -> None:
    clean = ImageRecorder()
    evaluate_models(dataset, [EvalModel(fixture_metadata(), clean)], quiet())  # type: ignore[arg-type]
    frames = dataset.frames()
    for image, frame in zip(clean.images, frames, strict=True):
        np.testing.assert_array_equal(image, dataset.rgb(frame))
    cfg = quiet(sensor=("white_balance", "noise"), sensor_seed=3)
    seen = ImageRecorder()
    evaluate_models(dataset, [EvalModel(fixture_metadata(), seen)], cfg)  # type: ignore[arg-type]
    for image, frame in zip(seen.images, frames, strict=True):
        np.testing.assert_array_equal(image, sensor_image(dataset.rgb(frame), frame, cfg))
        assert not np.array_equal(image, dataset.rgb(frame))
    later = ImageRecorder()
    evaluate_models(dataset, [EvalModel(fixture_metadata(), later)], replace(cfg, limit=2))  # type: ignore[arg-type]
    np.testing.assert_array_equal(later.images[1], seen.images[1])  # independent of the other frames
    other = sensor_image(dataset.rgb(frames[1]), frames[1], replace(cfg, sensor_seed=4))
    assert not np.array_equal(other, seen.images[1])
