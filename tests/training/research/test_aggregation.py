"""Aggregation rules measured against the mean and not adopted (training/research/aggregation.py): each against a
per-cell reference, their robustness, the registry by name, and one through the estimator."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import rotation_angle_deg
from service.grid import Canvas
from service.heatmaps import MEAN, accumulate_sum, aggregate_mean, find_peaks
from service.pipeline.estimator import Components, PoseEstimator
from service.sampling import random_centres
from tests.service.pipeline.oracles import (
    OccludedOracle,
    Oracle,
    assert_pose_close,
    centred_region,
    coordinate_image,
    linemod_meta,
    true_pose,
    uniform_predict,
)
from tests.service.test_heatmaps import GRID, gaussian_maps, naive_sum
from training.research.aggregation import (
    AGGREGATIONS,
    GEOMETRIC_FLOOR,
    PROXIMITY_SIGMA_CELLS,
    TRIM_FRACTION,
    UnknownAggregationError,
    aggregate,
    aggregate_geometric,
    aggregate_median,
    aggregate_proximity,
    aggregate_trimmed,
    get_aggregation,
    proximity_weights,
    trim_count,
    uniform_filled_stack,
)


def test_geometric_mean_matches_a_per_cell_reference_and_ignores_uninformative_patches() -> None:
    rng = np.random.default_rng(1)
    h, w = 6, 5
    u = 1.0 / (h * w)
    hm = (rng.random((20, 8, h, w)) * 3 * u).astype(np.float32)
    pl = rng.integers(0, 10, size=(20, 2))
    log_ratio = np.log(np.maximum(hm.astype(np.float64), GEOMETRIC_FLOOR * u) / u)
    want = u * np.exp(naive_sum(log_ratio, pl, (16, 15)) / 20)
    np.testing.assert_allclose(aggregate_geometric(hm, pl, (16, 15)), want, rtol=1e-5)
    # a patch saying "uniform" adds no evidence: only the 1/N weighting of the others changes
    more = np.concatenate([hm, np.full((20, 8, h, w), u, np.float32)])
    got = aggregate("geometric", more, np.concatenate([pl, pl]), (16, 15))
    np.testing.assert_allclose(np.log(got / u), np.log(want / u) / 2, rtol=1e-4, atol=1e-6)


def test_registry() -> None:
    assert get_aggregation("mean") is MEAN
    assert get_aggregation("mean").rule is aggregate_mean
    assert get_aggregation("geometric").rule is aggregate_geometric
    assert get_aggregation("median").rule is aggregate_median
    assert get_aggregation("trimmed").rule is aggregate_trimmed
    assert get_aggregation("proximity").rule is aggregate_proximity
    assert all(AGGREGATIONS[name].name == name for name in AGGREGATIONS)
    assert sorted(AGGREGATIONS) == ["geometric", "mean", "median", "proximity", "trimmed"]
    with pytest.raises(UnknownAggregationError, match="trimmed"):
        get_aggregation("mode")
    with pytest.raises(TypeError):
        AGGREGATIONS["x"] = MEAN  # type: ignore[index]


def test_proximity_weights_fall_with_the_distance_of_each_maps_own_peak() -> None:
    hm = np.zeros((3, 2, 65, 65), np.float32)
    hm[0, :, 32, 32] = 1.0  # both corners at the patch centre
    hm[1, 0, 32, 42] = 1.0  # 10 cells right
    hm[1, 1, 26, 24] = 1.0  # 6 up, 8 left: also 10 cells
    hm[2, 0, 0, 0] = 1.0  # the far corner of the map
    hm[2, 1] = 0.5  # flat: the first cell is its maximum
    w = proximity_weights(hm)
    assert w.shape == (3, 2)
    assert w.dtype == np.float32
    np.testing.assert_allclose(w[0], 1.0)
    np.testing.assert_allclose(w[1], np.exp(-100 / (2 * PROXIMITY_SIGMA_CELLS**2)), rtol=1e-6)
    np.testing.assert_allclose(w[2], np.exp(-2 * 32**2 / (2 * PROXIMITY_SIGMA_CELLS**2)), rtol=1e-5)
    np.testing.assert_allclose(proximity_weights(hm, sigma_cells=5.0)[1], np.exp(-100 / 50), rtol=1e-6)
    with pytest.raises(ValueError, match="positive"):
        proximity_weights(hm, sigma_cells=0.0)
    with pytest.raises(ValueError, match="expected heatmaps"):
        proximity_weights(hm[0])


def test_proximity_lets_the_patches_near_a_corner_decide_it() -> None:
    # one patch sees the corner next to it (cell A, 2 cells from its centre); two patches far away place it,
    # less sharply, on cell B (30 cells from them): the mean follows the majority's summed mass, proximity the
    # near patch
    u = 1.0 / (65 * 65)
    hm = np.full((3, 1, 65, 65), u, np.float32)
    hm[0, 0, 32, 34] = 0.5
    hm[1:, 0, 32, 2] = 0.4
    pl = np.array([[0, 0], [0, 60], [0, 60]])  # patches 1 and 2 sit 60 cells right of patch 0
    shape = (65, 125)
    a, b = (32, 34), (32, 62)
    mean = aggregate("mean", hm, pl, shape)[0]
    prox = aggregate("proximity", hm, pl, shape)[0]
    assert np.unravel_index(mean.argmax(), shape) == b
    assert np.unravel_index(prox.argmax(), shape) == a
    w = proximity_weights(hm)[:, 0]
    want = naive_sum(hm * w[:, None, None, None], pl, shape)[0] / w.sum()
    np.testing.assert_allclose(prox, want, rtol=1e-5, atol=1e-9)


def test_proximity_is_the_mean_for_equally_near_peaks_and_ignores_uniform_patches() -> None:
    rng = np.random.default_rng(3)
    hm = (rng.random((6, 2, 9, 9)) * 0.01).astype(np.float32)
    hm[:, :, 4, 6] = 1.0  # every peak 2 cells from the centre: equal weights
    pl = rng.integers(0, 10, size=(6, 2))
    np.testing.assert_allclose(aggregate_proximity(hm, pl, (20, 20)), aggregate_mean(hm, pl, (20, 20)), rtol=1e-5)
    # a patch that sees nothing (the uniform map) adds a constant to its cells and moves no peak
    more = np.concatenate([hm, np.full((4, 2, 9, 9), 1.0 / 81, np.float32)])
    both = aggregate_proximity(more, np.concatenate([pl, np.zeros((4, 2), np.int64)]), (20, 20))
    alone = aggregate_proximity(hm, pl, (20, 20))
    for k in range(2):
        assert both[k].argmax() == alone[k].argmax()
    with pytest.raises(ValueError, match="undefined"):
        aggregate_proximity(hm[:0], np.zeros((0, 2), np.int64), (20, 20))


def naive_filled(hm: NDArray, placement: NDArray, shape: tuple[int, int]) -> NDArray:
    """Per-patch reference of the uniform-filled stack ``(N, K, R, C)`` in float64."""
    out = np.full((len(hm), hm.shape[1], *shape), 1.0 / (hm.shape[2] * hm.shape[3]))
    for n, (r, c) in enumerate(placement):
        out[n, :, r : r + hm.shape[2], c : c + hm.shape[3]] = hm[n]
    return out


@pytest.mark.parametrize("n", [1, 2, 7, 10, 64])
def test_robust_rules_match_a_per_cell_sorted_reference(n: int) -> None:
    rng = np.random.default_rng(n)
    hm = rng.random((n, 8, 6, 5), dtype=np.float32) * 0.1
    pl = rng.integers(0, 10, size=(n, 2))
    filled = naive_filled(hm, pl, (16, 15))
    np.testing.assert_array_equal(uniform_filled_stack(hm, pl, (16, 15)), filled.astype(np.float32))
    ordered = np.sort(filled, axis=0)
    t = int(np.floor(n * TRIM_FRACTION))
    got_median = aggregate_median(hm, pl, (16, 15))
    got_trimmed = aggregate("trimmed", hm, pl, (16, 15))
    assert got_median.dtype == got_trimmed.dtype == np.float32
    assert got_median.shape == got_trimmed.shape == (8, 16, 15)
    np.testing.assert_allclose(got_median, np.median(filled, axis=0), rtol=1e-6)
    np.testing.assert_allclose(got_trimmed, ordered[t : n - t].mean(axis=0), rtol=1e-5)


def test_a_confident_minority_wins_the_mean_but_not_the_robust_rules() -> None:
    u = 1.0 / 16
    hm = np.full((5, 1, 4, 4), u / 2, np.float32)
    hm[:4, 0, 1, 1] = 0.5  # four patches agree on cell A = (1, 1)
    hm[4, 0, 2, 3] = 10.0  # one outlier, far more confident, on cell B = (2, 3)
    pl = np.zeros((5, 2), np.int64)
    cell = {rule: np.unravel_index(aggregate(rule, hm, pl, (4, 4))[0].argmax(), (4, 4)) for rule in AGGREGATIONS}
    assert cell["mean"] == (2, 3)
    assert cell["median"] == cell["trimmed"] == (1, 1)
    assert aggregate_median(hm, pl, (4, 4))[0, 2, 3] == pytest.approx(u / 2)  # the outlier is simply outvoted
    assert aggregate_trimmed(hm, pl, (4, 4))[0, 1, 1] == pytest.approx(0.5)  # t = 1 drops one 0.5 and the u/2


def test_peaks_survive_a_confident_occluder_with_robust_rules_only() -> None:
    rng = np.random.default_rng(6)
    corners = rng.uniform(260, 340, size=(8, 2))
    decoys = corners + rng.choice([-1, 1], size=(8, 2)) * rng.uniform(24, 40, size=(8, 2))
    centres = random_centres((220, 220, 160, 160), (640, 480), 96, GRID, rng)
    hm = gaussian_maps(centres, corners, GRID)
    hm[:15] = 20 * gaussian_maps(centres[:15], decoys, GRID)  # patches on an object-like occluder, overconfident
    canvas = Canvas.covering(centres, GRID)
    pl = canvas.placement(centres, GRID)
    assert trim_count(len(hm)) >= 15
    for rule, expected in [("mean", decoys), ("median", corners), ("trimmed", corners)]:
        peaks = find_peaks(aggregate(rule, hm, pl, canvas.shape), canvas)
        assert (np.linalg.norm(peaks.xy - expected, axis=1) / GRID.scale_px).max() < 0.1, rule


def test_cells_no_patch_covers_are_uniform_and_one_patch_is_returned_as_is() -> None:
    rng = np.random.default_rng(3)
    hm = rng.random((1, 8, 4, 5), dtype=np.float32)
    u = np.float32(1.0 / 20)
    for rule in (aggregate_median, aggregate_trimmed):
        got = rule(hm, np.array([[2, 3]]), (9, 10))
        np.testing.assert_array_equal(got[:, 2:6, 3:8], hm[0])
        outside = np.ones((9, 10), bool)
        outside[2:6, 3:8] = False
        np.testing.assert_array_equal(got[:, outside], u)
    # two patches: where only one of them reaches, the other one's "no information" is u
    two = np.concatenate([hm, hm])
    got = aggregate_median(two, np.array([[0, 0], [5, 5]]), (9, 10))
    np.testing.assert_allclose(got[:, :4, :5], (hm[0] + u) / 2, rtol=1e-6)
    np.testing.assert_allclose(got[:, 5:, 5:], (hm[0] + u) / 2, rtol=1e-6)
    np.testing.assert_array_equal(got[:, 4, :], u)


def test_trimmed_keeps_at_least_one_value() -> None:
    assert [trim_count(n) for n in (1, 2, 4, 5, 9, 10, 64)] == [0, 0, 0, 1, 1, 2, 12]
    assert [trim_count(n, 0.5) for n in (1, 2, 3, 4)] == [0, 0, 1, 1]
    hm = np.array([1.0, 3.0], np.float32).reshape(2, 1, 1, 1)
    got = aggregate_trimmed(hm, np.zeros((2, 2), np.int64), (1, 1))
    assert got.item() == pytest.approx(2.0)  # N = 2 drops nothing


@pytest.mark.parametrize("rule", ["median", "trimmed"])
def test_robust_rules_reject_no_patches_and_misfitting_placements(rule: str) -> None:
    hm = np.ones((2, 8, 4, 4), np.float32)
    with pytest.raises(ValueError, match="undefined"):
        aggregate(rule, hm[:0], np.zeros((0, 2), np.int64), (10, 10))
    with pytest.raises(ValueError, match="do not fit"):
        aggregate(rule, hm, np.array([[0, 0], [7, 0]]), (10, 10))
    with pytest.raises(ValueError, match="do not fit"):
        aggregate(rule, hm, np.array([[0, -1], [0, 0]]), (10, 10))
    with pytest.raises(ValueError, match="placements"):
        aggregate(rule, hm, np.array([[0, 0]]), (10, 10))
    with pytest.raises(ValueError, match="expected heatmaps"):
        aggregate(rule, hm[0], np.array([[0, 0]]), (10, 10))


@pytest.mark.parametrize("rule", ["median", "trimmed"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aggregated_peaks_recover_global_corner_locations(seed: int, rule: str) -> None:
    rng = np.random.default_rng(seed)
    corners = rng.uniform(220, 380, size=(8, 2))  # sub-pixel, so sub-cell, positions
    centres = random_centres((220, 220, 160, 160), (640, 480), 64, GRID, rng)
    hm = gaussian_maps(centres, corners, GRID)
    canvas = Canvas.covering(centres, GRID)
    agg = aggregate(rule, hm, canvas.placement(centres, GRID), canvas.shape)
    peaks = find_peaks(agg, canvas)
    assert peaks.refined.all()
    err_cells = np.linalg.norm(peaks.xy - corners, axis=1) / GRID.scale_px
    assert err_cells.max() < 0.1
    np.testing.assert_allclose(canvas.image_to_cell(peaks.xy), peaks.rc, atol=1e-9)
    np.testing.assert_array_equal(np.abs(peaks.rc - peaks.cell) <= 0.5, True)


def test_aggregate_by_name_is_the_rule_and_the_mean_is_the_services() -> None:
    rng = np.random.default_rng(0)
    hm = rng.random((50, 8, 6, 5), dtype=np.float32)
    pl = rng.integers(0, 10, size=(50, 2))
    np.testing.assert_array_equal(aggregate("mean", hm, pl, (16, 15)), MEAN(hm, pl, (16, 15)))
    np.testing.assert_allclose(aggregate("mean", hm, pl, (16, 15)), accumulate_sum(hm, pl, (16, 15)) / 50, rtol=1e-6)
    for name, rule in AGGREGATIONS.items():
        np.testing.assert_array_equal(aggregate(name, hm, pl, (16, 15)), rule(hm, pl, (16, 15)))
    with pytest.raises(UnknownAggregationError):
        aggregate("nope", hm, pl, (16, 15))


def test_an_unknown_rule_is_refused_before_an_estimator_is_built() -> None:
    with pytest.raises(UnknownAggregationError):
        PoseEstimator(linemod_meta(), uniform_predict, components=Components(aggregation=get_aggregation("nope")))


@pytest.mark.parametrize("rule", ["median", "trimmed", "geometric", "proximity"])
def test_each_rule_runs_in_the_estimator_and_recovers_an_agreeing_pose(rule: str) -> None:
    meta = linemod_meta()
    R, t = true_pose()
    oracle = Oracle(meta, R, t, uniform_fraction=0.0)  # every patch agrees (a rule of order needs a majority)
    est = PoseEstimator(meta, oracle, components=Components(aggregation=get_aggregation(rule)))
    assert est.proposer.aggregation.name == rule
    (res,), _ = est.estimate(coordinate_image(), region=centred_region(meta, R, t), seed=3)
    assert rotation_angle_deg(res.R_m2c, R) < 1.0
    assert np.linalg.norm(res.t_m2c - t) < 0.02 * np.linalg.norm(t)  # the geometric mean's floor: about 1 %


def test_a_robust_rule_in_the_estimator_outvotes_a_confident_occluder() -> None:
    """A third of the patches put overconfident targets at wrong places for half the corners: the mean follows
    them for at least one corner, the median does not."""
    meta = linemod_meta()
    R, t = true_pose()
    oracle = OccludedOracle(meta, R, t, decoyed=[0, 3, 5, 6], fraction=0.3, gain=4.5)
    region = centred_region(meta, R, t)
    (mean,), _ = PoseEstimator(meta, oracle).estimate(coordinate_image(), region=region, seed=1)
    median_rule = Components(aggregation=get_aggregation("median"))
    (median,), _ = PoseEstimator(meta, oracle, components=median_rule).estimate(
        coordinate_image(), region=region, seed=1
    )
    decoyed = [0, 3, 5, 6]
    assert np.linalg.norm(mean.corners_2d[decoyed] - oracle.decoys[decoyed], axis=1).max() < 2.0
    np.testing.assert_allclose(median.corners_2d, oracle.corners_xy, atol=1.0)
    assert_pose_close(median, R, t)
