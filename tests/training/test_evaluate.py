"""``patchpose eval`` end to end on a tiny BOP split written here, with the fixture network and with oracles."""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime
import pytest
from numpy.typing import NDArray

from service.corner_noise import depth_ranks
from service.estimator import EstimatorConfig, PoseEstimator, PoseResult, Region, Timings
from service.geometry import K_from_intrinsics, bbox_corners, project, quat_wxyz_to_R
from service.metadata import CornerNoise, ModelMetadata
from service.model import OnnxModel
from tests.onnx_fixture import (
    BOX_HALF_EXTENTS_MM,
    MESH_FILE,
    FIXTURE_R_m2c,
    FIXTURE_t_m2c,
    build_fixture_model,
    fixture_metadata,
    write_box_ply,
)
from training.bop import (
    EMPTY_BBOX,
    BopDataset,
    BopWriter,
    Frame,
    FrameAnnotation,
    GtInstance,
    ObjectInfo,
    instance_from_masks,
)
from training.evaluate import (
    CURVES_FILE,
    METRICS_FILE,
    OCCLUSION_BINS,
    RESULTS_FILE,
    RESULTS_HEADER,
    EvalConfig,
    EvalModel,
    EvaluationError,
    corner_match,
    evaluate_frame,
    evaluate_models,
    frame_seed,
    gt_region,
    gt_region_poses,
    load_models,
    main,
    match_poses,
    model_points,
)

W, H = 320, 240
K = K_from_intrinsics(572.4114, 573.57043, 160.0, 120.0)
OBJ_ID = 1
SHIFTS_X_MM = (-40.0, -10.0, 15.0, 45.0)
OCCLUDED_FRACTION = (0.0, 0.0, 0.3, 0.5)  # of the silhouette's width, covered from the right
SUMMARY_KEYS = {
    "n_instances",
    "n_images",
    "n_poses",
    "pose_rate",
    "detection_rate",
    "proj_2d_5px",
    "add_adi_10pct",
    "auc_adds_10cm",
    "errors",
    "timing_ms",
}


def box_silhouette(R: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.bool_]:
    meta = fixture_metadata()
    uv = project(meta.corners_3d(), K, R, t)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    mask = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])
"""The fixture box, centred on its origin, maps onto itself under a half turn about z."""


def write_tiny_bop(root: Path) -> BopDataset:
    """One scene of 4 frames of the fixture box: a bright silhouette on black, the last two partly occluded.

    ``models_info`` declares the box's half-turn symmetry; only models whose metadata says so use it.
    """
    half = np.asarray(BOX_HALF_EXTENTS_MM)
    writer = BopWriter(root, "test")
    info = ObjectInfo(OBJ_ID, float(np.linalg.norm(2 * half)), -half, 2 * half, symmetries_discrete=(HALF_TURN_Z,))
    writer.write_models_info({OBJ_ID: info})
    write_box_ply(writer.model_path(OBJ_ID), fixture_metadata())
    annotations = []
    for im_id, (dx, occ) in enumerate(zip(SHIFTS_X_MM, OCCLUDED_FRACTION, strict=True)):
        t = FIXTURE_t_m2c + np.array([dx, 0.0, 0.0])
        mask = box_silhouette(FIXTURE_R_m2c, t)
        xs = np.nonzero(mask.any(axis=0))[0]
        visible = mask.copy()
        if occ > 0:
            visible[:, int(xs.max() + 1 - occ * len(xs)) :] = False
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[visible] = (230, 200, 170)
        writer.write_images(0, im_id, rgb, [mask], [visible])
        inst, n_all, n_vis = instance_from_masks(OBJ_ID, FIXTURE_R_m2c, t, mask, visible)
        annotations.append(FrameAnnotation(Frame(0, im_id, K, (inst,)), (n_all,), (n_vis,)))
    writer.write_scene(0, annotations)
    return BopDataset(root, "test")


