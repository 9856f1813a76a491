"""bench/refine_sweep.py: the refinement replayed on a results.csv whose distances are 6 % too far."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.refine import RefineConfig
from tests.bench.scripts import load_script
from tests.training.test_evaluate import OBJ_ID, write_tiny_bop
from training.evaluate import RESULTS_FILE, ResultRow, write_results_csv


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
    with pytest.raises(TypeError):
        bench.parse_setting("rounds=1")
