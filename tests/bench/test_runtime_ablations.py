"""``bench/runtime_ablations.py`` smoke test on the fake BOP set with the fixture network."""

from __future__ import annotations

import json
import struct
from pathlib import Path

from service.metadata import CameraIntrinsics
from tests.bench.scripts import load_script
from tests.onnx_fixture import build_fixture_model
from tests.training.fake_bop import OBJ_ID, write_fake_bop
from training.plots import DPI, PANEL_IN


def test_settings_share_the_uniform_gt_runs() -> None:
    bench = load_script("runtime_ablations")
    s = bench.settings([1, 16], [16], "gt")
    assert [(x.ablation, x.num_patches, x.sampling) for x in s] == [
        ("patches", 1, "uniform"),
        ("patches", 16, "uniform"),
        ("sampling", 16, "uniform"),
        ("sampling", 16, "mask"),
    ]
    assert len({x.key for x in s}) == 3  # (b)'s uniform arm is (a)'s run
    assert len({x.key for x in bench.settings([16], [16], "detect")}) == 3


def test_smoke_run_writes_json_table_and_plot(tmp_path: Path) -> None:
    bench = load_script("runtime_ablations")
    root = write_fake_bop(tmp_path / "bop", n_train=1, n_test=3)
    # the fake set's own camera: the mask sampler's centres are pixels of the model's camera
    camera = CameraIntrinsics(fx=286.0, fy=286.0, cx=160.0, cy=120.0, width=320, height=240)
    build_fixture_model(tmp_path / "models", obj_id=OBJ_ID, region_size_px=96, camera=camera)
    out = tmp_path / "out"
    argv = ["--dataset", str(root), "--models", str(tmp_path / "models"), "--out", str(out), "--limit", "2"]
    assert bench.main([*argv, "--patches", "1", "16", "--mask-patches", "16"]) == 0
    report = json.loads((out / bench.JSON_FILE).read_text())
    runs = report["runs"]
    assert [(r["ablation"], r["num_patches"], r["sampling"]) for r in runs] == [
        ("patches", 1, "uniform"),
        ("patches", 16, "uniform"),
        ("sampling", 16, "uniform"),
        ("sampling", 16, "mask"),
    ]
    assert all(r["summary"]["n_instances"] == 2 for r in runs)
    assert all(r["gt_region"] for r in runs)
    assert runs[1]["summary"] == runs[2]["summary"]
    assert set(runs[3]["objects"]) == {"fixture"}
    assert runs[3]["curves"]["n_instances"] == 2
    table = (out / bench.TABLE_FILE).read_text().splitlines()
    assert len(table) == 2 + len(runs)
    assert "| sampling | mask | gt | 16 | 2 |" in table[-1]
    png = (out / bench.PLOT_FILE).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (round(2 * PANEL_IN[0] * DPI), round(PANEL_IN[1] * DPI))
    assert bench.main([*argv, "--patches", "0"]) == 2
