"""Pins patch cutting (centre, extent, zero padding) and normalisation (service/patches.py)."""

from __future__ import annotations

import numpy as np
import pytest

from service.patches import extract_patches, normalise


def known_image(h: int = 10, w: int = 12) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x + 1, y + 1, 10 * (y + 1) + x + 1], axis=-1).astype(np.uint8)


def test_patch_extent_inside_the_image() -> None:
    img = known_image()
    (p,) = extract_patches(img, [[5, 4]], 4)
    assert p.shape == (4, 4, 3)
    np.testing.assert_array_equal(p, img[2:6, 3:7])  # rows v-2..v+1, cols u-2..u+1
    (q,) = extract_patches(img, [[5, 4]], 3)
    np.testing.assert_array_equal(q, img[3:6, 4:7])  # odd size: centre pixel in the middle
    assert tuple(q[1, 1]) == tuple(img[4, 5])


def test_zero_padding_at_the_borders() -> None:
    img = known_image()
    top_left, bottom_right, outside = extract_patches(img, [[0, 0], [11, 9], [-20, 40]], 4)
    np.testing.assert_array_equal(top_left[:2], 0)
    np.testing.assert_array_equal(top_left[:, :2], 0)
    np.testing.assert_array_equal(top_left[2:, 2:], img[0:2, 0:2])
    np.testing.assert_array_equal(bottom_right[:3, :3], img[7:10, 9:12])  # rows 7..10, cols 9..12
    np.testing.assert_array_equal(bottom_right[3:], 0)
    np.testing.assert_array_equal(bottom_right[:, 3:], 0)
    np.testing.assert_array_equal(outside, 0)


def test_many_patches_at_once_match_one_by_one() -> None:
    img = np.random.default_rng(0).integers(0, 256, size=(40, 50, 3), dtype=np.uint8)
    centres = np.random.default_rng(1).integers(-10, 60, size=(25, 2))
    batch = extract_patches(img, centres, 8)
    for c, p in zip(centres, batch, strict=True):
        np.testing.assert_array_equal(p, extract_patches(img, [c], 8)[0])


def test_normalise_layout_and_values() -> None:
    img = known_image()
    patches = extract_patches(img, [[5, 4]], 4)
    x = normalise(patches, mean=(0.5, 0.25, 0.0), std=(0.5, 0.25, 2.0))
    assert x.shape == (1, 3, 4, 4)
    assert x.dtype == np.float32
    assert x.flags.c_contiguous
    r, g, b = patches[0, 1, 2]
    np.testing.assert_allclose(
        x[0, :, 1, 2], [(r / 255 - 0.5) / 0.5, (g / 255 - 0.25) / 0.25, b / 255 / 2.0], rtol=1e-6
    )


def test_bad_image_shape() -> None:
    with pytest.raises(ValueError, match="H, W, 3"):
        extract_patches(np.zeros((10, 10), np.uint8), [[5, 5]], 4)