@pytest.fixture
def dataset(tmp_path: Path) -> BopDataset:
    return write_tiny_bop(tmp_path / "bop")


def image_key(image: NDArray[np.uint8]) -> str:
    return hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()


@dataclass
class OracleEstimator:
    """Answers the ground-truth pose (times ``R_offset``) for known images, nothing for ``missing`` ones."""

    dataset: BopDataset
    missing: set[int] = field(default_factory=set)
    R_offset: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    calls: list[dict[str, object]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.frames = {image_key(self.dataset.rgb(f)): f for f in self.dataset.frames()}

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        frame = self.frames[image_key(image_rgb)]
        self.calls.append({"im_id": frame.im_id, "K": K, "region": region, "seed": seed, "n": num_patches})
        if frame.im_id in self.missing:
            return [], Timings(detect_ms=1.0)
        inst = frame.instances[0]
        x, y, w, h = inst.bbox_visib
        reg = region or Region(x, y, w, h)
        pose = PoseResult(inst.R_m2c @ self.R_offset, inst.t_m2c, np.zeros((8, 2)), 0.9, 8, reg)
        return [pose], Timings(detect_ms=1.0, infer_ms=2.0, accumulate_ms=0.5, pnp_ms=0.25)


def oracle_model(dataset: BopDataset, meta: ModelMetadata | None = None, **kwargs: Any) -> EvalModel:
    return EvalModel(meta=meta or fixture_metadata(), estimator=OracleEstimator(dataset, **kwargs))


def quiet(**kwargs: Any) -> EvalConfig:
    return EvalConfig(progress=False, **kwargs)


def test_written_dataset_has_the_occlusions_asked_for(dataset: BopDataset) -> None:
    visib = [f.instances[0].visib_fract for f in dataset.frames()]
    assert visib[:2] == [1.0, 1.0]
    assert 0.55 < visib[2] < 0.85
    assert 0.3 < visib[3] < 0.65


def test_perfect_poses_score_100_percent(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset)], quiet())
    for summary in (ev.metrics["objects"]["fixture"]["summary"], ev.metrics["overall"]["summary"]):
        assert summary["n_instances"] == summary["n_images"] == summary["n_poses"] == 4
        for key in ("pose_rate", "detection_rate", "proj_2d_5px", "add_adi_10pct", "auc_adds_10cm"):
            assert summary[key] == pytest.approx(1.0), key
        assert summary["errors"]["proj_2d_px"]["mean"] == pytest.approx(0.0, abs=1e-6)
        assert summary["errors"]["add_mm"]["median"] == pytest.approx(0.0, abs=1e-6)
    assert ev.curves["overall"]["adds"]["accuracy"][1:] == pytest.approx([1.0] * 100)


def test_missing_pose_counts_as_failure(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={2})], quiet())
    s = ev.metrics["overall"]["summary"]
    assert (s["n_instances"], s["n_poses"], len(ev.rows)) == (4, 3, 3)
    for key in ("pose_rate", "detection_rate", "proj_2d_5px", "add_adi_10pct", "auc_adds_10cm"):
        assert s[key] == pytest.approx(0.75), key
    assert s["errors"]["add_mm"]["mean"] == pytest.approx(0.0, abs=1e-6)  # over the posed instances
    missed = next(r for r in ev.results if r.im_id == 2)
    assert missed.pose is None
    assert missed.proj_2d_px == missed.add_mm == missed.adi_mm == np.inf
    assert ev.curves["overall"]["proj_2d"]["accuracy"][-1] == pytest.approx(0.75)


