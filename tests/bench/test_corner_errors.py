"""``bench/corner_errors.py``: the similarity split of corner errors, and a run on the fixture network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.model import OnnxModel
from service.pipeline.config import PAPER
from service.pipeline.estimator import PoseEstimator
from tests.bench.scripts import load_script
from tests.onnx_fixture import build_fixture_model
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.calibrate import pose_errors


def test_similarity_fit_recovers_a_known_shift_scale_and_residual() -> None:
    bench = load_script("corner_errors")
    rng = np.random.default_rng(0)
    gt = rng.uniform(100, 300, (8, 2))
    g = gt - gt.mean(axis=0)
    perp = 0.05 * g @ np.array([[0.0, -1.0], [1.0, 0.0]])  # orthogonal to every g_i: neither shift nor scale
    est = gt.mean(axis=0) + np.array([3.0, -2.0]) + 0.93 * g + perp
    fit = bench.similarity_fit(est, gt)
    np.testing.assert_allclose(fit.shift, [3.0, -2.0], atol=1e-9)
    assert fit.scale == pytest.approx(-0.07)
    assert fit.residual == pytest.approx(0.05 * np.linalg.norm(g, axis=1).mean())
    exact = bench.similarity_fit(gt, gt)
    assert (np.abs(exact.shift).max(), exact.scale, exact.residual) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_measure_and_the_table_on_the_fixture_network(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_script("corner_errors")
    dataset = write_tiny_bop(tmp_path / "bop")
    model = OnnxModel.load(build_fixture_model(tmp_path / "models", obj_id=OBJ_ID))
    est = PoseEstimator(model.meta, model.predict, PAPER)
    rows, failures = bench.measure(est, dataset, limit=None)
    depth = pose_errors(est, dataset, num_patches=64, seed=0, limit=None, progress=False)
    assert len(rows) == len(depth.relative) > 0  # one row per pose the estimator finds, the same poses
    assert failures == depth.failures
    assert all(np.isfinite(r.proj_2d_px) and r.fit.residual >= 0 for r in rows)
    np.testing.assert_allclose([r.corner_px for r in rows], depth.corner_px)  # calibrate measures the same errors
    np.testing.assert_array_equal([r.ranks for r in rows], depth.ranks)

    argv = ["--dataset", str(dataset.root), "--split", "test", "--models", str(tmp_path / "models")]
    assert bench.main([*argv, "--objects", model.meta.name]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2] == bench.HEADER.splitlines()[0]
    # an uncalibrated model has no rescaled pass: one row, the single pass's
    assert [line.split(" | ")[0] for line in out[4:5]] == [f"| {model.meta.name}, single"]
    assert not out[5]
    assert out[4] == bench.summary_line(f"{model.meta.name}, single", rows, failures)
    ranks_at = out.index(bench.RANK_HEADER.splitlines()[0])
    assert out[ranks_at + 2 :] == [bench.rank_line(f"{model.meta.name}, single", rows)]
