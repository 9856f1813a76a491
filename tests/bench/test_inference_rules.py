"""``bench/inference_rules.py`` on a two-bin fake suite with the fixture network."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from service.pipeline.config import PAPER
from tests.bench.scripts import load_script
from tests.onnx_fixture import build_fixture_model
from tests.training.fake_bop import OBJ_ID, write_fake_bop
from training.bop import BopDataset
from training.eval.config import EvalConfig
from training.eval.estimators import load_models
from training.eval.run import evaluate_models
from training.eval.stats import summarise
from training.research.rules import ResearchRules


def fake_suite(root: Path) -> Path:
    """``root/fixture`` with splits ``test_shapes_0`` and ``test_shapes_40-60`` (the same 3 frames)."""
    obj = write_fake_bop(root / "fixture", n_train=1, n_test=3)
    (obj / "test").rename(obj / "test_shapes_0")
    shutil.copytree(obj / "test_shapes_0", obj / "test_shapes_40-60")
    return root


def test_variants_change_only_their_fields() -> None:
    bench = load_script("inference_rules")
    assert bench.variant_config("mean") == (PAPER, ResearchRules())
    assert bench.variant_config("multi") == (PAPER, ResearchRules(pose_rule="multi"))
    assert bench.variant_config("guided")[1].sampling == "guided"
    assert bench.variant_config("median")[1].aggregation == "median"
    assert bench.variant_config("proximity") == (PAPER, ResearchRules(aggregation="proximity"))
    assert bench.variant_config("weighted") == (replace(PAPER, rescale=True, weighted_pnp=True), ResearchRules())
    with pytest.raises(KeyError, match="unknown variant"):
        bench.variant_config("best")
    assert bench.split_names(["shapes", "objects"], ["0", "40-60"]) == [
        "test_shapes_0",
        "test_shapes_40-60",
        "test_objects_0",
        "test_objects_40-60",
    ]
    assert bench.bin_of("test_objects_40-60") == "40-60"


def test_smoke_run_pools_kinds_per_bin_and_matches_eval(tmp_path: Path) -> None:
    bench = load_script("inference_rules")
    suite = fake_suite(tmp_path / "suite")
    models = tmp_path / "models"
    build_fixture_model(models, obj_id=OBJ_ID, region_size_px=96)
    out = tmp_path / "out"
    argv = ["--suite", str(suite), "--objects", "fixture", "--models", str(models), "--kinds", "shapes"]
    argv += ["--bins", "0", "40-60", "--limit", "2", "--out", str(out)]
    assert bench.main([*argv, "--variants", "mean", "multi", "guided"]) == 0
    report = json.loads((out / bench.JSON_FILE).read_text())
    assert report["splits"] == ["test_shapes_0", "test_shapes_40-60"]
    assert list(report["runs"]) == ["mean", "multi", "guided"]
    for run in report["runs"].values():
        assert set(run["bins"]) == {"0", "40-60"}
        assert all(s["n_instances"] == 2 for s in run["bins"].values())
        assert set(run["objects"]) == {"fixture"}
    # the "mean" variant is exactly patchpose eval's default run on the same split
    config = EvalConfig(split="test_shapes_0", limit=2, gt_region=True, progress=False)
    direct = evaluate_models(
        BopDataset(suite / "fixture", "test_shapes_0"), load_models(models, ["fixture"], PAPER), config
    )
    got = dict(report["runs"]["mean"]["splits"]["test_shapes_0"])
    want = json.loads(json.dumps(summarise(direct.results)))
    assert got.pop("timing_ms")  # wall-clock times differ between runs
    assert want.pop("timing_ms")
    assert got == want
    table = (out / bench.TABLE_FILE).read_text().splitlines()
    assert len(table) == 2 + 3 * 2  # header, rule, then per variant the pooled row and the object's row
    assert table[0].startswith("| variant | object | 0 % | 40-60 % |")
    for variant in ("mean", "multi", "guided"):
        png = out / bench.CALIBRATION_FILE.format(variant=variant)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert bench.main([*argv, "--suite", str(tmp_path / "missing")]) == 2