def test_metrics_carry_the_score_calibration_per_object_and_overall(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={2})], quiet())  # the oracle scores 0.9
    for part in (ev.metrics["objects"]["fixture"], ev.metrics["overall"]):
        cal = part["calibration"]
        assert (cal["n_instances"], cal["n_poses"]) == (4, 3)
        assert [(r["n_poses"], r["coverage"], r["proj_2d_5px"]) for r in cal["thresholds"]] == [(3, 0.75, 1.0)] * 10
        assert [b["n_poses"] for b in cal["bins"]] == [0] * 9 + [3]
        assert cal["roc_auc_proj_2d_5px"] is None  # every pose is right: no wrong one to rank below
    nothing = evaluate_models(dataset, [oracle_model(dataset, missing={0, 1, 2, 3})], quiet())
    assert nothing.metrics["overall"]["calibration"] is None


def test_occlusion_breakdown_puts_each_instance_in_one_bin(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={3})], quiet())
    bins = ev.metrics["objects"]["fixture"]["by_occlusion"]
    assert list(bins) == [b.name for b in OCCLUSION_BINS]
    assert sum(b["n_instances"] for b in bins.values()) == 4
    assert bins["0 %"]["n_instances"] == 2
    assert bins["0 %"]["proj_2d_5px"] == pytest.approx(1.0)
    occluded = [name for name, b in bins.items() if name != "0 %" and b["n_instances"]]
    assert len(occluded) == 2  # visib ~0.7 and ~0.45 fall in two different bins
    assert bins["80-100 %"]["n_instances"] == 0
    assert bins["80-100 %"]["proj_2d_5px"] is None


@pytest.mark.parametrize(
    ("visib_fract", "name"),
    [(1.0, "0 %"), (0.99, "0 %"), (0.989, "0-20 %"), (0.8, "0-20 %"), (0.79, "20-40 %"), (0.6, "20-40 %"),
     (0.5, "40-60 %"), (0.2, "60-80 %"), (0.19, "80-100 %"), (0.0, "80-100 %")],
)  # fmt: skip
def test_occlusion_bins_cover_visibility_without_overlap(visib_fract: float, name: str) -> None:
    assert [b.name for b in OCCLUSION_BINS if b.contains(visib_fract)] == [name]


def test_symmetric_object_is_scored_with_adi(dataset: BopDataset) -> None:
    # The box centred on its origin maps onto itself under a half turn about z: ADI 0, ADD large.
    half_turn = HALF_TURN_Z[:3, :3]
    sym = fixture_metadata(symmetry="discrete")
    ev_sym = evaluate_models(dataset, [oracle_model(dataset, meta=sym, R_offset=half_turn)], quiet())
    ev_none = evaluate_models(dataset, [oracle_model(dataset, R_offset=half_turn)], quiet())
    s_sym, s_none = ev_sym.metrics["overall"]["summary"], ev_none.metrics["overall"]["summary"]
    assert ev_sym.metrics["objects"]["fixture"]["metric_3d"] == "ADI"
    assert s_sym["add_adi_10pct"] == pytest.approx(1.0)
    assert s_sym["errors"]["adi_mm"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert s_none["add_adi_10pct"] == pytest.approx(0.0)
    assert s_none["errors"]["add_mm"]["mean"] > 50.0
    assert s_sym["auc_adds_10cm"] == s_none["auc_adds_10cm"] == pytest.approx(1.0)  # ADD-S ignores symmetry flags
    # 2D, rotation and translation errors are against the closest symmetric ground truth: exact here
    assert s_sym["proj_2d_5px"] == pytest.approx(1.0)
    assert s_sym["errors"]["proj_2d_px"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert s_sym["errors"]["rot_deg"]["mean"] == pytest.approx(0.0, abs=1e-3)
    assert s_none["proj_2d_5px"] == pytest.approx(0.0)
    assert s_none["errors"]["rot_deg"]["mean"] == pytest.approx(180.0, abs=1e-3)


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


def test_match_poses_assigns_best_score_first_to_the_closest_instance(dataset: BopDataset) -> None:
    frame = dataset.frames()[0]
    a = frame.instances[0]
    b = type(a)(a.obj_id, a.R_m2c, a.t_m2c + np.array([100.0, 0.0, 0.0]), 1.0, a.bbox_obj, a.bbox_visib)
    reg = Region(0, 0, 10, 10)
    near_b = PoseResult(a.R_m2c, b.t_m2c + np.array([1.0, 0.0, 0.0]), np.zeros((8, 2)), 0.9, 8, reg)
    near_b_too = PoseResult(a.R_m2c, b.t_m2c, np.zeros((8, 2)), 0.5, 8, reg)
    pts = model_points(dataset.model_path(OBJ_ID), 100)
    # the better-scoring pose takes b even though the other is closer to it; the other gets a
    assert match_poses([near_b_too, near_b], [a, b], False, pts) == [near_b_too, near_b]
    assert match_poses([near_b], [a, b], False, pts) == [None, near_b]
    assert match_poses([], [a], False, pts) == [None]


def test_model_points_are_subsampled_deterministically(tmp_path: Path) -> None:
    import trimesh

    path = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=4, radius=50.0).export(str(path))
    a = model_points(path, 500)
    assert a.shape == (500, 3)
    np.testing.assert_array_equal(a, model_points(path, 500))
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 50.0, rtol=1e-4)
    assert len(model_points(path, 10**6)) == 2562


