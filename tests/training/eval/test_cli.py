"""``patchpose eval`` end to end (:mod:`training.eval.cli`) with the fixture network on the tiny BOP split."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import onnxruntime
import pytest

from service.metadata import CornerNoise
from service.pipeline.config import PipelineConfig
from tests.onnx_fixture import MESH_FILE, build_fixture_model
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.bop import BopDataset
from training.eval.cli import main
from training.eval.estimators import load_models
from training.eval.report import CURVES_FILE, METRICS_FILE
from training.eval.results_csv import RESULTS_FILE, RESULTS_HEADER
from training.eval.stats import OCCLUSION_BINS

SUMMARY_KEYS = {
    "n_instances",
    "n_images",
    "n_poses",
    "pose_rate",
    "detection_rate",
    "proj_2d_5px",
    "add_adi_10pct",
    "auc_add_adi_10cm",
    "auc_adds_10cm",
    "ar",
    "ar_vsd",
    "ar_mssd",
    "ar_mspd",
    "errors",
    "timing_ms",
}


def test_patchpose_eval_with_the_fixture_network_writes_bop_results(
    dataset: BopDataset, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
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
    # the paper's AUC ADD(-S) and AUC ADD-S, AR null without depth; every vertex of the model by default
    assert metrics["config"]["max_model_points"] is None
    assert metrics["config"]["model_points"] == "every vertex"
    assert metrics["objects"]["fixture"]["model_points"] == 8
    assert summary["ar"] is None
    assert summary["ar_vsd"] is None
    assert 0.0 <= summary["ar_mssd"] <= 1.0
    assert "AUC ADD(-S)" in metrics["notes"]["auc_add_adi_10cm"]
    line = capsys.readouterr().out
    assert "AUC ADD(-S) " in line
    assert "AR null (VSD null, MSSD " in line

    curves = json.loads((out / CURVES_FILE).read_text())
    for c in (curves["objects"]["fixture"], curves["overall"]):
        assert len(c["proj_2d"]["thresholds_px"]) == len(c["proj_2d"]["accuracy"])
        assert c["add_adi"]["thresholds_diameter"][-1] == pytest.approx(0.5)
        assert c["adds"]["thresholds_mm"][-1] == pytest.approx(100.0)


def test_patchpose_eval_samples_model_points_and_skips_vsd_when_asked(tmp_path: Path) -> None:
    deep = write_tiny_bop(tmp_path / "deep", with_depth=True)
    build_fixture_model(tmp_path / "models")
    argv = ["--dataset", str(deep.root), "--models", str(tmp_path / "models"), "--num-patches", "16", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    full = json.loads((tmp_path / "a" / METRICS_FILE).read_text())
    assert full["config"]["vsd"] is True
    assert full["overall"]["summary"]["ar"] is not None
    assert main([*argv, "--out", str(tmp_path / "b"), "--no-vsd", "--max-model-points", "4"]) == 0
    light = json.loads((tmp_path / "b" / METRICS_FILE).read_text())
    assert (light["config"]["vsd"], light["config"]["max_model_points"]) == (False, 4)
    assert light["config"]["model_points"] == "<= 4"
    assert light["objects"]["fixture"]["model_points"] == 4
    assert light["overall"]["summary"]["ar"] is None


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
    assert load_models(tmp_path / "models", [], PipelineConfig(weighted_pnp=weighted))[0].weighted is weighted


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
    assert report["config"]["pipeline"]["refine"] is refined
    assert report["config"]["pipeline"]["refine_config"]["parts"] is parts
    assert report["config"]["pipeline"]["refine_config"]["rotation"] is True
    assert report["config"]["pipeline"]["refine_config"]["rotation_rounds"] == rounds
    posed = report["objects"]["fixture"]["summary"]["n_poses"] if refined else None
    assert report["objects"]["fixture"]["refined_poses"] == posed
    assert load_models(tmp_path / "models", [], PipelineConfig(refine=refined))[0].refined is refined


@pytest.mark.parametrize(("flags", "candidates"), [([], 3), (["--detect-candidates", "1"], 1)])
def test_patchpose_eval_ranks_three_detections_by_pose_score_unless_asked_not_to(
    dataset: BopDataset, tmp_path: Path, flags: list[str], candidates: int
) -> None:
    build_fixture_model(tmp_path / "models")
    out = tmp_path / "out"
    argv = ["--dataset", str(dataset.root), "--models", str(tmp_path / "models"), "--out", str(out), "--limit", "1"]
    assert main([*argv, "--num-patches", "16", "--no-progress", *flags]) == 0
    assert json.loads((out / METRICS_FILE).read_text())["config"]["pipeline"]["detect_candidates"] == candidates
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


def test_patchpose_eval_applies_and_records_the_sensor_effects(tmp_path: Path) -> None:
    root = write_tiny_bop(tmp_path / "bop").root
    build_fixture_model(tmp_path / "models")
    argv = ["--dataset", str(root), "--models", str(tmp_path / "models"), "--num-patches", "16", "--no-progress",
            "--no-vsd", "--limit", "2"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "a"), "--sensor", "jpeg,gamma", "--sensor-seed", "7"]) == 0
    config = json.loads((tmp_path / "a" / METRICS_FILE).read_text())["config"]
    assert (config["sensor"], config["sensor_seed"]) == (["gamma", "jpeg"], 7)
    assert main([*argv, "--out", str(tmp_path / "b"), "--sensor", "all"]) == 0
    assert len(json.loads((tmp_path / "b" / METRICS_FILE).read_text())["config"]["sensor"]) == 7
    with pytest.raises(SystemExit):
        main([*argv, "--out", str(tmp_path / "c"), "--sensor", "sepia"])
