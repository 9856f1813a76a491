"""Patch-centre sampling on the heatmap lattice (service/sampling.py): random in a region, a sliding window."""

from __future__ import annotations

import numpy as np
import pytest

from service.grid import HeatmapGrid
from service.sampling import NoLatticePointError, lattice_range, random_centres, sliding_window_centres

GRID = HeatmapGrid(height=64, width=64, scale_px=4)


def test_random_centres_on_lattice_inside_region_without_duplicates() -> None:
    c = random_centres((101, 57, 160, 160), (640, 480), 64, GRID, np.random.default_rng(0))
    assert c.shape == (64, 2)
    assert c.dtype == np.int64
    assert not (c % 4).any()
    assert (c[:, 0] >= 101).all()
    assert (c[:, 0] < 261).all()
    assert (c[:, 1] >= 57).all()
    assert (c[:, 1] < 217).all()
    assert len(np.unique(c, axis=0)) == 64


def test_random_centres_cover_the_region_uniformly() -> None:
    c = random_centres((0, 0, 160, 160), (640, 480), 1600, GRID, np.random.default_rng(1))
    assert len(np.unique(c, axis=0)) == 1600  # exactly all 40 x 40 lattice points
    more = random_centres((0, 0, 8, 8), (640, 480), 10, GRID, np.random.default_rng(1))
    assert len(more) == 10  # only 4 lattice points: drawn with replacement
    assert set(map(tuple, more)) <= {(0, 0), (4, 0), (0, 4), (4, 4)}


def test_random_centres_are_clipped_to_the_image() -> None:
    c = random_centres((-80, 400, 160, 160), (640, 480), 200, GRID, np.random.default_rng(2))
    assert (c >= 0).all()
    assert (c[:, 0] < 80).all()
    assert (c[:, 1] >= 400).all()
    assert (c[:, 1] < 480).all()
    with pytest.raises(ValueError, match="no 4px lattice point"):
        random_centres((700, 0, 50, 50), (640, 480), 8, GRID, np.random.default_rng(0))
    with pytest.raises(ValueError, match="positive"):
        random_centres((0, 0, 50, 50), (640, 480), 0, GRID, np.random.default_rng(0))


def test_seed_determines_the_sample() -> None:
    a = random_centres((0, 0, 160, 160), (640, 480), 64, GRID, np.random.default_rng(42))
    b = random_centres((0, 0, 160, 160), (640, 480), 64, GRID, np.random.default_rng(42))
    c = random_centres((0, 0, 160, 160), (640, 480), 64, GRID, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_sliding_window_layout() -> None:
    c = sliding_window_centres((640, 480), 16, GRID)
    assert c.shape == (40 * 30, 2)
    np.testing.assert_array_equal(c[0], [8, 8])
    np.testing.assert_array_equal(c[1], [24, 8])  # x fastest
    np.testing.assert_array_equal(c[40], [8, 24])
    np.testing.assert_array_equal(c[-1], [632, 472])
    odd = sliding_window_centres((101, 37), 8, GRID)
    assert not (odd % 4).any()
    assert odd[:, 0].max() < 101
    assert odd[:, 1].max() < 37
    tiny = sliding_window_centres((3, 3), 16, GRID)
    np.testing.assert_array_equal(tiny, [[0, 0]])
    with pytest.raises(ValueError, match="multiple"):
        sliding_window_centres((640, 480), 10, GRID)


def test_lattice_range_is_the_multiples_in_a_half_open_interval() -> None:
    np.testing.assert_array_equal(lattice_range(0, 16, 4), [0, 4, 8, 12])
    np.testing.assert_array_equal(lattice_range(1, 17, 4), [4, 8, 12, 16])
    np.testing.assert_array_equal(lattice_range(-5, 3, 4), [-4, 0])
    assert lattice_range(5, 8, 4).size == 0
    assert lattice_range(5, 8, 4).dtype == np.int64


def test_no_lattice_point_is_a_value_error() -> None:
    assert issubclass(NoLatticePointError, ValueError)
