import numpy as np
import pytest

from service.geometry import K_from_intrinsics, look_at_R_m2c, project
from service.grid import HeatmapGrid
from training.targets import (
    gaussian_heatmaps,
    mask_overlap_fraction,
    patch_targets,
    projected_corners,
    uniform_heatmaps,
)

GRID = HeatmapGrid(64, 64, 4)


def test_gaussian_peaks_at_the_grid_cell_of_the_offset_and_sums_to_one() -> None:
    hm = gaussian_heatmaps(np.array([[[8.0, -12.0]]]), GRID, sigma_px=8.0)[0, 0]
    r, c = np.unravel_index(np.argmax(hm), hm.shape)
    assert (r, c) == (32 - 3, 32 + 2)  # dy = -12 px = -3 cells, dx = 8 px = +2 cells
    assert hm.sum() == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(GRID.cell_to_offset([[r, c]]), [[8.0, -12.0]])


def test_gaussian_is_truncated_at_the_border() -> None:
    edge = gaussian_heatmaps(np.array([[[-130.0, 0.0]]]), GRID, sigma_px=8.0)[0, 0]  # half a cell left of col 0
    assert edge.sum() == pytest.approx(0.5, abs=0.02)
    far = gaussian_heatmaps(np.array([[[400.0, 0.0]]]), GRID, sigma_px=8.0)[0, 0]
    assert far.sum() < 1e-10


def test_uniform_map_value() -> None:
    u = uniform_heatmaps(2, 8, GRID)
    assert u.shape == (2, 8, 64, 64)
    assert np.allclose(u, 1.0 / 4096)
    assert np.allclose(u.sum(axis=(2, 3)), 1.0)


def test_patch_targets_mix_gaussian_and_uniform() -> None:
    centres = np.array([[100, 100], [300, 300]])
    corners = np.array([[110.0, 90.0], [100.0, 100.0]])
    t = patch_targets(centres, corners, [True, False], GRID, 8.0)
    assert t.shape == (2, 2, 64, 64)
    assert np.unravel_index(np.argmax(t[0, 1]), (64, 64)) == (32, 32)
    assert np.allclose(t[1], 1.0 / 4096)


def test_projected_corners_is_the_runtime_projection() -> None:
    K = K_from_intrinsics(572.0, 572.0, 320.0, 240.0)
    R = look_at_R_m2c([0.3, -0.5, 0.8])
    t = np.array([10.0, -5.0, 800.0])
    corners = np.random.default_rng(0).uniform(-50, 50, (8, 3))
    np.testing.assert_array_equal(projected_corners(corners, K, R, t), project(corners, K, R, t))


def test_mask_overlap_fraction_known_cases() -> None:
    mask = np.zeros((100, 100), bool)
    mask[:, 50:] = True
    f = mask_overlap_fraction(mask, np.array([[50, 50], [10, 10], [90, 50], [99, 99]]), 32)
    # x=50 covers columns 34..65: 16 of 32 in the mask; x=90 covers 74..105, of which 74..99 are in the
    # image (26 columns); (99, 99) covers 83..114 both ways: 17 x 17 pixels inside, all in the mask
    np.testing.assert_allclose(f, [0.5, 0.0, 26 / 32, (17 * 17) / 1024])