def test_unknown_object_or_model_name_is_an_error(dataset: BopDataset, tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match="not in the dataset"):
        evaluate_models(dataset, [oracle_model(dataset, meta=fixture_metadata(obj_id=7))], quiet())
    build_fixture_model(tmp_path / "models")
    with pytest.raises(EvaluationError, match="no model named"):
        load_models(tmp_path / "models", ["nope"], EvalConfig().estimator)
    with pytest.raises(EvaluationError, match="no models found"):
        load_models(tmp_path / "empty", [], EvalConfig().estimator)


def test_patchpose_eval_with_the_fixture_network_writes_bop_results(dataset: BopDataset, tmp_path: Path) -> None:
    build_fixture_model(tmp_path / "models")
    build_fixture_model(tmp_path / "models", name="other", obj_id=7)  # not in the dataset: left out by --objects
    out = tmp_path / "out"
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(out)]
    assert main([*argv, "--objects", "fixture", "--num-patches", "16", "--no-progress"]) == 0

    metrics = json.loads((out / METRICS_FILE).read_text())
    assert set(metrics["objects"]) == {"fixture"}
    for part in (metrics["objects"]["fixture"], metrics["overall"]):
        assert set(part["summary"]) == SUMMARY_KEYS
        assert set(part["by_occlusion"]) == {b.name for b in OCCLUSION_BINS}
    assert metrics["environment"]["packages"]["onnxruntime"] == onnxruntime.__version__
    summary = metrics["overall"]["summary"]
    assert summary["n_instances"] == 4
    assert 0.0 <= summary["proj_2d_5px"] <= summary["pose_rate"] <= 1.0
    for part in (metrics["objects"]["fixture"], metrics["overall"]):
        cal, s = part["calibration"], part["summary"]
        assert cal is not None
        assert (cal["n_instances"], cal["n_poses"]) == (s["n_instances"], s["n_poses"])
        assert cal["thresholds"][0]["coverage"] == pytest.approx(s["pose_rate"])
        assert sum(b["n_poses"] for b in cal["bins"]) == s["n_poses"]

    with (out / RESULTS_FILE).open() as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == RESULTS_HEADER
    assert len(rows) - 1 == summary["n_poses"]
    for scene_id, im_id, obj_id, score, R, t, time_s in rows[1:]:
        assert (int(scene_id), int(obj_id)) == (0, OBJ_ID)
        assert 0 <= int(im_id) < 4
        assert 0.0 <= float(score) <= 1.0
        R_m2c = np.array(R.split(), dtype=float).reshape(3, 3)
        np.testing.assert_allclose(R_m2c @ R_m2c.T, np.eye(3), atol=1e-6)
        assert len(t.split()) == 3
        assert float(time_s) > 0.0

    curves = json.loads((out / CURVES_FILE).read_text())
    for c in (curves["objects"]["fixture"], curves["overall"]):
        assert len(c["proj_2d"]["thresholds_px"]) == len(c["proj_2d"]["accuracy"])
        assert c["add_adi"]["thresholds_diameter"][-1] == pytest.approx(0.5)
        assert c["adds"]["thresholds_mm"][-1] == pytest.approx(100.0)


