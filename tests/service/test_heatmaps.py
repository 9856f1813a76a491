"""Translation + aggregation of patch heatmaps and sub-cell peaks (service/heatmaps.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.grid import Canvas, HeatmapGrid
from service.heatmaps import (
    AGGREGATION_RULES,
    GEOMETRIC_FLOOR,
    PROXIMITY_SIGMA_CELLS,
    TRIM_FRACTION,
    UnknownAggregationError,
    accumulate_sum,
    aggregate,
    aggregate_geometric,
    aggregate_mean,
    aggregate_median,
    aggregate_proximity,
    aggregate_trimmed,
    find_peaks,
    gaussian_window_mass,
    get_aggregation,
    peak_mass,
    proximity_weights,
    trim_count,
    uniform_filled_stack,
)
from service.sampling import random_centres

GRID = HeatmapGrid(height=64, width=64, scale_px=4)
SIGMA_CELLS = 1.0


def gaussian_maps(centres: NDArray[np.int64], points_xy: NDArray[np.float64], grid: HeatmapGrid) -> NDArray:
    """Each patch's heatmaps ``(N, K, h, w)``: unit-mass Gaussians at the global ``points_xy`` ``(K, 2)``."""
    off = points_xy[None, :, :] - centres[:, None, :]
    rc = grid.offset_to_cell(off.reshape(-1, 2)).reshape(len(centres), len(points_xy), 2)
    gr = np.exp(-0.5 * ((np.arange(grid.height)[None, None, :] - rc[:, :, :1]) / SIGMA_CELLS) ** 2)
    gc = np.exp(-0.5 * ((np.arange(grid.width)[None, None, :] - rc[:, :, 1:]) / SIGMA_CELLS) ** 2)
    return (gr[..., :, None] * gc[..., None, :] / (2 * np.pi * SIGMA_CELLS**2)).astype(np.float32)


def naive_sum(hm: NDArray, placement: NDArray, shape: tuple[int, int]) -> NDArray:
    out = np.zeros((hm.shape[1], *shape), np.float64)
    for h, (r, c) in zip(hm, placement, strict=True):
        out[:, r : r + hm.shape[2], c : c + hm.shape[3]] += h
    return out


def test_accumulate_matches_a_per_patch_reference() -> None:
    rng = np.random.default_rng(0)
    hm = rng.random((50, 8, 6, 5), dtype=np.float32)
    pl = rng.integers(0, 10, size=(50, 2))
    got = accumulate_sum(hm, pl, (16, 15))
    np.testing.assert_allclose(got, naive_sum(hm, pl, (16, 15)), rtol=1e-5)
    np.testing.assert_allclose(aggregate_mean(hm, pl, (16, 15)), got / 50, rtol=1e-6)
    np.testing.assert_allclose(aggregate("mean", hm, pl, (16, 15)), got / 50, rtol=1e-6)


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


def test_accumulate_rejects_heatmaps_off_the_canvas() -> None:
    hm = np.ones((2, 8, 4, 4), np.float32)
    with pytest.raises(ValueError, match="do not fit"):
        accumulate_sum(hm, np.array([[0, 0], [7, 0]]), (10, 10))
    with pytest.raises(ValueError, match="placements"):
        accumulate_sum(hm, np.array([[0, 0]]), (10, 10))
    with pytest.raises(ValueError, match="undefined"):
        aggregate_mean(hm[:0], np.zeros((0, 2), np.int64), (10, 10))


def test_registry() -> None:
    assert get_aggregation("mean") is aggregate_mean
    assert get_aggregation("geometric") is aggregate_geometric
    assert get_aggregation("median") is aggregate_median
    assert get_aggregation("trimmed") is aggregate_trimmed
    assert get_aggregation("proximity") is aggregate_proximity
    assert sorted(AGGREGATION_RULES) == ["geometric", "mean", "median", "proximity", "trimmed"]
    with pytest.raises(UnknownAggregationError, match="trimmed"):
        get_aggregation("mode")
    with pytest.raises(TypeError):
        AGGREGATION_RULES["x"] = aggregate_mean  # type: ignore[index]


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
    cell = {rule: np.unravel_index(aggregate(rule, hm, pl, (4, 4))[0].argmax(), (4, 4)) for rule in AGGREGATION_RULES}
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


