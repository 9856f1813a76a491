"""Lens distortion: the points' round trip, the undistorted image is the pinhole camera's, the remap is cached."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service import undistort
from service.geometry import K_from_intrinsics
from service.undistort import coefficients, distort_points, is_distorted, undistort_image, undistort_points

K = K_from_intrinsics(572.4, 573.6, 325.3, 242.0)
DIST = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])


def test_points_round_trip_and_follow_opencvs_model() -> None:
    xy = np.random.default_rng(0).uniform([0, 0], [640, 480], (50, 2))
    raw = distort_points(xy, K, DIST)
    np.testing.assert_allclose(undistort_points(raw, K, DIST), xy, atol=1e-6)
    x, y = (xy[0] - K[:2, 2]) / np.diag(K)[:2]
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = DIST
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    expected = (
        x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
        y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
    )
    np.testing.assert_allclose(raw[0], np.array(expected) * np.diag(K)[:2] + K[:2, 2], atol=1e-9)
    assert np.abs(raw - xy).max() > 10  # the test distortion moves points


def test_the_undistorted_image_puts_each_dot_at_its_pinhole_pixel() -> None:
    pinhole = np.array([[100.0, 80.0], [540.0, 90.0], [320.0, 240.0], [120.0, 400.0], [560.0, 420.0]])
    raw_xy = distort_points(pinhole, K, DIST)
    image = np.zeros((480, 640, 3), np.uint8)
    for x, y in raw_xy:
        cv2.circle(image, (round(x * 16), round(y * 16)), 3 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    flat = undistort_image(image, K, DIST)[..., 0].astype(np.float64)
    for x, y in pinhole:
        x0, y0 = round(x) - 12, round(y) - 12
        w = flat[y0 : y0 + 25, x0 : x0 + 25]
        ys, xs = np.mgrid[y0 : y0 + 25, x0 : x0 + 25]
        np.testing.assert_allclose([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()], [x, y], atol=0.3)


def test_the_remap_is_built_once_per_camera_and_size_and_the_cache_is_bounded() -> None:
    undistort._remap.cache_clear()
    image = np.zeros((48, 64, 3), np.uint8)
    undistort_image(image, K, DIST)
    undistort_image(image, K, DIST)
    info = undistort._remap.cache_info()
    assert (info.misses, info.hits) == (1, 1)
    for k1 in np.linspace(-0.3, -0.1, 2 * undistort.MAP_CACHE_SIZE):
        undistort_image(image, K, [k1, 0, 0, 0])
    assert undistort._remap.cache_info().currsize == undistort.MAP_CACHE_SIZE


def test_coefficients_are_four_or_five_finite_numbers() -> None:
    np.testing.assert_array_equal(coefficients([0.1, 0.2, 0.3, 0.4]), [0.1, 0.2, 0.3, 0.4, 0.0])
    assert not is_distorted(None)
    assert not is_distorted([0, 0, 0, 0, 0])
    assert is_distorted([0, 0, 0, 0, 1e-3])
    for bad in ([0.1, 0.2, 0.3], [0.1, float("nan"), 0, 0]):
        with pytest.raises(ValueError, match="coefficients"):
            coefficients(bad)