def test_gt_region_mode_counts_an_invisible_instance_as_failure_without_a_call(dataset: BopDataset) -> None:
    model = oracle_model(dataset)
    seen = dataset.frames()[0]
    hidden = replace(seen.instances[0], visib_fract=0.0, bbox_visib=EMPTY_BBOX)
    frame = replace(seen, im_id=99, instances=(hidden,))
    pts = model_points(dataset.model_path(OBJ_ID), 100)
    results, rows = evaluate_frame(model, frame, np.zeros((H, W, 3), np.uint8), pts, 130.0, quiet(gt_region=True))
    assert rows == []
    assert [(r.pose, r.detected, r.proj_2d_px, r.time_s) for r in results] == [(None, False, np.inf, None)]
    assert isinstance(model.estimator, OracleEstimator)
    assert model.estimator.calls == []


def test_gt_region_poses_are_the_estimates_in_each_visible_instances_region(
    dataset: BopDataset, tmp_path: Path
) -> None:
    model = OnnxModel.load(build_fixture_model(tmp_path / "models", obj_id=OBJ_ID))
    est = PoseEstimator(model.meta, model.predict, EstimatorConfig())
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


@pytest.mark.parametrize(("flags", "weighted"), [([], True), (["--no-weighted-pnp"], False)])
def test_patchpose_eval_weights_the_corners_of_a_calibrated_model_unless_asked_not_to(
    dataset: BopDataset, tmp_path: Path, flags: list[str], weighted: bool
) -> None:
    noise = CornerNoise(median_error_px=(9.0, 7.0, 5.0, 4.5, 4.0, 3.5, 3.5, 3.5), measured_on="x", n_poses=4)
    build_fixture_model(tmp_path / "models", corner_noise=noise)
    out = tmp_path / "out"
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(out)]
    assert main([*argv, "--num-patches", "16", "--no-progress", *flags]) == 0
    reported = json.loads((out / METRICS_FILE).read_text())["objects"]["fixture"]["corner_noise"]
    assert reported == (noise.model_dump(mode="json") if weighted else None)
    assert load_models(tmp_path / "models", [], EstimatorConfig(weighted_pnp=weighted))[0].weighted is weighted


@pytest.mark.parametrize(
    ("flags", "refined", "parts", "rounds"),
    [
        ([], True, True, 2),
        (["--no-refine"], False, True, 2),
        (["--no-refine-parts", "--refine-rotation-rounds", "1"], True, False, 1),
        (["--refine-set", "parts=False,rotation_rounds=3"], True, False, 3),
    ],
)
def test_patchpose_eval_refines_the_poses_of_a_model_with_a_mesh_unless_asked_not_to(
    dataset: BopDataset, tmp_path: Path, flags: list[str], refined: bool, parts: bool, rounds: int
) -> None:
    build_fixture_model(tmp_path / "models", mesh_file=MESH_FILE)
    out = tmp_path / "out"
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(out), "--limit", "2"]
    assert main([*argv, "--num-patches", "16", "--no-progress", *flags]) == 0
    report = json.loads((out / METRICS_FILE).read_text())
    assert report["config"]["estimator"]["refine"] is refined
    assert report["config"]["estimator"]["refine_config"]["parts"] is parts
    assert report["config"]["estimator"]["refine_config"]["rotation"] is True
    assert report["config"]["estimator"]["refine_config"]["rotation_rounds"] == rounds
    posed = report["objects"]["fixture"]["summary"]["n_poses"] if refined else None
    assert report["objects"]["fixture"]["refined_poses"] == posed
    assert load_models(tmp_path / "models", [], EstimatorConfig(refine=refined))[0].refined is refined