@pytest.mark.parametrize("rule", ["mean", "median", "trimmed"])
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


def test_peaks_survive_uninformative_and_wrong_patches() -> None:
    rng = np.random.default_rng(5)
    corners = rng.uniform(240, 360, size=(8, 2))
    centres = random_centres((220, 220, 160, 160), (640, 480), 96, GRID, rng)
    hm = gaussian_maps(centres, corners, GRID)
    hm[:40] = 1.0 / (64 * 64)  # background patches
    hm[40:60] = gaussian_maps(centres[40:60], rng.uniform(240, 360, size=(8, 2)), GRID)  # disagreeing patches
    canvas = Canvas.covering(centres, GRID)
    peaks = find_peaks(aggregate("mean", hm, canvas.placement(centres, GRID), canvas.shape), canvas)
    assert (np.linalg.norm(peaks.xy - corners, axis=1) / GRID.scale_px).max() < 0.1


def single_gaussian_canvas(r0: float, c0: float, shape: tuple[int, int] = (20, 30)) -> NDArray:
    r = np.arange(shape[0])[:, None]
    c = np.arange(shape[1])[None, :]
    return np.exp(-0.5 * ((r - r0) ** 2 + (c - c0) ** 2) / 1.5**2)[None]


def test_subcell_fit_is_exact_for_a_sampled_gaussian() -> None:
    canvas = Canvas(origin_xy=(-8, 12), shape=(20, 30), scale_px=4)
    peaks = find_peaks(single_gaussian_canvas(7.3, 12.6), canvas)
    np.testing.assert_allclose(peaks.rc[0], [7.3, 12.6], atol=1e-9)
    np.testing.assert_allclose(peaks.xy[0], [-8 + 12.6 * 4, 12 + 7.3 * 4], atol=1e-8)
    np.testing.assert_array_equal(peaks.cell[0], [7, 13])
    assert peaks.value[0] == pytest.approx(np.exp(-0.5 * (0.3**2 + 0.4**2) / 1.5**2))


def test_peak_on_the_border_is_refined_along_the_border_only() -> None:
    canvas = Canvas(origin_xy=(0, 0), shape=(20, 30), scale_px=4)
    peaks = find_peaks(single_gaussian_canvas(9.2, -0.4), canvas)  # true maximum beyond column 0
    assert not peaks.refined[0]
    assert peaks.rc[0, 1] == 0.0  # no refinement across the border
    assert peaks.rc[0, 0] == pytest.approx(9.2, abs=1e-9)  # 1D fit along the border column


def test_flat_or_non_positive_canvas_is_not_refined() -> None:
    canvas = Canvas(origin_xy=(0, 0), shape=(5, 6), scale_px=4)
    values = np.zeros((2, 5, 6))
    values[0] = -1.0
    values[0, 2, 3] = -0.5  # the maximum, but not positive
    values[1] = 0.25  # a plateau
    peaks = find_peaks(values, canvas)
    assert not peaks.refined.any()
    np.testing.assert_array_equal(peaks.rc[0], [2, 3])
    np.testing.assert_array_equal(peaks.rc[1], [0, 0])


def test_gaussian_window_mass_and_ideal_peak_mass() -> None:
    assert gaussian_window_mass(1.0, 20, 64) == pytest.approx(1.0)
    x = np.arange(-64, 65)
    g2 = np.exp(-0.5 * (x[:, None] ** 2 + x[None, :] ** 2))
    inside = g2[62:67, 62:67].sum() / g2.sum()
    assert gaussian_window_mass(1.0, 2, 64) == pytest.approx(inside)
    # an ideal target has exactly that mass around its peak
    canvas = Canvas(origin_xy=(0, 0), shape=(64, 64), scale_px=4)
    target = gaussian_maps(np.array([[128, 128]]), np.array([[100.0, 140.0]]), GRID)[0]
    target /= target.sum()
    peaks = find_peaks(target, canvas)
    assert peak_mass(target, peaks, 2)[0] == pytest.approx(gaussian_window_mass(1.0, 2, 64), rel=1e-5)
