"""Photometric augmentation: identity at zero strength, deterministic for a generator."""

from __future__ import annotations

import numpy as np

from training.augment_image import NO_AUGMENT, AugmentConfig, augment, hsv_jitter


def test_no_augment_is_identity() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    out = augment(np.random.default_rng(1), rgb, NO_AUGMENT)
    assert np.abs(out.astype(int) - rgb).max() <= 1


def test_value_scale_darkens() -> None:
    rgb = np.full((4, 4, 3), (200, 100, 50), np.uint8)
    out = hsv_jitter(rgb, 0.0, 1.0, 0.5)
    np.testing.assert_allclose(out[0, 0], (100, 50, 25), atol=2)


def test_augment_is_deterministic() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    a = augment(np.random.default_rng(5), rgb, AugmentConfig())
    b = augment(np.random.default_rng(5), rgb, AugmentConfig())
    np.testing.assert_array_equal(a, b)
