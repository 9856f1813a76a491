"""Translation + the mean of patch heatmaps and sub-cell peaks (service/heatmaps.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.grid import Canvas, HeatmapGrid
from service.heatmaps import (
    LOG_FLOOR,
    MEAN,
    Aggregation,
    accumulate_sum,
    aggregate_mean,
    check_placement,
    find_peaks,
    gaussian_window_mass,
    peak_mass,
    refine_subcell,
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
    np.testing.assert_allclose(MEAN(hm, pl, (16, 15)), got / 50, rtol=1e-6)


def test_accumulate_rejects_heatmaps_off_the_canvas() -> None:
    hm = np.ones((2, 8, 4, 4), np.float32)
    with pytest.raises(ValueError, match="do not fit"):
        accumulate_sum(hm, np.array([[0, 0], [7, 0]]), (10, 10))
    with pytest.raises(ValueError, match="placements"):
        accumulate_sum(hm, np.array([[0, 0]]), (10, 10))
    with pytest.raises(ValueError, match="undefined"):
        aggregate_mean(hm[:0], np.zeros((0, 2), np.int64), (10, 10))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aggregated_peaks_recover_global_corner_locations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    corners = rng.uniform(220, 380, size=(8, 2))  # sub-pixel, so sub-cell, positions
    centres = random_centres((220, 220, 160, 160), (640, 480), 64, GRID, rng)
    hm = gaussian_maps(centres, corners, GRID)
    canvas = Canvas.covering(centres, GRID)
    agg = MEAN(hm, canvas.placement(centres, GRID), canvas.shape)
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
    peaks = find_peaks(MEAN(hm, canvas.placement(centres, GRID), canvas.shape), canvas)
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


def test_the_service_aggregation_is_the_mean_by_name() -> None:
    assert Aggregation("mean", aggregate_mean) == MEAN
    assert MEAN.rule is aggregate_mean
    hm = np.random.default_rng(2).random((3, 2, 4, 4), dtype=np.float32)
    pl = np.array([[0, 0], [1, 2], [3, 3]])
    np.testing.assert_array_equal(MEAN(hm, pl, (8, 8)), aggregate_mean(hm, pl, (8, 8)))


def test_check_placement_refuses_heatmaps_off_the_canvas() -> None:
    check_placement((4, 4), np.array([[0, 0], [6, 6]]), (10, 10))
    check_placement((4, 4), np.zeros((0, 2), np.int64), (1, 1))  # nothing to place
    for bad in ([[7, 0]], [[0, 7]], [[-1, 0]], [[0, -1]]):
        with pytest.raises(ValueError, match="do not fit"):
            check_placement((4, 4), np.array(bad), (10, 10))


def test_refine_subcell_at_each_channels_argmax_is_find_peaks() -> None:
    canvas = Canvas(origin_xy=(0, 0), shape=(20, 30), scale_px=4)
    values = np.concatenate([single_gaussian_canvas(7.3, 12.6), single_gaussian_canvas(3.1, 20.8)])
    peaks = find_peaks(values, canvas)
    rc, refined = refine_subcell(values, np.arange(2), peaks.cell)
    np.testing.assert_array_equal(rc, peaks.rc)
    np.testing.assert_array_equal(refined, peaks.refined)
    tiny = values.copy()
    tiny[0][tiny[0] < LOG_FLOOR * tiny[0].max()] = 0.0  # the floor keeps the logarithm finite
    assert np.isfinite(refine_subcell(tiny, np.zeros(1, np.int64), peaks.cell[:1])[0]).all()
