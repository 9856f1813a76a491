"""Detection score map and region centres (service/detection.py, the paper's section 4.3)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.detection import (
    DetectionConfig,
    box_sum,
    coverage_map,
    detect_centres,
    find_centres,
    frame_mask,
    score_map,
)
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import accumulate_sum
from service.sampling import sliding_window_centres

GRID = HeatmapGrid(height=64, width=64, scale_px=4)
W, H = 640, 480
BOX_CELLS = 40  # region_size_px 160 at 4 px per cell


def test_box_sum_matches_brute_force() -> None:
    v = np.random.default_rng(0).random((13, 17))
    got = box_sum(v, 4)
    for r in range(13):
        for c in range(17):
            assert got[r, c] == pytest.approx(v[max(r - 2, 0) : r + 2, max(c - 2, 0) : c + 2].sum())


def test_coverage_counts_covering_heatmaps() -> None:
    grid = HeatmapGrid(height=5, width=3, scale_px=4)
    pl = np.array([[0, 0], [2, 1], [2, 1], [6, 8]])
    want = accumulate_sum(np.ones((4, 1, 5, 3), np.float32), pl, (12, 12))[0]
    np.testing.assert_array_equal(coverage_map(pl, grid, (12, 12)), want)


def sliding_heatmaps(objects: list[tuple[NDArray, float]]) -> tuple[NDArray, NDArray, Canvas, NDArray]:
    """Sliding-window heatmaps: patches within ``radius`` of an object's centre predict its 8 corners.

    Returns the corner-summed accumulated mass, the coverage, the canvas and the centres.
    """
    centres = sliding_window_centres((W, H), 16, GRID)
    canvas = Canvas.covering(centres, GRID)
    pl = canvas.placement(centres, GRID)
    hm = np.full((len(centres), 8, 64, 64), 1.0 / 4096, np.float32)
    r = np.arange(64)
    for centre, radius in objects:
        corners = centre[None, :] + np.array([[dx, dy] for dx in (-40, 40) for dy in (-30, 30)] * 2, float)
        corners[4:] += [6.0, -5.0]
        near = np.linalg.norm(centres - centre, axis=1) < radius
        off = GRID.offset_to_cell((corners[None] - centres[near][:, None]).reshape(-1, 2)).reshape(-1, 8, 2)
        g = np.exp(-0.5 * ((r[None, None, :, None] - off[..., :1, None]) ** 2 + (r - off[..., 1:])[..., None, :] ** 2))
        hm[near] = (g / (2 * np.pi)).astype(np.float32)
    mass = accumulate_sum(hm.sum(axis=1, keepdims=True), pl, canvas.shape)[0]
    return mass, coverage_map(pl, GRID, canvas.shape), canvas, centres


def test_uniform_patches_give_a_flat_score_of_one() -> None:
    mass, coverage, canvas, _ = sliding_heatmaps([])
    score = score_map(mass, coverage, 8, 64 * 64, BOX_CELLS)
    inside = frame_mask(canvas, (W, H))
    np.testing.assert_allclose(score[coverage > 0], 1.0, rtol=1e-6)
    assert inside.sum() == 160 * 120
    assert detect_centres(mass, coverage, canvas, GRID, (W, H), DetectionConfig(box_cells=BOX_CELLS)) == []


def test_two_objects_at_known_centres() -> None:
    a = np.array([200.0, 180.0])
    b = np.array([470.0, 330.0])
    mass, coverage, canvas, _ = sliding_heatmaps([(a, 60.0), (b, 45.0)])
    cfg = DetectionConfig(box_cells=BOX_CELLS, max_regions=5)
    found = detect_centres(mass, coverage, canvas, GRID, (W, H), cfg)
    assert len(found) == 2
    first, second = found
    assert first.score > second.score > cfg.threshold  # the larger object has more informative patches
    centre_of_corners = np.array([3.0, -2.5])  # mean offset of the 8 corners
    # a region centre needs to be good to a few cells only: the 160 px region is then sampled around it
    assert np.linalg.norm(np.asarray(first.xy) - (a + centre_of_corners)) < 10.0
    assert np.linalg.norm(np.asarray(second.xy) - (b + centre_of_corners)) < 10.0
    unsuppressed = detect_centres(
        mass,
        coverage,
        canvas,
        GRID,
        (W, H),
        DetectionConfig(box_cells=BOX_CELLS, max_regions=5, min_separation_cells=0),
    )
    assert len(unsuppressed) >= 2
    assert unsuppressed[0] == first
    only_best = detect_centres(mass, coverage, canvas, GRID, (W, H), DetectionConfig(box_cells=BOX_CELLS))
    assert only_best == [first]


def blob(shape: tuple[int, int], rc: tuple[float, float], height: float, sigma: float) -> NDArray:
    r = np.arange(shape[0])[:, None]
    c = np.arange(shape[1])[None, :]
    return height * np.exp(-0.5 * ((r - rc[0]) ** 2 + (c - rc[1]) ** 2) / sigma**2)


def test_find_centres_on_a_synthetic_score_map() -> None:
    shape = (60, 80)
    score = 1.0 + blob(shape, (20.3, 25.6), 0.5, 3.0) + blob(shape, (40.0, 60.5), 0.8, 3.0)
    valid = np.ones(shape, bool)
    found = find_centres(score, valid, threshold=1.1, sigma_cells=1.0, max_regions=3)
    assert len(found) == 2
    (rc1, s1), (rc2, s2) = found
    np.testing.assert_allclose(rc1, (40.0, 60.5), atol=0.1)
    np.testing.assert_allclose(rc2, (20.3, 25.6), atol=0.1)
    assert s1 > s2 > 1.1
    assert s1 <= 1.8
    valid[:, 50:] = False  # the stronger blob is outside the frame
    (only,) = find_centres(score, valid, threshold=1.1, sigma_cells=1.0, max_regions=3)
    np.testing.assert_allclose(only[0], (20.3, 25.6), atol=0.1)
    assert find_centres(score, valid, threshold=2.0, sigma_cells=1.0, max_regions=3) == []
