"""Pins THE heatmap-to-image transform with numbers (service/grid.py)."""

from __future__ import annotations

import numpy as np
import pytest

from service.grid import Canvas, HeatmapGrid

GRID = HeatmapGrid(height=64, width=64, scale_px=4)


def test_centre_cell_and_offsets_are_pinned() -> None:
    assert GRID.centre_cell == (32, 32)
    np.testing.assert_array_equal(
        GRID.cell_to_offset([[32, 32], [0, 0], [33, 30], [63, 63]]), [[0, 0], [-128, -128], [-8, 4], [124, 124]]
    )
    np.testing.assert_allclose(GRID.offset_to_cell([[-8.0, 4.0], [1.0, -2.0]]), [[33, 30], [31.5, 32.25]])
    odd = HeatmapGrid(height=5, width=7, scale_px=2)
    assert odd.centre_cell == (2, 3)
    np.testing.assert_array_equal(odd.cell_to_offset([[0, 0]]), [[-6, -4]])


def test_offset_cell_round_trip() -> None:
    dxy = np.random.default_rng(0).uniform(-128, 128, size=(100, 2))
    np.testing.assert_allclose(GRID.cell_to_offset(GRID.offset_to_cell(dxy)), dxy, atol=1e-12)


def test_snap_to_lattice() -> None:
    np.testing.assert_array_equal(GRID.snap([[5, 7], [-3, -1], [7.9, 2.1]]), [[4, 8], [-4, 0], [8, 4]])
    assert GRID.snap([[1.0, 2.6]]).dtype == np.int64


def test_invalid_grid_and_canvas() -> None:
    with pytest.raises(ValueError, match="invalid"):
        HeatmapGrid(0, 64, 4)
    with pytest.raises(ValueError, match="lattice"):
        Canvas(origin_xy=(2, 0), shape=(10, 10), scale_px=4)
    with pytest.raises(ValueError, match="lattice"):
        Canvas.covering([[101, 200]], GRID)
    with pytest.raises(ValueError, match="at least one"):
        Canvas.covering(np.zeros((0, 2)), GRID)


def test_covering_and_placement_numbers() -> None:
    centres = [[100, 200], [140, 180]]
    canvas = Canvas.covering(centres, GRID)
    assert canvas.origin_xy == (-28, 52)
    assert canvas.shape == (69, 74)
    np.testing.assert_array_equal(canvas.placement(centres, GRID), [[5, 0], [0, 10]])
    np.testing.assert_allclose(canvas.cell_to_image([[0, 0], [1, 2.5]]), [[-28, 52], [-18, 56]])


def test_canvas_cell_image_round_trip() -> None:
    canvas = Canvas(origin_xy=(-16, 8), shape=(50, 60), scale_px=4)
    rc = np.random.default_rng(1).uniform(0, 50, size=(50, 2))
    np.testing.assert_allclose(canvas.image_to_cell(canvas.cell_to_image(rc)), rc, atol=1e-12)


def test_heatmap_cell_lands_where_the_patch_transform_says() -> None:
    rng = np.random.default_rng(2)
    centres = GRID.snap(rng.uniform(0, 640, size=(30, 2)))
    canvas = Canvas.covering(centres, GRID)
    pl = canvas.placement(centres, GRID)
    assert pl.min() >= 0
    assert (pl[:, 0] + GRID.height).max() == canvas.shape[0]
    assert (pl[:, 1] + GRID.width).max() == canvas.shape[1]
    cells = rng.integers(0, 64, size=(30, 2))
    via_canvas = canvas.cell_to_image(pl + cells)
    via_patch = centres + GRID.cell_to_offset(cells)
    np.testing.assert_allclose(via_canvas, via_patch)
