"""Scale normalisation's geometry (service/zoom.py): the resized window, its camera, the zoom and the bias."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import project, quat_wxyz_to_R
from service.zoom import debiased_translation, map_points, resize_matrix, zoom_factor, zoomed_view
from tests.service.pipeline.oracles import linemod_meta


@pytest.mark.parametrize("s", [0.5, 0.8, 1.3, 2.0])
def test_a_blob_lands_where_the_view_matrix_maps_its_centre(s: float) -> None:
    H, W = 480, 640
    y, x = np.mgrid[0:H, 0:W]
    centre = np.array([301.3, 207.8])
    blob = 255.0 * np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * 6.0**2))
    image = np.repeat(blob[:, :, None], 3, axis=2).astype(np.uint8)
    out, _, S = zoomed_view(image, np.eye(3), s, (290.0, 215.0), half_px=60)
    assert abs(out.shape[0] - 124) <= 2 * max(1.0, s)  # the window only: 2 * (60 + 2) resized pixels
    assert abs(out.shape[1] - 124) <= 2 * max(1.0, s)
    v = out[:, :, 0].astype(np.float64)
    yy, xx = np.mgrid[0 : out.shape[0], 0 : out.shape[1]]
    centroid = np.array([(v * xx).sum(), (v * yy).sum()]) / v.sum()
    np.testing.assert_allclose(centroid, map_points(S, centre)[0], atol=0.05 * max(1.0, s))


def test_the_view_is_clipped_to_the_image_and_must_overlap_it() -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    out, _, S = zoomed_view(image, np.eye(3), 2.0, (5.0, 5.0), half_px=40)
    np.testing.assert_allclose(map_points(S, [[0.0, 0.0]]), [[0.5, 0.5]])  # the image's corner is the view's
    assert out.shape[:2] == (2 * 26, 2 * 26)  # original pixels 0..25: centre 5 + (40 + 2) / 2
    with pytest.raises(ValueError, match="outside"):
        zoomed_view(image, np.eye(3), 1.0, (-500.0, 5.0), half_px=40)


def test_the_views_camera_sees_the_view_and_points_map_back() -> None:
    K = linemod_meta().camera.K()
    R, t = quat_wxyz_to_R((0.9, 0.1, -0.3, 0.2)), np.array([30.0, -20.0, 700.0])
    pts = np.random.default_rng(0).uniform(-50, 50, (20, 3))
    image = np.zeros((480, 640, 3), np.uint8)
    _, K_view, S = zoomed_view(image, K, 0.7, (350.0, 220.0), half_px=80)
    np.testing.assert_allclose(project(pts, K_view, R, t), map_points(S, project(pts, K, R, t)), atol=1e-9)
    back = map_points(np.linalg.inv(S), project(pts, K_view, R, t))
    np.testing.assert_allclose(back, project(pts, K, R, t), atol=1e-9)
    np.testing.assert_allclose(resize_matrix((640, 480), (640, 480)), np.eye(3))


def test_zoom_factor_is_the_distance_ratio_clipped_and_the_bias_divides_out() -> None:
    assert zoom_factor([0.0, 0.0, 800.0], 1000.0, 2.0) == pytest.approx(0.8)
    assert zoom_factor([0.0, 0.0, 100.0], 1000.0, 2.0) == pytest.approx(0.5)
    assert zoom_factor([0.0, 0.0, 9000.0], 1000.0, 2.0) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="max_zoom"):
        zoom_factor([0.0, 0.0, 800.0], 1000.0, 0.5)
    # an image of twice the calibration camera's focal length shows the object twice as large: half the zoom,
    # the distance ratio clipped before the focal ratio applies
    assert zoom_factor([0.0, 0.0, 800.0], 1000.0, 2.0, focal_ratio=0.5) == pytest.approx(0.4)
    assert zoom_factor([0.0, 0.0, 9000.0], 1000.0, 2.0, focal_ratio=0.5) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="focal_ratio"):
        zoom_factor([0.0, 0.0, 800.0], 1000.0, 2.0, focal_ratio=0.0)
    # a pyramid level widens the range on its side only
    assert zoom_factor([0.0, 0.0, 300.0], 1000.0, 2.0, level=0.5) == pytest.approx(0.3)
    assert zoom_factor([0.0, 0.0, 100.0], 1000.0, 2.0, level=0.5) == pytest.approx(0.25)
    assert zoom_factor([0.0, 0.0, 9000.0], 1000.0, 2.0, level=0.5) == pytest.approx(2.0)
    assert zoom_factor([0.0, 0.0, 3000.0], 1000.0, 2.0, level=2.0) == pytest.approx(3.0)
    assert zoom_factor([0.0, 0.0, 100.0], 1000.0, 2.0, level=2.0) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="level"):
        zoom_factor([0.0, 0.0, 800.0], 1000.0, 2.0, level=0.0)
    np.testing.assert_allclose(debiased_translation([0.0, 0.0, 1050.0], 0.05), [0.0, 0.0, 1000.0])
    with pytest.raises(ValueError, match="exceed -1"):
        debiased_translation([0.0, 0.0, 1.0], -1.0)
