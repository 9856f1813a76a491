"""``metrics.json`` and ``curves.json`` of an evaluation (:mod:`training.eval.report`)."""

from __future__ import annotations

import json
from pathlib import Path

from tests.training.eval.tiny_bop import oracle_model, quiet
from training.bop import BopDataset
from training.eval.report import CURVES_FILE, METRICS_FILE, write_evaluation
from training.eval.results_csv import RESULTS_FILE
from training.eval.run import evaluate_models


def test_metrics_carry_the_score_calibration_per_object_and_overall(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={2})], quiet())  # the oracle scores 0.9
    for part in (ev.metrics["objects"]["fixture"], ev.metrics["overall"]):
        cal = part["calibration"]
        assert (cal["n_instances"], cal["n_poses"]) == (4, 3)
        assert [(r["n_poses"], r["coverage"], r["proj_2d_5px"]) for r in cal["thresholds"]] == [(3, 0.75, 1.0)] * 10
        assert [b["n_poses"] for b in cal["bins"]] == [0] * 9 + [3]
        assert cal["roc_auc_proj_2d_5px"] is None  # every pose is right: no wrong one to rank below
    nothing = evaluate_models(dataset, [oracle_model(dataset, missing={0, 1, 2, 3})], quiet())
    assert nothing.metrics["overall"]["calibration"] is None


def test_write_evaluation_writes_the_three_files(dataset: BopDataset, tmp_path: Path) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={2})], quiet())
    out = tmp_path / "out" / "nested"
    write_evaluation(ev, out)
    assert sorted(p.name for p in out.iterdir()) == sorted([CURVES_FILE, METRICS_FILE, RESULTS_FILE])
    assert (out / METRICS_FILE).read_text() == json.dumps(ev.metrics, indent=2) + "\n"
    assert (out / CURVES_FILE).read_text() == json.dumps(ev.curves) + "\n"
    assert len((out / RESULTS_FILE).read_text().splitlines()) == 1 + len(ev.rows) == 4