@pytest.mark.parametrize(("flags", "candidates"), [([], 3), (["--detect-candidates", "1"], 1)])
def test_patchpose_eval_ranks_three_detections_by_pose_score_unless_asked_not_to(
    dataset: BopDataset, tmp_path: Path, flags: list[str], candidates: int
) -> None:
    build_fixture_model(tmp_path / "models")
    out = tmp_path / "out"
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(out), "--limit", "1"]
    assert main([*argv, "--num-patches", "16", "--no-progress", *flags]) == 0
    assert json.loads((out / METRICS_FILE).read_text())["config"]["estimator"]["detect_candidates"] == candidates
    with pytest.raises(SystemExit) as refused:
        main([*argv, "--detect-candidates", "0"])
    assert refused.value.code == 2


@pytest.mark.parametrize("bad", ["rounds=2", "warp_subpixel=0", "exclusion_px=wide", "scale_range=None"])
def test_patchpose_eval_refuses_refine_settings_that_are_no_config(
    dataset: BopDataset, tmp_path: Path, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as refused:
        main([*argv, "--refine-set", bad])
    assert refused.value.code == 2
    assert "--refine-set" in capsys.readouterr().err


def test_patchpose_eval_refuses_a_calibration_measured_with_another_aggregation_rule(
    dataset: BopDataset, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    noise = CornerNoise(median_error_px=(4.0,) * 8, measured_on="x", n_poses=4, aggregation="median")
    build_fixture_model(tmp_path / "models", corner_noise=noise)
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--limit", "1", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a"), "--aggregation", "mean"]) == 2
    err = capsys.readouterr().err
    assert "measured with the 'median' aggregation, not 'mean'" in err
    assert "patchpose calibrate --aggregation mean); or evaluate with --no-rescale --no-weighted-pnp" in err
    assert main([*argv, "--out", str(tmp_path / "b"), "--aggregation", "median"]) == 0
    assert main([*argv, "--out", str(tmp_path / "c"), "--aggregation", "mean", "--no-weighted-pnp"]) == 0


def test_corner_match_measures_against_the_closest_symmetric_ground_truth() -> None:
    corners = bbox_corners((-50.0, -35.0, -20.0), (50.0, 35.0, 20.0))
    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3)) * [50.0, 35.0, 20.0]
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z: a symmetry of this box
    symmetries = np.stack([np.eye(4), flip])
    R_gt, t_gt = quat_wxyz_to_R((0.9, 0.2, -0.3, 0.1)), np.array([20.0, -10.0, 700.0])
    inst = GtInstance(OBJ_ID, R_gt, t_gt, 1.0, (0, 0, 1, 1), (0, 0, 1, 1))
    R_est = R_gt @ flip[:3, :3]  # the same box, turned by its symmetry
    uv = project(corners, K, R_est, t_gt) + np.array([3.0, 4.0])
    pose = PoseResult(R_est, t_gt, uv, 0.5, 8, Region(0, 0, 1, 1))
    m = corner_match(pose, inst, corners, pts, K, symmetries)
    np.testing.assert_allclose(m.R_gt, R_est, atol=1e-9)  # not the annotated R_gt
    np.testing.assert_allclose(m.error_px, 5.0, atol=1e-6)
    np.testing.assert_allclose(m.gt_2d, uv - [3.0, 4.0], atol=1e-6)
    np.testing.assert_array_equal(m.ranks, depth_ranks(corners, R_est, t_gt))
    alone = corner_match(pose, inst, corners, pts, K, np.eye(4)[None])
    assert (alone.error_px > 5.5).any()  # without the symmetry, the annotated pose is the only ground truth
