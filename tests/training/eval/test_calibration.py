"""Score calibration of ``patchpose eval`` (:mod:`training.eval.calibration`): known answers for hand-made instance
results."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from service.pipeline.types import PoseResult, Region
from training.eval.calibration import CALIBRATION_THRESHOLDS, SCORE_BIN_EDGES, calibration, roc_auc
from training.eval.scoring import InstanceResult
from training.eval.stats import summarise

INF = float("inf")
DIAMETER_MM = 100.0  # AD{D|I} < 10 mm is correct


def instance(
    score: float | None, proj: float, add: float, adi: float | None = None, symmetric: bool = False
) -> InstanceResult:
    """An instance result with a pose of ``score`` (none when ``None``) and the given errors (px, mm)."""
    pose = None
    if score is not None:
        pose = PoseResult(np.eye(3), np.zeros(3), np.zeros((8, 2)), score, 8, Region(0, 0, 10, 10))
    return InstanceResult(
        model="obj",
        scene_id=0,
        im_id=0,
        obj_id=1,
        visib_fract=1.0,
        diameter_mm=DIAMETER_MM,
        symmetric=symmetric,
        pose=pose,
        detected=pose is not None,
        proj_2d_px=proj,
        add_mm=add,
        adi_mm=add if adi is None else adi,
        rot_deg=INF,
        trans_mm=INF,
        time_s=None,
        timings=None,
    )


KNOWN = [
    instance(0.95, 1.0, 5.0),  # a: correct in 2D and AD{D|I}
    instance(0.75, 3.0, 20.0),  # b: 2D only
    instance(0.8, 8.0, 50.0, adi=5.0, symmetric=True),  # c: AD{D|I} only (ADI, as it is symmetric)
    instance(0.05, 20.0, 50.0),  # d: neither
    instance(None, INF, INF),  # e: no pose
]
# per threshold 0.0, 0.1, ..., 0.9: (poses with score >= s, 2D rate, AD{D|I} rate among them)
KNOWN_THRESHOLDS = [(4, 0.5, 0.5)] + [(3, 2 / 3, 2 / 3)] * 7 + [(2, 0.5, 1.0), (1, 1.0, 1.0)]


def brute_force_auc(scores: list[float], positive: list[bool]) -> float:
    pairs = [(p, n) for p, n in itertools.product(range(len(scores)), repeat=2) if positive[p] and not positive[n]]
    wins = [1.0 if scores[p] > scores[n] else 0.5 if scores[p] == scores[n] else 0.0 for p, n in pairs]
    return float(np.mean(wins))


def test_roc_auc_known_answers() -> None:
    labels = [False, False, True, True]
    assert roc_auc([0.1, 0.2, 0.8, 0.9], labels) == 1.0  # perfectly ranked
    assert roc_auc([0.9, 0.8, 0.2, 0.1], labels) == 0.0  # reversed
    assert roc_auc([0.5, 0.5, 0.5, 0.5], labels) == 0.5  # constant: all ties
    assert roc_auc([0.5, 0.9, 0.5], [True, True, False]) == 0.75  # one tie (1/2) and one win of two pairs
    assert roc_auc([0.1, 0.2], [True, True]) is None
    assert roc_auc([0.1, 0.2], [False, False]) is None
    assert roc_auc([], []) is None
    with pytest.raises(ValueError, match="labels"):
        roc_auc([0.1, 0.2], [True])


def test_roc_auc_is_the_pairwise_win_rate() -> None:
    rng = np.random.default_rng(0)
    scores = list(rng.integers(0, 6, size=40) / 5.0)  # many ties
    positive = list(rng.random(40) < 0.4)
    assert roc_auc(scores, positive) == pytest.approx(brute_force_auc(scores, positive), abs=1e-12)


def test_calibration_of_known_results() -> None:
    cal = calibration(KNOWN)
    assert cal is not None
    assert (cal["n_instances"], cal["n_poses"]) == (5, 4)
    assert [r["min_score"] for r in cal["thresholds"]] == list(CALIBRATION_THRESHOLDS)
    for row, (n, proj, add) in zip(cal["thresholds"], KNOWN_THRESHOLDS, strict=True):
        assert row["n_poses"] == n, row
        assert row["coverage"] == pytest.approx(n / 5), row  # over all instances, the unposed one included
        assert row["proj_2d_5px"] == pytest.approx(proj), row
        assert row["add_adi_10pct"] == pytest.approx(add), row
    # 2D-correct a (0.95), b (0.75) vs wrong c (0.8), d (0.05): 3 of 4 pairs ranked right
    assert cal["roc_auc_proj_2d_5px"] == pytest.approx(0.75)


def test_calibration_agrees_with_summarise_at_threshold_zero() -> None:
    cal, summary = calibration(KNOWN), summarise(KNOWN)
    assert cal is not None
    everything = cal["thresholds"][0]
    assert everything["coverage"] == pytest.approx(summary["pose_rate"])
    for key in ("proj_2d_5px", "add_adi_10pct"):
        assert everything["coverage"] * everything[key] == pytest.approx(summary[key]), key


def test_reliability_bins() -> None:
    cal = calibration(KNOWN)
    assert cal is not None
    bins = cal["bins"]
    assert [(b["min_score"], b["max_score"]) for b in bins] == list(itertools.pairwise(SCORE_BIN_EDGES))
    filled = {k: b for k, b in enumerate(bins) if b["n_poses"]}
    assert sorted(filled) == [0, 7, 8, 9]  # d, b, c (0.8 opens its bin), a
    expected = {0: (0.05, 0.0, 0.0), 7: (0.75, 1.0, 0.0), 8: (0.8, 0.0, 1.0), 9: (0.95, 1.0, 1.0)}  # score, rates
    for k, (score, proj, add) in expected.items():
        assert filled[k]["n_poses"] == 1
        assert filled[k]["mean_score"] == pytest.approx(score)
        assert (filled[k]["proj_2d_5px"], filled[k]["add_adi_10pct"]) == (proj, add)
    for b in bins:
        if not b["n_poses"]:
            assert b["mean_score"] is b["proj_2d_5px"] is b["add_adi_10pct"] is None


def test_score_edges_fall_in_the_first_and_last_bins() -> None:
    cal = calibration([instance(0.0, 1.0, 1.0), instance(1.0, 1.0, 1.0), instance(1.0, 9.0, 1.0)])
    assert cal is not None
    counts = [b["n_poses"] for b in cal["bins"]]
    assert counts == [1, 0, 0, 0, 0, 0, 0, 0, 0, 2]
    assert cal["bins"][-1]["mean_score"] == 1.0
    assert cal["bins"][-1]["proj_2d_5px"] == 0.5
    assert cal["roc_auc_proj_2d_5px"] == pytest.approx(0.25)  # correct: 0.0, 1.0; wrong: 1.0 (a loss, a tie)


def test_constant_scores_rank_at_chance_and_empty_cases_are_none() -> None:
    same = [instance(0.6, 1.0, 1.0), instance(0.6, 9.0, 90.0), instance(0.6, 9.0, 1.0)]
    cal = calibration(same, thresholds=(0.6, 0.7))
    assert cal is not None
    assert cal["roc_auc_proj_2d_5px"] == 0.5
    above, none_above = cal["thresholds"]
    assert (above["n_poses"], above["coverage"], above["proj_2d_5px"]) == (3, 1.0, pytest.approx(1 / 3))
    assert (none_above["n_poses"], none_above["coverage"]) == (0, 0.0)
    assert none_above["proj_2d_5px"] is none_above["add_adi_10pct"] is None
    all_right = calibration([instance(0.3, 1.0, 1.0), instance(0.9, 2.0, 1.0)])
    assert all_right is not None
    assert all_right["roc_auc_proj_2d_5px"] is None  # one class only
    assert calibration([]) is None
    assert calibration([instance(None, INF, INF)]) is None  # no instance has a pose


def test_calibration_is_json_and_rejects_scores_outside_the_unit_interval() -> None:
    cal = calibration(KNOWN)
    assert json.loads(json.dumps(cal, allow_nan=False)) == cal
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        calibration([instance(1.5, 1.0, 1.0)])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        calibration([instance(float("nan"), 1.0, 1.0)])
    with pytest.raises(ValueError, match="increasing"):
        calibration(KNOWN, bin_edges=(0.5, 0.5))
