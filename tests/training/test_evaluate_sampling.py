"""``EvalConfig.sampling = "mask"``: the oracle puts every patch on the visible object; and per-bin curves."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from service.estimator import PoseEstimator, Region
from service.model import OnnxModel
from tests.onnx_fixture import build_fixture_model
from tests.training.test_evaluate import OracleEstimator, write_tiny_bop
from training.bop import BopDataset
from training.evaluate import (
    OCCLUSION_BINS,
    EvalConfig,
    EvalModel,
    EvaluationError,
    evaluate_models,
    oracle_centres,
)


class CentrePixels:
    """The fixture network, recording the RGB (0-255) of every patch's centre pixel it is given."""

    def __init__(self, model: OnnxModel) -> None:
        self.model = model
        self.pixels: list[NDArray[np.float64]] = []

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        m = self.model.meta
        c = m.patch_size // 2
        rgb = patches[:, :, c, c] * np.asarray(m.std, np.float32) + np.asarray(m.mean, np.float32)
        self.pixels.append(255.0 * rgb.astype(np.float64))
        return self.model.predict(patches)


def recording_model(tmp_path: Path) -> tuple[EvalModel, CentrePixels]:
    onnx = OnnxModel.load(build_fixture_model(tmp_path / "models"))
    recorder = CentrePixels(onnx)
    return EvalModel(meta=onnx.meta, estimator=PoseEstimator(onnx.meta, recorder)), recorder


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


def test_curves_per_occlusion_bin(tmp_path: Path) -> None:
    ds: BopDataset = write_tiny_bop(tmp_path / "bop")
    model, _ = recording_model(tmp_path)
    ev = evaluate_models(ds, [model], EvalConfig(num_patches=16, gt_region=True, progress=False))
    by_occ = ev.curves["by_occlusion"]
    assert list(by_occ["overall"]) == [b.name for b in OCCLUSION_BINS]
    counts = {name: (c or {}).get("n_instances", 0) for name, c in by_occ["overall"].items()}
    expected = {b.name: sum(b.contains(r.visib_fract) for r in ev.results) for b in OCCLUSION_BINS}
    assert counts == expected
    assert counts["0 %"] == 2
    assert ev.curves["overall"]["n_instances"] == 4
    assert by_occ["objects"]["fixture"] == by_occ["overall"]
    assert any(c is None for c in by_occ["overall"].values())
