"""bench/depth_bias.py: relative depth errors of a results.csv against the ground truth, and the plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.bench.scripts import load_script
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.eval.results_csv import RESULTS_FILE, ResultRow, write_results_csv


def test_errors_match_scaled_translations_and_the_plot_is_written(tmp_path: Path) -> None:
    bench = load_script("depth_bias")
    dataset = write_tiny_bop(tmp_path / "bop")
    frames = dataset.frames()
    factors = np.linspace(0.9, 1.2, len(frames))
    rows = [
        ResultRow(f.scene_id, f.im_id, OBJ_ID, 0.5, f.instances[0].R_m2c, k * f.instances[0].t_m2c, 0.01)
        for f, k in zip(frames, factors, strict=True)
    ]
    run = tmp_path / "run"
    run.mkdir()
    write_results_csv(rows, run / RESULTS_FILE)
    e = bench.depth_errors(run / RESULTS_FILE, dataset)
    np.testing.assert_allclose(np.sort(e.relative), np.sort(factors - 1.0), atol=1e-6)
    assert e.summary()["median"] == pytest.approx(float(np.median(factors - 1.0)), abs=1e-6)
    # the true rotation: AD{D|I} is |k - 1| |t_gt| for every point, and 0 once the distance is made true
    info = dataset.models_info[OBJ_ID]
    dist = {round(float(np.linalg.norm(f.instances[0].t_m2c)), 6): k for f, k in zip(frames, factors, strict=True)}
    want = [abs(dist[round(d, 6)] - 1.0) * d < 0.1 * info.diameter_mm for d in e.distance_mm]
    np.testing.assert_array_equal(e.add_ok, want)
    assert 0 < e.add_ok.sum() < len(frames)  # the factors straddle the threshold
    assert e.add_ok_true_distance.all()
    assert e.summary()["add_rate_true_distance"] == 1.0
    out = tmp_path / "plot.png"
    assert bench.main(["--dataset", str(dataset.root), "--runs", str(run), "--out", str(out)]) == 0
    assert out.stat().st_size > 0
