"""``patchpose eval`` of holistic baselines: evaluate_models end to end on the fake BOP set, load_models dispatch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import project
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import PoseEstimator
from tests.onnx_fixture import build_fixture_model
from training.baselines.config import preset
from training.baselines.export import export_baseline
from training.baselines.runtime import HolisticEstimator, normalised_from_image, region_centre
from training.baselines.train import baseline_metadata
from training.bop import BopDataset
from training.eval.cli import main
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import DetectedBy, EvalModel, load_models
from training.eval.run import evaluate_models
from training.eval.scoring import gt_region

from ..fake_bop import OBJ_ID
from .test_export import CAMERA, baseline_checkpoint

SIDE = 120


def test_a_perfect_baseline_scores_perfectly_through_evaluate_models(fake_bop: Path) -> None:
    """An oracle BB8 (the ground-truth corners of each ground-truth region, in evaluation order) goes through the
    estimator, PnP and the metrics: every instance posed, 2D error ~0."""
    ds = BopDataset(fake_bop, "test")
    meta = baseline_metadata("fake_bb8", ds.models_info[OBJ_ID], preset("bb8"), CAMERA, SIDE, None)
    answers: list[NDArray[np.float32]] = []
    for f in ds.frames():
        (inst,) = f.instances
        c = region_centre(gt_region(inst, SIDE))
        xy = project(meta.corners_3d(), f.K, inst.R_m2c, inst.t_m2c)
        answers.append(normalised_from_image(xy, c, SIDE).reshape(1, 16).astype(np.float32))

    def oracle(x: NDArray[np.float32]) -> NDArray[np.float32]:
        assert x.shape == (1, 3, 64, 64)
        return answers.pop(0)

    model = EvalModel(meta=meta, estimator=HolisticEstimator(meta, oracle))
    ev = evaluate_models(ds, [model], EvalConfig(gt_region=True, progress=False))
    assert answers == []  # one call per instance, in order
    s = ev.metrics["objects"]["fake_bb8"]["summary"]
    assert (s["n_instances"], s["pose_rate"], s["proj_2d_5px"], s["add_adi_10pct"]) == (3, 1.0, 1.0, 1.0)
    assert s["errors"]["proj_2d_px"]["median"] < 0.01
    assert len(ev.rows) == 3
    with pytest.raises(EvaluationError, match="--gt-region"):  # no detector: detection in the loop is impossible
        evaluate_models(ds, [model], EvalConfig(gt_region=False, progress=False))


def test_load_models_builds_holistic_estimators_with_a_patch_detector(fake_bop: Path, tmp_path: Path) -> None:
    baselines = tmp_path / "models_baselines"
    export_baseline(baseline_checkpoint(tmp_path, "cpm"), baselines / "fake_cpm")
    patches = tmp_path / "models"
    build_fixture_model(patches, "patchbox", obj_id=OBJ_ID)

    (alone,) = load_models(baselines, [], PipelineConfig())
    assert isinstance(alone.estimator, HolisticEstimator)
    assert alone.estimator.detector is None
    assert alone.refined is False
    (refining,) = load_models(baselines, [], PipelineConfig(refine=True))  # the exported mesh is read: refined
    assert refining.meta.mesh_file is not None
    assert refining.refined is True
    assert isinstance(refining.estimator, HolisticEstimator)
    assert refining.estimator.config.refine is True
    (m,) = load_models(baselines, ["fake_cpm"], PipelineConfig(), detector_models_dir=patches)
    assert isinstance(m.estimator, HolisticEstimator)
    assert m.estimator.detector is not None
    (patch,) = load_models(patches, [], PipelineConfig())
    assert isinstance(patch.estimator, PoseEstimator)

    ds = BopDataset(fake_bop, "test")
    image = ds.rgb(ds.frames()[0])
    assert m.estimator.detector(image) == [d.region for d in patch.estimator.detect(image, max_instances=8)]
    ev = evaluate_models(ds, [m], EvalConfig(gt_region=False, progress=False))  # detection in the loop
    assert ev.metrics["objects"]["fake_cpm"]["summary"]["n_instances"] == 3

    with pytest.raises(EvaluationError, match="exactly one patch network"):
        load_models(baselines, [], PipelineConfig(), detector_models_dir=baselines)


def test_a_patch_network_with_detector_models_poses_in_that_detectors_regions(fake_bop: Path, tmp_path: Path) -> None:
    """The comparison's shared detection: a patch network loaded with ``detector_models_dir`` estimates in the
    regions of the other directory's patch network, exactly as if it had been given them."""
    build_fixture_model(tmp_path / "candidates", "candidate", obj_id=OBJ_ID)
    build_fixture_model(tmp_path / "detectors", "detector", obj_id=OBJ_ID)
    (m,) = load_models(tmp_path / "candidates", [], PipelineConfig(), detector_models_dir=tmp_path / "detectors")
    assert isinstance(m.estimator, DetectedBy)
    (det,) = load_models(tmp_path / "detectors", [], PipelineConfig())
    assert isinstance(det.estimator, PoseEstimator)

    ds = BopDataset(fake_bop, "test")
    image, K = ds.rgb(ds.frames()[0]), ds.frames()[0].K
    regions = m.estimator.detector(image)
    assert regions == [d.region for d in det.estimator.detect(image, max_instances=8)]
    assert regions, "the fixture detector finds the fixture object"
    poses, timings = m.estimator.estimate(image, K, seed=3)
    alone, _ = m.estimator.estimator.estimate(image, K, region=regions[0], seed=3)
    assert [p.region for p in poses] == [regions[0]] == [p.region for p in alone]
    np.testing.assert_array_equal(poses[0].t_m2c, alone[0].t_m2c)
    assert timings.detect_ms > 0
    assert timings.infer_ms > 0
    none, _ = m.estimator.estimate(image, K, seed=3, max_instances=0)
    assert none == []


def test_eval_cli_detects_for_baselines_with_detector_models_and_refuses_without(
    fake_bop: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    baselines = tmp_path / "models_baselines"
    export_baseline(baseline_checkpoint(tmp_path, "cpm"), baselines / "fake_cpm")
    build_fixture_model(tmp_path / "models", "patchbox", obj_id=OBJ_ID)
    args = ["--dataset", str(fake_bop), "--models", str(baselines), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "no_detector")]) == 2
    assert "--gt-region" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "ev"), "--detector-models", str(tmp_path / "models")]) == 0
    assert (tmp_path / "ev" / "metrics.json").is_file()
