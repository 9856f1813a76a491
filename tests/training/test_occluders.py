"""Occluder shapes nest under scaling (placement bisects on it); occluder meshes are deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from training.backgrounds import AppearancePool
from training.occluders import SHAPES, occluder_meshes, polygon_mask, unit_shape


@pytest.mark.parametrize("family", sorted(SHAPES))
def test_shapes_nest_when_scaled(family: str) -> None:
    pts = unit_shape(np.random.default_rng(0), family)
    centre = np.array([50.0, 40.0])
    small = polygon_mask(centre + 15 * pts, 100, 80)
    large = polygon_mask(centre + 30 * pts, 100, 80)
    assert small.any()
    assert not np.any(small & ~large)
    assert np.count_nonzero(large) > 2.5 * np.count_nonzero(small)


def test_polygon_mask_known_answer() -> None:
    square = np.array([[2.0, 1.0], [5.0, 1.0], [5.0, 3.0], [2.0, 3.0]])
    m = polygon_mask(square, 8, 6)
    assert np.argwhere(m).min(axis=0).tolist() == [1, 2]
    assert np.argwhere(m).max(axis=0).tolist() == [3, 5]
    shifted = polygon_mask(square, 4, 3, origin=(2, 1))
    np.testing.assert_array_equal(shifted, m[1:4, 2:6])


def test_occluder_meshes_are_deterministic_and_sized() -> None:
    pool = AppearancePool.load("train")
    a, b = occluder_meshes(pool), occluder_meshes(pool)
    assert len(a) == len(b) > 0
    for ma, mb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ma.vertices, mb.vertices)
        np.testing.assert_array_equal(ma.texture, mb.texture)
        assert 20.0 < float(np.ptp(ma.vertices, axis=0).max()) < 140.0
