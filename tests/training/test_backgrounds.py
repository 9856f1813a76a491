"""Appearance pools: offline photos, procedural textures, train/test disjointness."""

from __future__ import annotations

import numpy as np
import pytest

from training.backgrounds import (
    PHOTO_POOLS,
    TEXTURE_POOLS,
    TEXTURES,
    AppearancePool,
    PoolError,
    load_photo,
    photo_crop,
    procedural_texture,
)
from training.occluders import OBJECT_POOLS, SHAPE_POOLS


def test_train_and_test_pools_are_disjoint() -> None:
    for pools in (PHOTO_POOLS, TEXTURE_POOLS, SHAPE_POOLS, OBJECT_POOLS):
        assert not set(pools["train"]) & set(pools["test"])


@pytest.mark.parametrize("kind", sorted(TEXTURES))
def test_procedural_textures(kind: str) -> None:
    a = procedural_texture(np.random.default_rng(0), kind, 64, 48)
    b = procedural_texture(np.random.default_rng(0), kind, 64, 48)
    assert a.shape == (48, 64, 3)
    assert a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert a.std() > 1.0


def test_photo_crop_and_pool() -> None:
    photo = load_photo("astronaut")
    crop = photo_crop(np.random.default_rng(0), photo, 640, 480)
    assert crop.shape == (480, 640, 3)
    grey = load_photo("camera")
    assert grey.shape[2] == 3
    pool = AppearancePool.load("test")
    assert len(pool.photos) == len(PHOTO_POOLS["test"])
    assert pool.image(np.random.default_rng(1), 80, 60).shape == (60, 80, 3)
    with pytest.raises(PoolError):
        AppearancePool.load("val")
