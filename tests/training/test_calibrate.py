"""``patchpose calibrate`` on the fixture network and a tiny BOP split: what it measures and what it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.model import MODEL_FILE, OnnxModel
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import CalibrationMismatchError, Components, PoseEstimator
from tests.onnx_fixture import build_fixture_model
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.calibrate import REPORT_FILE, main, pose_errors
from training.eval.estimators import load_models
from training.research.aggregation import get_aggregation

FAR_MM = 900.0


@pytest.fixture
def model_dir(tmp_path: Path) -> Path:
    path = build_fixture_model(tmp_path / "models", obj_id=OBJ_ID).parent
    (path / "config.json").write_text(json.dumps({"train": {"distance_range_mm": [500.0, FAR_MM]}}))
    return path


def test_calibrate_stores_the_corner_noise_and_the_median_bias_that_makes_the_estimator_unbiased(
    model_dir: Path, tmp_path: Path
) -> None:
    dataset = write_tiny_bop(tmp_path / "bop")
    assert OnnxModel.load(model_dir / MODEL_FILE).meta.rescale is None
    assert not load_models(model_dir.parent, [], PipelineConfig(rescale=True))[0].rescaled  # nothing to rescale by

    argv = ["--model", str(model_dir), "--dataset", str(dataset.root), "--split", "test", "--num-patches", "16"]
    assert main([*argv, "--no-progress"]) == 0

    model = OnnxModel.load(model_dir / MODEL_FILE)
    cal = model.meta.rescale
    assert cal is not None
    assert (cal.distance_mm, cal.passes, cal.measured_on) == (FAR_MM, 1, "bop/test")
    report = json.loads((model_dir / REPORT_FILE).read_text())
    weighted = report["relative_depth_error"]["rescaled_weighted"]
    assert cal.depth_bias == pytest.approx(weighted["median"])
    assert cal.n_images == weighted["n_poses"] > 0
    assert report["relative_depth_error"]["single_pass"]["n_poses"] > 0

    noise = model.meta.corner_noise
    assert noise is not None
    assert report["corner_noise"] == noise.model_dump(mode="json")
    unweighted = PoseEstimator(model.meta, model.predict, PipelineConfig(rescale=True))
    measured = pose_errors(unweighted, dataset, num_patches=16, seed=0, limit=None, progress=False)
    assert noise.n_poses == len(measured.corner_px) > 0
    pairs = list(zip(measured.corner_px, measured.ranks, strict=True))
    by_rank = [np.median([e[list(r).index(k)] for e, r in pairs]) for k in range(8)]
    np.testing.assert_allclose(noise.median_error_px, by_rank, rtol=1e-6)

    est = PoseEstimator(model.meta, model.predict, PipelineConfig(rescale=True, weighted_pnp=True))
    after = pose_errors(est, dataset, num_patches=16, seed=0, limit=None, progress=False)
    assert abs(cal.depth_bias) > 0.01  # the template network is biased when shown the box at 900 mm ...
    assert abs(float(np.median(after.relative))) < 1e-9  # ... and calibrated, it is not (on the same split)
    assert load_models(model_dir.parent, [], PipelineConfig(rescale=True))[0].rescaled
    assert not load_models(model_dir.parent, [], PipelineConfig(rescale=False))[0].rescaled


def test_calibrate_without_a_distance_or_a_model_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dataset = write_tiny_bop(tmp_path / "bop")
    bare = build_fixture_model(tmp_path / "models", obj_id=OBJ_ID).parent
    argv = ["--dataset", str(dataset.root), "--split", "test", "--no-progress"]
    assert main(["--model", str(bare), *argv]) == 2
    assert "--distance" in capsys.readouterr().err
    assert main(["--model", str(tmp_path / "none"), *argv]) == 2
    assert OnnxModel.load(bare / MODEL_FILE).meta.rescale is None


def test_calibrate_for_another_aggregation_rule_records_it_and_other_rules_refuse_the_calibration(
    model_dir: Path, tmp_path: Path
) -> None:
    dataset = write_tiny_bop(tmp_path / "bop")
    argv = ["--model", str(model_dir), "--dataset", str(dataset.root), "--split", "test", "--num-patches", "16"]
    assert main([*argv, "--aggregation", "proximity", "--no-progress"]) == 0
    model = OnnxModel.load(model_dir / MODEL_FILE)
    assert model.meta.rescale is not None
    assert model.meta.corner_noise is not None
    assert model.meta.rescale.aggregation == model.meta.corner_noise.aggregation == "proximity"
    for config in (PipelineConfig(rescale=True), PipelineConfig(weighted_pnp=True)):  # the mean's
        with pytest.raises(CalibrationMismatchError, match="'proximity' aggregation, not 'mean'"):
            PoseEstimator(model.meta, model.predict, config)
    PoseEstimator(model.meta, model.predict, PipelineConfig(rescale=False, weighted_pnp=False))  # uncalibrated: fine
    calibrated = PipelineConfig(rescale=True, weighted_pnp=True)
    proximity = Components(aggregation=get_aggregation("proximity"))
    est = PoseEstimator(model.meta, model.predict, calibrated, components=proximity)
    after = pose_errors(est, dataset, num_patches=16, seed=0, limit=None, progress=False)
    assert abs(float(np.median(after.relative))) < 1e-9  # unbiased under the rule it was calibrated for


def test_a_model_too_far_off_is_one_clear_sentence_not_a_validation_traceback(
    model_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import training.calibrate as calibrate_module

    dataset = write_tiny_bop(tmp_path / "bop")
    far_off = calibrate_module.PoseErrors(
        relative=(28.08, 28.08), corner_px=((50.0,) * 8, (60.0,) * 8), ranks=(tuple(range(8)),) * 2, failures=0
    )
    monkeypatch.setattr(calibrate_module, "pose_errors", lambda *a, **k: far_off)
    argv = ["--model", str(model_dir), "--dataset", str(dataset.root), "--split", "test", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "too far off to calibrate" in err
    assert "+2808 %" in err
    assert "Traceback" not in err
    assert "validation error" not in err
    assert OnnxModel.load(model_dir / MODEL_FILE).meta.rescale is None  # nothing written
