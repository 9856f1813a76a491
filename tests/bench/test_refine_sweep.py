"""bench/refine_sweep.py: the refinement replayed on a results.csv whose distances are 6 % too far."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.geometry import rotation_angle_deg
from service.refinement.config import RefineConfig
from service.refinement.rotation import camera_axes_rotation
from tests.bench.scripts import load_script
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.eval.results_csv import RESULTS_FILE, ResultRow, write_results_csv


def test_replayed_refinement_recovers_the_distance_of_the_unoccluded_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench = load_script("refine_sweep")
    dataset = write_tiny_bop(tmp_path / "bop")
    rows = [
        ResultRow(f.scene_id, f.im_id, OBJ_ID, 0.5, f.instances[0].R_m2c, 1.06 * f.instances[0].t_m2c, 0.01)
        for f in dataset.frames()
    ]
    run = tmp_path / "run"
    run.mkdir()
    write_results_csv(rows, run / RESULTS_FILE)
    r = bench.replay(run / RESULTS_FILE, dataset, RefineConfig())
    unoccluded = r.visib >= 0.99
    assert unoccluded.any()
    assert not r.ok_before.any()  # 6 % of ~700 mm is far beyond 10 % of the diameter
    # the tiny split's silhouettes are hard-edged masks, drawn about half a pixel large: within 3 %, not at 0
    assert np.abs(r.relative_after[unoccluded]).max() < 0.03
    assert (r.seconds > 0).all()
    argv = ["--dataset", str(dataset.root), "--runs", str(run), "--set", "default", "--set", "exclusion_px=0"]
    assert bench.main(argv) == 0
    table = capsys.readouterr().out.strip().splitlines()
    assert len(table) == 4  # header, rule, one row per setting
    assert "| run | exclusion_px=0 |" in table[3]


def test_settings_parse_into_refine_configs() -> None:
    bench = load_script("refine_sweep")
    assert bench.parse_setting("default") == RefineConfig()
    cfg = bench.parse_setting("exclusion_px=0, band_px=40")
    assert (cfg.exclusion_px, cfg.band_px, cfg.band_fraction) == (0, 40, RefineConfig().band_fraction)
    steps = bench.parse_setting("rotation_steps_deg=(2.0, 1.0), parts=True")
    assert (steps.rotation_steps_deg, steps.parts) == ((2.0, 1.0), True)
    with pytest.raises(ValueError, match="unknown refine settings"):
        bench.parse_setting("rounds=1")


def test_truth_starts_turn_the_truth_by_the_angle_and_move_it_by_the_fraction() -> None:
    bench = load_script("refine_sweep")
    R_gt = camera_axes_rotation((20.0, -35.0, 50.0))
    t_gt = np.array([30.0, -20.0, 700.0])
    distances = set()
    for seed in range(8):
        R, t = bench.TruthStart(12.0, 0.06).pose(R_gt, t_gt, np.random.default_rng(seed))
        assert rotation_angle_deg(R, R_gt) == pytest.approx(12.0)
        np.testing.assert_allclose(np.cross(t, t_gt), 0.0, atol=1e-9)  # along the viewing direction
        distances.add(round(float(np.linalg.norm(t) / np.linalg.norm(t_gt)), 9))
    assert distances == {0.94, 1.06}  # nearer and farther


def test_replay_from_the_truth_replaces_the_runs_poses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_script("refine_sweep")
    dataset = write_tiny_bop(tmp_path / "bop")
    rows = [  # the run's poses are far off; only its frames count
        ResultRow(f.scene_id, f.im_id, OBJ_ID, 0.5, f.instances[0].R_m2c, 1.3 * f.instances[0].t_m2c, 0.01)
        for f in dataset.frames()
    ]
    run = tmp_path / "run"
    run.mkdir()
    write_results_csv(rows, run / RESULTS_FILE)
    cfg = RefineConfig(rotation=True)
    at_truth = bench.replay(run / RESULTS_FILE, dataset, cfg, bench.TruthStart(0.0, 0.0))
    assert at_truth.ok_before.all()
    assert at_truth.proj_before.all()
    assert at_truth.unrefined == 0
    np.testing.assert_allclose(at_truth.rotation_before_deg, 0.0, atol=1e-3)  # arccos near 1
    turned = bench.replay(run / RESULTS_FILE, dataset, cfg, bench.TruthStart(5.0, 0.0))
    np.testing.assert_allclose(turned.rotation_before_deg, 5.0, atol=1e-3)
    assert not np.allclose(turned.rotation_after_deg, 5.0, atol=0.1)  # measured on the refined poses
    argv = ["--dataset", str(dataset.root), "--runs", str(run), "--truth-start", "0", "0"]
    assert bench.main(argv) == 0
    table = capsys.readouterr().out.strip().splitlines()
    assert "| run from the truth 0°, 0 % | default |" in table[2]
    assert "| rotation < 8° |" in table[0]
    assert "| 1.00 → " in table[2]  # every start within 8 degrees


def test_a_pose_whose_silhouette_is_off_the_image_stands_unrefined(tmp_path: Path) -> None:
    bench = load_script("refine_sweep")
    dataset = write_tiny_bop(tmp_path / "bop")
    f = dataset.frames()[0]
    off = f.instances[0].t_m2c + np.array([5000.0, 0.0, 0.0])  # far to the right of the image
    run = tmp_path / "run"
    run.mkdir()
    row = ResultRow(f.scene_id, f.im_id, OBJ_ID, 0.5, f.instances[0].R_m2c, off, 0.01)
    write_results_csv([row], run / RESULTS_FILE)
    r = bench.replay(run / RESULTS_FILE, dataset, RefineConfig())
    assert r.unrefined == 1
    assert not r.ok_after.any()
    np.testing.assert_allclose(r.relative_after, np.linalg.norm(off) / np.linalg.norm(f.instances[0].t_m2c) - 1.0)
